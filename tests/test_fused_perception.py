"""The fused chain of a cell with several cameras, closed loop on the rendered cameras."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from barrierless.diagrams.cell import build_cell
from barrierless.diagrams.fused_perception import fused_thresholds
from barrierless.diagrams.safety_controller import make_safety_controller, uses_world_tracker
from barrierless.scenario_loading import load_scenario

# Two cameras side by side along y, long image axis along x: at 1.75 m they see y in
# [-1.38, 0.18] and [-0.18, 1.38]. The walker passes beside the table from one into the other.
TWO_CAMERAS = """
perception: rendered
duration: 3.0
coverage: {allow_blind_regions: true}
cameras:
- config: {name: south, X_PB: {base_frame: world, translation: [0, -0.6, 3.45],
           rotation: !Rpy {deg: [180, 0, 0]}}}
- config: {name: north, X_PB: {base_frame: world, translation: [0, 0.6, 3.45],
           rotation: !Rpy {deg: [180, 0, 0]}}}
operators:
- name: walker
  height: 1.75
  body_radius: 0.2
  path:
  - {xy: [0.85, -1.25], speed: 1.2}
  - {xy: [0.85, 1.25]}
"""


def test_the_controller_picks_its_chain_by_camera_count():
    two = load_scenario(scenario_text=TWO_CAMERAS)
    one = load_scenario("one_camera")
    assert uses_world_tracker(two) and not uses_world_tracker(one)
    assert uses_world_tracker(load_scenario(None))  # the default cell: five cameras
    assert uses_world_tracker(
        load_scenario("one_camera", scenario_text="{perception_config: {fusion: world}}")
    )
    fused = make_safety_controller(two)
    inputs = {fused.get_input_port(i).get_name() for i in range(fused.num_input_ports())}
    assert {"camera_south.depth_image_16u", "camera_north.depth_image_16u"} <= inputs
    detector = fused.GetSubsystemByName("head_detector")
    assert detector.num_input_ports() == 2 and fused.HasSubsystemNamed("world_tracker")
    assert not fused.HasSubsystemNamed("tracker")
    # The lead's one-head-per-person stage stays in the chain, per camera.
    assert fused.HasSubsystemNamed("one_head_per_person_0")
    assert fused.HasSubsystemNamed("one_head_per_person_1")
    single = make_safety_controller(one)
    assert single.HasSubsystemNamed("tracker") and not single.HasSubsystemNamed("world_tracker")


def test_batched_detection_equals_one_frame_at_a_time():
    from barrierless.learning.frames import generate_frames
    from barrierless.systems.head_detector import HeadDetectorModel

    model = HeadDetectorModel.load("package://barrierless/head_detector.pt")
    frames = list(generate_frames(num_frames=3, seed=5).depth_mm)
    batched = model.detect_batch(frames, 0.5)
    assert sum(len(d) for d in batched) > 0
    for frame, detections in zip(frames, batched, strict=True):
        np.testing.assert_allclose(detections, model.detect(frame, 0.5), atol=1e-3)
    with pytest.raises(ValueError, match="uint16"):
        model.detect_batch([frames[0].astype(np.int32)], 0.5)


def test_ellipsoids_of_several_cameras_fitted_in_one_batch_equal_one_camera_at_a_time():
    from pydrake.math import RigidTransform

    from barrierless.learning.frames import generate_frames
    from barrierless.systems.head_ellipsoid import (
        fit_head_ellipsoids,
        fit_head_ellipsoids_of_cameras,
    )

    frames = generate_frames(num_frames=8, seed=11)
    views = []
    for depth, heads, X in zip(frames.depth_mm, frames.heads, frames.X_WC, strict=True):
        seen = heads[heads[:, 3] > 0.5, :2]
        views.append((depth, frames.K, RigidTransform(X), seen))
    assert sum(len(v[3]) for v in views) >= 4
    batched = fit_head_ellipsoids_of_cameras(views)
    for view, fit in zip(views, batched, strict=True):
        alone = fit_head_ellipsoids(*view)
        np.testing.assert_allclose(fit.centre_R, alone.centre_R, atol=1e-9)
        np.testing.assert_array_equal(fit.fitted, alone.fitted)
        np.testing.assert_array_equal(fit.measured, alone.measured)


def test_a_walker_handed_over_between_two_cameras_keeps_one_identity():
    scenario = load_scenario(scenario_text=TWO_CAMERAS)
    cell = build_cell(scenario)
    simulator = Simulator(cell.diagram)
    context = simulator.get_mutable_context()
    tracker = cell.controller.GetSubsystemByName("world_tracker")
    truth_port = cell.station.GetOutputPort("operators.true_states")
    simulator.Initialize()
    ids, cameras_seen, errors = set(), set(), []
    for k in range(1, 70):
        simulator.AdvanceTo(k / 30)
        state = tracker.get_tracker_state(tracker.GetMyContextFromRoot(context))
        tracks = [t for t in state.tracks if t.hits >= tracker.config.min_hits]
        ids |= {t.id for t in tracks}
        cameras_seen |= {t.cameras for t in tracks}
        truth = truth_port.Eval(cell.station.GetMyContextFromRoot(context))[:2]
        errors += [np.linalg.norm(t.seen_xy - truth) for t in tracks]
    assert ids == {0}, ids
    # Seen by the south camera alone, by both in the overlap, then by the north one alone.
    assert {(0,), (0, 1), (1,)} <= cameras_seen, cameras_seen
    # Within a frame's walk (4 cm at 1.2 m/s) plus the estimator's error.
    assert max(errors) < 0.08, max(errors)


def test_the_one_camera_evaluation_refuses_the_fused_chain_in_one_line():
    from barrierless.verification.perception_eval import add_perception_probe

    scenario = load_scenario(scenario_text=TWO_CAMERAS)
    with pytest.raises(ValueError, match="verification.fused_eval") as error:
        build_cell(scenario, prebuild_callback=lambda b, c: add_perception_probe(b, c, scenario))
    assert "2 camera(s)" in str(error.value) and "\n" not in str(error.value)


@pytest.mark.parametrize("kind", ["geometric", "cnn_or_geometric"])
def test_every_detector_kind_runs_per_camera_in_the_fused_chain(kind):
    scenario = load_scenario(
        scenario_text=TWO_CAMERAS + f"perception_config: {{detector: {{kind: {kind}}}}}"
    )
    fused = make_safety_controller(scenario)
    assert fused.HasSubsystemNamed("head_detector_0") and fused.HasSubsystemNamed("head_detector_1")
    assert not fused.HasSubsystemNamed("head_detector")


def test_low_score_continuation_runs_the_detector_down_to_its_score():
    """world_tracker.continue_score (0.25 by default): the batched CNN reports down to it, and
    the world tracker takes the detector's threshold as its start score; off, neither
    changes."""
    on = load_scenario(scenario_text=TWO_CAMERAS)
    assert on.perception_config.world_tracker.continue_score == 0.25
    assert fused_thresholds(on) == (0.25, on.perception_config.detector.score_threshold)
    fused = make_safety_controller(on)
    assert fused.GetSubsystemByName("head_detector").score_threshold == 0.25
    assert fused.GetSubsystemByName("world_tracker").start_score == 0.5
    off = load_scenario(
        scenario_text=TWO_CAMERAS + "perception_config: {world_tracker: {continue_score: 0}}"
    )
    assert fused_thresholds(off) == (0.5, 0.0)
    fused = make_safety_controller(off)
    assert fused.GetSubsystemByName("head_detector").score_threshold == 0.5
    assert fused.GetSubsystemByName("world_tracker").start_score == 0.0
