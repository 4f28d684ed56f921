"""The replay draws each mode's own geometry: the dynamic zones, the obstacles and the detours.

The recording replay.html holds is read back from Meshcat (its msgpack ``set_animation``
message), so the tests check what a viewer would play: which paths exist, where they are, how
large, and when they are visible.
"""

import base64
import re

import msgpack
import numpy as np
import pytest
from pydrake.geometry import Meshcat

from barrierless.diagrams.cell import build_cell
from barrierless.diagrams.simulate import TrialRunner
from barrierless.scenario_loading import load_scenario
from barrierless.systems.avoidance_planning import ObstacleScene
from barrierless.systems.link_clearance import protective_distance

# The monitored geometries of the default links and their bounding radii (models/ur3.urdf):
# cylinders hypot(r, L / 2), the forearm capsule r + L / 2.
BOUNDING_RADII = {
    "ur3_elbow_housing": np.hypot(0.045, 0.07),
    "ur3_forearm_tube": 0.035 + 0.21325 / 2,
    "ur3_wrist_1_housing": np.hypot(0.04, 0.06),
    "ur3_wrist_2_housing": np.hypot(0.04, 0.0625),
    "ur3_wrist_3_housing": np.hypot(0.0375, 0.02345),
}


@pytest.fixture(scope="module")
def meshcat():
    return Meshcat()


def _recorded(meshcat: Meshcat) -> tuple[dict, float]:
    """{path: {track: [(time s, value), ...]}} of the recording, and its frames per second."""
    html = meshcat.StaticHtml()
    tracks, fps = {}, None
    for blob in re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html):
        message = msgpack.unpackb(base64.b64decode(blob), raw=False, strict_map_key=False)
        if message.get("type") != "set_animation":
            continue
        for animation in message["animations"]:
            clip = animation["clip"]
            fps = clip["fps"]
            tracks[animation["path"]] = {
                t["name"]: [(k["time"] / fps, k["value"]) for k in t["keys"]]
                for t in clip["tracks"]
            }
    assert fps, "no recording in the replay"
    return tracks, fps


def _run(meshcat: Meshcat, name: str | None, text: str):
    meshcat.Delete()
    meshcat.DeleteRecording()
    runner = TrialRunner(build_cell(load_scenario(name, scenario_text=text), meshcat=meshcat))
    log = runner.run(meshcat=meshcat)
    return runner, log, _recorded(meshcat)


def test_dynamic_replay_draws_the_link_zones_red_while_violated(meshcat):
    runner, log, (tracks, fps) = _run(
        meshcat, "worst_case_approach", "{mode: dynamic, perception: ground_truth, duration: 4}"
    )
    names = runner.cell.controller.GetSubsystemByName("link_clearance").geometry_names()
    assert names == list(BOUNDING_RADII)
    violated_times = []
    for name, radius in BOUNDING_RADII.items():
        path = f"/ssm/dynamic_zones/{name}"
        assert meshcat.HasPath(f"{path}/clear") and meshcat.HasPath(f"{path}/violated")
        # The paper's 200 mm around each link: a sphere of its bounding radius + 0.2 m.
        scales = np.array([v for _, v in tracks[path][".scale"]])
        np.testing.assert_allclose(scales, radius + 0.2, rtol=0, atol=1e-9)
        # It follows the link as the arm moves.
        positions = np.array([v for _, v in tracks[path][".position"]])
        assert np.linalg.norm(np.ptp(positions, axis=0)) > 0.02
        clear = dict(tracks[f"{path}/clear"][".visible"])
        violated = dict(tracks[f"{path}/violated"][".visible"])
        assert all(clear[t] != violated[t] for t in clear)  # one colour at a time
        violated_times += [t for t, shown in violated.items() if shown]
    # Red only around the stop the walker causes beside the wrist, green before.
    assert log.stop_count >= 1 and violated_times
    first_stop = log.times[np.argmax(log.protective_stop > 0.5)]
    assert abs(min(violated_times) - first_stop) <= 2.0 / fps + 0.008
    assert min(violated_times) > 0.5


def test_dynamic_iso_replay_zones_grow_with_the_links_speed(meshcat):
    runner, log, (tracks, _) = _run(
        meshcat, "worst_case_approach", "{mode: dynamic_iso, perception: ground_truth}"
    )
    ssm = runner.cell.scenario.ssm
    at_rest = protective_distance(
        0.0,
        ssm_inputs={
            name: getattr(ssm, name)
            for name in (
                "human_speed",
                "reaction_time",
                "stop_time",
                "intrusion_distance",
                "operator_position_uncertainty",
                "robot_position_uncertainty",
            )
        },
    )
    scales = np.array([v[0] for _, v in tracks["/ssm/dynamic_zones/ur3_wrist_3_housing"][".scale"]])
    bound = BOUNDING_RADII["ur3_wrist_3_housing"] + at_rest
    assert np.min(scales) >= bound - 1e-9
    assert np.max(scales) > bound + 0.02  # S_p grows while the wrist moves toward him


def test_avoidance_replay_draws_the_obstacle_and_the_detour(meshcat):
    beside_xy, radius = [0.75, 0.0], 0.35  # the detour case of tests/test_avoidance.py
    text = (
        "{mode: avoidance, perception: ground_truth, duration: 8, "
        "avoidance_mode: {red: 1.0, yellow: 1.0}, "
        f"operators: [{{name: still, path: [{{xy: {beside_xy}}}]}}]}}"
    )
    runner, log, (tracks, _) = _run(meshcat, None, text)
    replanner = runner.cell.controller.GetSubsystemByName("avoidance_replanner")
    x = replanner.get_state(replanner.GetMyContextFromRoot(runner.simulator.get_context()))
    assert x.detours == 1
    # The obstacle: seen where he stands, from the seen head + the radius down.
    obstacle = tracks["/ssm/avoidance/obstacle_0"]
    assert all(shown for _, shown in obstacle[".visible"])
    xy = np.array([v[:2] for _, v in obstacle[".position"]])
    np.testing.assert_allclose(xy, np.broadcast_to(beside_xy, xy.shape), atol=1e-9)
    # The detour: hidden until it is planned, shown while it runs, hidden after.
    assert meshcat.HasPath("/ssm/avoidance/detour_0")
    assert not meshcat.HasPath("/ssm/avoidance/detour_1")
    shown = tracks["/ssm/avoidance/detour_0"][".visible"]
    assert shown[0] == (0.0, False)
    on = [t for t, visible in shown if visible]
    off_after = [t for t, visible in shown if not visible and on and t > on[0]]
    assert len(on) == 1 and len(off_after) == 1
    first_stop = log.times[np.argmax(log.protective_stop > 0.5)]
    assert first_stop < on[0] < off_after[0] < log.times[-1]
    # Its polyline is the tcp along the planned way, outside the inflated obstacle.
    points = x.detour_xyz
    assert points.shape[0] >= 3 and points.shape[1] == 3
    scene = ObstacleScene(
        directives_url=runner.cell.scenario.directives_file, num_slots=1, radius=radius
    )
    q_goal = runner.cell.robot.q_waypoints[4]  # above the place: the next routine waypoint
    np.testing.assert_allclose(points[-1], scene.tcp_positions(q_goal)[0], atol=1e-9)
    assert np.min(np.linalg.norm(points[:, :2] - beside_xy, axis=1)) > radius * 0.97 - 0.03
    step = np.linalg.norm(np.diff(points, axis=0), axis=1)
    assert np.max(step) < 0.1  # a drawn curve, not a jump between its ends
