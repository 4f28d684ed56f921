"""The surrogate of the fused chain: world heads per camera from the truth, then the real world
tracker (fusion, hand-overs, the lost-track rule)."""

import numpy as np
import pytest
from test_fused_perception import TWO_CAMERAS
from test_lost_track import WALK, assert_held_in_his_last_zone

from barrierless.diagrams.fused_perception import cell_geometry
from barrierless.diagrams.safety_controller import make_safety_controller, robot_model
from barrierless.diagrams.simulate import simulate
from barrierless.scenario_loading import load_scenario
from barrierless.systems.fused_surrogate import SurrogateHeads
from barrierless.systems.perception_surrogate import SurrogateStatistics
from barrierless.systems.world_tracker import HEAD_COLUMNS
from barrierless.verification.metrics import summarize
from barrierless.zone_names import Zone


def _statistics(p=1.0, sigma=0.0, height_sigma=0.0):
    return SurrogateStatistics(
        visibility_edges=(0.0, 0.5, 1.0 + 1e-9),
        border_edges_px=(0.0, 1e9),
        detection_probability=((p,), (p,)),
        horizontal_bias_m=(0.0, 0.0),
        horizontal_covariance_m2=((sigma**2, 0.0), (0.0, sigma**2)),
        height_bias_m=0.0,
        height_sigma_m=height_sigma,
    )


def _heads(statistics, num_operators=3):
    scenario = load_scenario(scenario_text=TWO_CAMERAS)
    cell = cell_geometry(scenario, robot_model(scenario))
    return SurrogateHeads(
        statistics=statistics,
        num_operators=num_operators,
        cameras=list(cell.footprints),
        head_radius=0.11,
        period=1 / 30,
        capture_offset=0.0,
    )


def test_each_camera_that_sees_a_head_reports_it():
    """South (y = -0.6) and north (y = +0.6) overlap around y = 0 at head height."""
    system = _heads(_statistics())
    truth = np.array(
        [[0.85, 0.0, 1.75, 1.0], [0.85, -1.0, 1.70, 1.0], [3.0, 3.0, 1.75, 1.0]]
    )  # both, south only, nobody's
    heads = system.heads_of(truth, seed=0, frame=0)
    assert sorted(heads[:, 4].tolist()) == [0.0, 0.0, 1.0]
    np.testing.assert_array_equal(heads[:, 3], 1.0)
    np.testing.assert_array_equal(heads[:, 8], 1.0)  # its heads are heads
    by_camera = {(round(x, 6), round(y, 6), c) for x, y, _, _, c, *_ in heads.tolist()}
    assert by_camera == {(0.85, 0.0, 0.0), (0.85, 0.0, 1.0), (0.85, -1.0, 0.0)}
    assert sorted(heads[:, 2].tolist()) == [1.70, 1.75, 1.75]
    absent = truth.copy()
    absent[:, 3] = 0.0
    assert system.heads_of(absent, seed=0, frame=0).shape == (0, len(HEAD_COLUMNS))


def test_a_frame_set_replays_from_seed_and_index_and_the_output_reads_the_last_capture():
    system = _heads(_statistics(p=0.6, sigma=0.01, height_sigma=0.01))
    truth = np.array([[0.85, 0.0, 1.75, 1.0], [0.85, -1.0, 1.70, 1.0], [0.0, 1.0, 1.8, 1.0]])
    a = system.heads_of(truth, seed=4, frame=17)
    np.testing.assert_array_equal(a, system.heads_of(truth, seed=4, frame=17))
    assert not np.array_equal(a, system.heads_of(truth, seed=4, frame=18))
    assert not np.array_equal(a, system.heads_of(truth, seed=5, frame=17))
    # The tracker reads at capture + latency: still that frame-set.
    assert system.frame_index(17 / 30 + 1 / 64) == 17
    assert system.frame_index(18 / 30) == 18
    assert system.frame_index(0.0) == 0
    context = system.CreateDefaultContext()
    system.set_seed(context, 4)
    system.GetInputPort("true_states").FixValue(context, truth.ravel())
    context.SetTime(17 / 30 + 0.01)
    np.testing.assert_array_equal(system.GetOutputPort("heads").Eval(context), a)
    with pytest.raises(ValueError, match="seed"):
        system.set_seed(context, -1)


def test_a_scenario_with_several_cameras_gets_the_fused_surrogate():
    scenario = load_scenario(
        scenario_text=TWO_CAMERAS.replace("perception: rendered", "perception: surrogate")
    )
    controller = make_safety_controller(scenario)
    assert isinstance(controller.GetSubsystemByName("perception_surrogate"), SurrogateHeads)
    assert controller.HasSubsystemNamed("world_tracker")
    one = make_safety_controller(
        load_scenario("one_camera", scenario_text="{perception: surrogate}")
    )
    assert not one.HasSubsystemNamed("world_tracker")


def test_the_covered_cells_walker_is_seen_in_every_zone_and_stopped_in_red():
    """covered_cell's walker comes from the +y side (blind in the one-camera cell)."""
    log = simulate(scenario=load_scenario("covered_cell", scenario_text="{perception: surrogate}"))
    summary = summarize(log)
    assert summary["closest_zone_sequence"] == ["green", "yellow", "red", "yellow", "green"]
    assert summary["stops"] >= 1 and not summary["contact_while_moving"]
    red = log.closest[:, 1] == int(Zone.RED)
    assert red.any() and np.all(log.protective_stop[red] == 1.0)


def test_the_lost_track_rule_holds_with_the_surrogate_as_with_the_rendered_chain():
    """test_lost_track's walker (one camera, fusion world): the surrogate's heads go through
    the real world tracker, so he is held in his last zone after passing out of view."""
    scenario = load_scenario(
        scenario_text=WALK + "perception: surrogate\nperception_config: {fusion: world}\n"
        "duration: 4.2"
    )
    assert_held_in_his_last_zone(simulate(scenario=scenario))


def _heads_one_camera_at_a_time(system, truth, seed, frame):
    """The per-camera loop SurrogateHeads.heads_of replaced (its reference): each camera's
    projection, depth, visibility and draw on its own."""
    from barrierless.systems.perception_surrogate import head_visibility
    from barrierless.systems.pinhole import project_with

    n = system._n
    truth = np.asarray(truth, dtype=float).reshape(n, 4)
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, frame])))
    draws = rng.random((n, system.num_cameras))
    noise = rng.standard_normal((n, system.num_cameras, 3))
    present = truth[:, 3] > 0.5
    if not present.any():
        return np.zeros((0, len(HEAD_COLUMNS)))
    offsets = system._offsets(seed)
    centres = truth[:, :3].copy()
    centres[:, 2] -= system._head_radius
    rows = []
    for c, (K, T_CW, X_CW, (width, height), border) in enumerate(system._cameras):
        uv = project_with(K, T_CW, centres)
        depth = X_CW.multiply(centres.T)[2]
        radius_px = K[0, 0] * system._head_radius / np.maximum(depth, 1e-6)
        visible, edge = head_visibility(uv, radius_px, width=width, height=height, border_px=border)
        visible = np.where(depth > 0, visible, 0.0)
        seen = present & (draws[:, c] < system._stats.probability(visible, edge))
        for i in np.flatnonzero(seen):
            xy = truth[i, :2] + system._bias + system._chol @ noise[i, c, :2]
            if offsets is not None:
                xy = xy + offsets[i]
            crown = (
                truth[i, 2]
                + system._stats.height_bias_m
                + system._stats.height_sigma_m * noise[i, c, 2]
            )
            rows.append([xy[0], xy[1], crown, 1.0, float(c), uv[i, 0], uv[i, 1], 1.0, 1.0])
    return np.array(rows, dtype=float).reshape(-1, len(HEAD_COLUMNS))


def test_heads_on_floats_are_the_per_camera_numpy_computations():
    """heads_of projects, judges and draws on Python floats; the same detections as the
    per-camera numpy loop it replaced (its reference, below), on tilted cameras of two image
    sizes and band widths, with heads at image borders, behind a camera and absent, and the
    same values to rounding (the two sum in other orders; up to 1e-12 m, 1e-9 px)."""
    from pydrake.math import RigidTransform, RollPitchYaw

    from barrierless.systems.covered_area import CameraFootprint

    rng = np.random.default_rng(11)
    K = np.array([[525.0, 0.0, 319.5], [0.0, 525.0, 239.5], [0.0, 0.0, 1.0]])
    K_small = np.array([[300.0, 0.0, 159.5], [0.0, 300.0, 119.5], [0.0, 0.0, 1.0]])
    cameras = []
    for k in range(6):
        X_WC = RigidTransform(
            RollPitchYaw(
                np.pi + rng.normal(0, 0.3), rng.normal(0, 0.3), rng.uniform(-np.pi, np.pi)
            ),
            [rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), 3.45],
        )
        small = k % 3 == 2
        cameras.append(
            CameraFootprint(
                K=K_small if small else K,
                X_WC=X_WC,
                width=320 if small else 640,
                height=240 if small else 480,
                border_px=(4, 4, 2, 2) if small else (8, 8, 4, 4),
            )
        )
    statistics = SurrogateStatistics(
        visibility_edges=(0.0, 0.25, 0.5, 1.0 + 1e-9),
        border_edges_px=(0.0, 10.0, 1e9),
        detection_probability=((0.3, 0.5), (0.6, 0.8), (0.9, 0.97)),
        horizontal_bias_m=(0.001, -0.002),
        horizontal_covariance_m2=((1e-4, 2e-5), (2e-5, 2e-4)),
        horizontal_offset_covariance_m2=((5e-5, 0.0), (0.0, 8e-5)),
        height_bias_m=0.02,
        height_sigma_m=0.01,
    )
    system = SurrogateHeads(
        statistics=statistics,
        num_operators=3,
        cameras=cameras,
        head_radius=0.11,
        period=1 / 30,
        capture_offset=0.0,
    )
    compared = rows = 0
    for frame in range(300):
        truth = np.column_stack(
            [
                rng.uniform(-3.0, 3.0, 3),
                rng.uniform(-3.0, 3.0, 3),
                rng.uniform(1.0, 4.0, 3),  # some above the cameras: behind them
                (rng.random(3) < 0.8).astype(float),
            ]
        )
        got = system.heads_of(truth, seed=5, frame=frame)
        want = _heads_one_camera_at_a_time(system, truth, 5, frame)
        assert got.shape == want.shape, frame
        # Which camera saw which person, exactly; where, to rounding.
        np.testing.assert_array_equal(got[:, [3, 4, 7, 8]], want[:, [3, 4, 7, 8]])
        np.testing.assert_allclose(got[:, :3], want[:, :3], rtol=0, atol=1e-12)
        np.testing.assert_allclose(got[:, 5:7], want[:, 5:7], rtol=0, atol=1e-9)
        compared += 1
        rows += len(got)
    assert compared == 300 and rows > 300  # plenty of detections, from several cameras
