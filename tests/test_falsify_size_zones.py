"""Falsification (cross-entropy search) and zone sizing (bisection on C)."""

import json

import numpy as np
import pytest

from barrierless.apps.cli import main
from barrierless.scenario_loading import load_scenario
from barrierless.verification import size_zones as sizing
from barrierless.verification.falsify import (
    approach_operator,
    cross_entropy_search,
    parameter_bounds,
)


def test_the_cross_entropy_search_finds_the_minimum_of_a_known_function():
    target = np.array([0.3, -0.7])
    result = cross_entropy_search(
        lambda x: float(np.sum((x - target) ** 2)),
        lower=np.array([-1.0, -1.0]),
        upper=np.array([1.0, 1.0]),
        seed=0,
        population=30,
        elite=6,
        iterations=12,
    )
    np.testing.assert_allclose(result.best_x, target, atol=0.05)
    assert result.evaluations == 360
    assert result.history[-1]["best_m"] <= result.history[0]["best_m"]


def test_an_approach_operator_takes_its_parameters_and_stops_at_the_table():
    scenario = load_scenario(
        "one_operator", scenario_text="{verification: {bearings_deg: [[-135, -45]]}}"
    )
    lower, upper = parameter_bounds(scenario)
    assert lower[0] == -135 and upper[0] == -45 and (lower[1], upper[1]) == (0.0, 1.0)
    op = approach_operator(scenario, [-90.0, 0.5, 1.8, 0.2], routine_period=4.0, p_base_xy=[0, 0])
    assert op.start_time == pytest.approx(2.0) and op.height == 1.8
    np.testing.assert_allclose(op.path[1].xy, [0.0, -0.6], atol=1e-5)


def test_size_zones_bisects_to_the_least_safe_margin(monkeypatch, tmp_path):
    tried = []

    def fake(scenario, C, **kwargs):
        tried.append(C)
        return {"C": C, "safe": C >= 0.42, "trials_run": 5, "violating_index": None}

    monkeypatch.setattr(sizing, "check_margin", fake)
    result = sizing.size_zones(
        load_scenario(None), seed=0, trials=299, out=tmp_path, low=0.0, high=1.2, tolerance=0.05
    )
    assert 0.42 <= result["C_m"] <= 0.42 + 0.05
    assert tried[:2] == [1.2, 0.0]
    assert result["violation_rate_upper_95"] == pytest.approx(0.01, rel=0.01)
    assert result["S_a_m"] == pytest.approx(0.79943 + result["C_m"], abs=1e-4)


def test_size_zones_checks_a_margin_with_a_real_verification_run(tmp_path):
    scenario = load_scenario(
        "worst_case_approach",
        scenario_text="{perception: ground_truth, station: {arm: kinematic}, "
        "verification: {operators_max: 1, approach_fraction: 1.0, bearings_deg: [[-100, -80]], "
        "trial_duration: 3.0}}",
    )
    unsafe = sizing.check_margin(scenario, 0.0, seed=3, trials=4, out=tmp_path)
    assert not unsafe["safe"] and unsafe["violating_index"] is not None
    # Run again: the folder's results answer at once.
    again = sizing.check_margin(scenario, 0.0, seed=3, trials=4, out=tmp_path)
    assert again["violating_index"] == unsafe["violating_index"]


def test_falsify_command_finds_moving_contact_in_the_worst_case_cell(tmp_path):
    out = tmp_path / "falsify"
    argv = ["falsify", "--scenario", "worst_case_approach", "--arm", "kinematic"]
    argv += ["--perception", "ground_truth", "--iterations", "2", "--population", "4"]
    argv += ["--elite", "2", "--duration", "3.0", "--out", str(out), "--quiet"]
    argv += ["--scenario_text", "{verification: {bearings_deg: [[-120, -60]]}}"]
    assert main(argv) == 0
    found = json.loads((out / "falsify.json").read_text())
    assert found["evaluations"] == 8
    assert found["robustness_m"] < 0.0  # the extended, sweeping arm is hit while moving
    assert found["arm_moved"] is True
    assert found["verdict"]["violations"]["contact_while_moving"]
    assert (out / "worst_case" / "replay.html").stat().st_size > 0
    replay = load_scenario(str(out / "worst_case.yaml"))
    assert len(replay.operators) == 1


def test_size_zones_says_whether_the_cameras_see_the_protective_area_its_zones_need(
    monkeypatch, tmp_path, capsys
):
    """Larger zones widen the protective area: at C = 0.9 m (radius 2.45 m) the default
    cell's five cameras no longer see all of it, and size-zones says so beside the C."""

    def sized(scenario, **_kwargs):
        return {"C_m": 0.9, "S_a_m": 1.7, "S_b_m": 2.45, "violation_rate_upper_95": 0.01}

    monkeypatch.setattr(sizing, "size_zones", sized)
    argv = ["size-zones", "--mode", "static", "--scenario", "two_operators"]
    assert main([*argv, "--out", str(tmp_path), "--quiet"]) == 0
    result = json.loads((tmp_path / "size_zones.json").read_text())
    assert "blind regions that people can reach" in result["coverage_at_C"]
    assert "C = 0.900 m" in result["coverage_at_C"]
    assert "coverage with these zones" in capsys.readouterr().out


def test_size_zones_says_when_its_trials_are_too_short_to_reach_red(monkeypatch, tmp_path, capsys):
    def sized(scenario, **_kwargs):
        return {"C_m": None, "S_a_m": None, "S_b_m": None, "violation_rate_upper_95": None}

    monkeypatch.setattr(sizing, "size_zones", sized)
    argv = ["size-zones", "--scenario", "worst_case_approach", "--out", str(tmp_path), "--quiet"]
    # (No C found: exit status 1, the report written all the same.)
    assert main([*argv, "--scenario_text", "{verification: {trial_duration: 0.5}}"]) == 1
    result = json.loads((tmp_path / "size_zones.json").read_text())
    assert result["trial_warning"].startswith("TRIALS TOO SHORT TO REACH THE ROBOT")
    assert capsys.readouterr().out.count("TRIALS TOO SHORT") == 1
    assert main(argv) == 1  # 10 s trials: no warning
    assert "trial_warning" not in json.loads((tmp_path / "size_zones.json").read_text())
