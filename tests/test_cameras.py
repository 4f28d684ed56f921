"""Several cameras: the `cameras` list, its validation, and the station's ports and noise."""

import dataclasses

import numpy as np
import pytest

from barrierless.diagrams.station import camera_port_name, make_station, scenario_cameras
from barrierless.scenario import ScenarioError, scene_cameras
from barrierless.scenario_loading import load_scenario, validate_scenario

TWO = """
perception: rendered
coverage: {allow_blind_regions: true}
cameras:
- config: {name: south}
- config: {name: north, X_PB: {base_frame: world, translation: [0, 1.0, 3.45],
           rotation: !Rpy {deg: [180, 0, 90]}}}
  depth_noise: {dropout_probability: 0.01}
"""


def test_cameras_list_loads_with_its_own_depth_noise():
    scenario = load_scenario(scenario_text=TWO)
    entries = scene_cameras(scenario)
    assert [e.config.name for e in entries] == ["south", "north"]
    assert [c.name for c in scenario_cameras(scenario)] == ["south", "north"]
    assert entries[1].depth_noise.dropout_probability == 0.01
    assert entries[0].depth_noise.dropout_probability == scenario.depth_noise.dropout_probability
    assert list(entries[1].config.X_PB.translation) == [0.0, 1.0, 3.45]


def test_single_camera_block_still_works():
    scenario = load_scenario("one_camera")
    (entry,) = scene_cameras(scenario)
    assert entry.config is scenario.camera and entry.depth_noise is scenario.depth_noise
    # A file that sets `camera` or `depth_noise` (and not `cameras`) runs the one-camera cell.
    for text in ("{camera: {fps: 15}}", "{depth_noise: {enabled: false}}"):
        (entry,) = scene_cameras(load_scenario(None, scenario_text=text))
    assert not entry.depth_noise.enabled
    (entry,) = scene_cameras(load_scenario("fenced_cell"))  # the one camera, fenced
    assert entry.config.name == "overhead_camera"


def test_the_default_cell_has_the_five_ceiling_cameras():
    names = [entry.config.name for entry in scene_cameras(load_scenario(None))]
    assert names == ["east", "north_east", "north_west", "west", "south"]
    assert scene_cameras(load_scenario("two_operators"))[0].config.name == "east"


def test_a_scenario_built_in_code_with_a_camera_and_the_default_cameras_is_refused():
    scenario = dataclasses.replace(load_scenario(None), camera=load_scenario("one_camera").camera)
    validate_scenario(scenario)  # the default camera: nothing is lost
    scenario.camera.fps = 15.0
    with pytest.raises(ScenarioError, match="camera='overhead_camera': is set, but so are cameras"):
        validate_scenario(scenario)
    validate_scenario(dataclasses.replace(scenario, cameras=[]))


@pytest.mark.parametrize(
    ("text", "field", "words"),
    [
        (
            "{cameras: [{config: {name: a}}, {config: {name: a}}]}",
            "cameras[1].config.name",
            "twice",
        ),
        ("{camera: {fps: 30}, cameras: [{config: {name: a}}]}", "camera", "together with cameras"),
        (
            "{depth_noise: {axial_a: 0.0}, cameras: [{config: {name: a}}]}",
            "depth_noise",
            "together",
        ),
        (
            "{cameras: [{config: {name: a}}, {config: {name: b, fps: 15}}]}",
            "cameras[1].config.fps",
            "must equal",
        ),
        (
            "{cameras: [{config: {name: a}}, {config: {name: b, capture_offset: 0.01}}]}",
            "cameras[1].config.capture_offset",
            "same instant",
        ),
        (
            "{cameras: [{config: {name: a}, depth_noise: {dropout_probability: 2}}]}",
            "cameras[0].depth_noise.dropout_probability",
            "[0, 1]",
        ),
        ("{cameras: [{config: {name: ''}}]}", "cameras[0].config.name", "must be set"),
        ("{cameras: [{confg: {name: a}}]}", "cameras[0].confg", "unknown field"),
        ("{perception_config: {fusion: sort}}", "perception_config.fusion", "must be one of"),
        (
            "{perception_config: {world_tracker: {gating: 0}}}",
            "perception_config.world_tracker.gating",
            "> 0",
        ),
        (
            "{perception_config: {world_tracker: {interior_hold_after: -1}}}",
            "perception_config.world_tracker.interior_hold_after",
            ">= 0",
        ),
    ],
)
def test_bad_cameras_are_refused_in_one_line(text, field, words):
    with pytest.raises(ScenarioError) as error:
        load_scenario(scenario_text=text)
    message = str(error.value)
    assert error.value.field == field and words in message and "\n" not in message


def test_camera_in_the_file_and_cameras_in_the_override_are_refused(tmp_path):
    path = tmp_path / "one.yaml"
    path.write_text("camera: {fps: 30}\n")
    with pytest.raises(ScenarioError, match="together with cameras") as error:
        load_scenario(str(path), scenario_text="{cameras: [{config: {name: a}}]}")
    assert error.value.source == str(path)


def _first_frames(scenario):
    station = make_station(scenario)
    context = station.CreateDefaultContext()
    station.ForcedPublish(context)
    from pydrake.systems.analysis import Simulator

    simulator = Simulator(station, context)
    simulator.AdvanceTo(0.05)
    return {
        c.name: np.array(station.GetOutputPort(camera_port_name(c.name)).Eval(context).data)
        for c in scenario_cameras(scenario)
    }


def test_station_renders_every_camera_with_its_own_noise_stream():
    # Two cameras at the same pose: the same scene, independent noise; the first camera draws
    # the noise a cell's only camera draws.
    same_pose = TWO.replace("translation: [0, 1.0, 3.45]", "translation: [0, -1.0, 3.45]").replace(
        "depth_noise: {dropout_probability: 0.01}", ""
    )
    two = load_scenario(scenario_text=same_pose + "\nstation: {arm: kinematic}")
    one = load_scenario(
        scenario_text="{perception: rendered, camera: {name: south}, station: {arm: kinematic}, "
        "coverage: {allow_blind_regions: true}}"
    )
    frames = _first_frames(two)
    alone = _first_frames(one)["south"]
    assert set(frames) == {"south", "north"}
    np.testing.assert_array_equal(frames["south"], alone)
    different = np.mean(frames["south"] != frames["north"])
    assert different > 0.01, different
