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
    scenario = load_scenario(scenario_text=TWO_CAMERAS + "perception: surrogate\n")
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
