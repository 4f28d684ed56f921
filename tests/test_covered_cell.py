"""The default cell (covered_cell walks in it): the fewest straight-down ceiling cameras that leave
no hole, and its chain end to end."""

import numpy as np

from barrierless.diagrams.safety_controller import uses_world_tracker
from barrierless.diagrams.simulate import simulate
from barrierless.scenario import scene_cameras
from barrierless.scenario_loading import load_scenario
from barrierless.verification.coverage import (
    compute_coverage,
    coverage_verdict,
    straight_down_camera_lower_bound,
)
from barrierless.verification.metrics import summarize
from barrierless.zone_names import Zone


def test_covered_cell_has_no_hole_at_any_head_height():
    scenario = load_scenario("covered_cell")
    assert not scenario.coverage.allow_blind_regions and uses_world_tracker(scenario)
    low, high = scenario.coverage.head_heights
    heights = np.round(np.arange(low, high + 1e-9, scenario.coverage.height_step), 4)
    result = compute_coverage(scenario, heights_m=heights, grid_step_m=scenario.coverage.grid_step)
    assert not result.holes().any()
    # Every point a person can reach is seen at every height; what is blind is over the table.
    reachable = result.inside & result.reachable
    assert np.all(result.covered[:, reachable])
    assert np.all(result.covered_fraction_reachable() == 1.0)
    assert coverage_verdict(scenario, source="covered_cell") == ""


def test_covered_cell_uses_the_fewest_cameras_the_boundary_allows():
    scenario = load_scenario("covered_cell")
    tallest = scenario.coverage.head_heights[1]
    bound = straight_down_camera_lower_bound(scenario, head_height_m=tallest)
    assert len(scene_cameras(scenario)) == bound
    # The bound grows with the head height (the footprint shrinks), and one camera fewer than
    # the bound leaves part of the boundary blind: removing any camera opens a hole.
    assert straight_down_camera_lower_bound(scenario, head_height_m=1.5) < bound
    for k in range(bound):
        fewer = load_scenario("covered_cell")
        fewer.cameras = [c for i, c in enumerate(fewer.cameras) if i != k]
        result = compute_coverage(fewer, heights_m=np.array([tallest]), grid_step_m=0.04)
        assert result.holes().any(), f"without camera {k}"


def test_the_default_cell_sees_a_walker_through_its_five_cameras_and_stops_in_red():
    """The default chain end to end (rendered, five cameras, world tracker): one_operator's walk
    into red is seen zone for zone as it truly is, and the arm is stopped while he is in red."""
    scenario = load_scenario("one_operator", scenario_text="{perception: rendered, duration: 5.5}")
    assert len(scenario.cameras) == 5
    log = simulate(scenario=scenario)
    summary = summarize(log)
    assert summary["closest_zone_sequence"] == ["green", "yellow", "red", "yellow"]
    assert summary["closest_zone_sequence"] == summary["closest_zone_sequence_true"]
    assert summary["stops"] == 1 and not summary["contact_while_moving"]
    red = log.closest[:, 1] == int(Zone.RED)
    assert red.any() and np.all(log.protective_stop[red] == 1.0)


def test_the_six_camera_cell_sees_the_zones_its_position_allowance_grows_and_five_do_not():
    """six_camera_cell's Z_d = 3 cm grows S_b to 1.579 m; its six cameras leave no hole there,
    the default cell's five, under the same Z_d, do (README "Z_d for the offsets")."""
    from barrierless.scenario import scenario_ssm

    scenario = load_scenario("six_camera_cell")
    assert scenario.ssm.operator_position_uncertainty == 0.03
    assert len(scene_cameras(scenario)) == 6 and uses_world_tracker(scenario)
    default = scenario_ssm(load_scenario("two_operators"))
    assert abs(scenario_ssm(scenario).S_b_m - (default.S_b_m + 0.03)) < 1e-12
    # No reachable hole at any of the scenario's head heights, on its grid.
    assert coverage_verdict(scenario, source="six_camera_cell") == ""
    five = load_scenario(
        "two_operators", scenario_text="{ssm: {operator_position_uncertainty: 0.03}}"
    )
    tallest = np.array([scenario.coverage.head_heights[1]])
    assert (
        compute_coverage(five, heights_m=tallest, grid_step_m=five.coverage.grid_step).holes().any()
    )
