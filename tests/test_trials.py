"""Trials without rebuilding: one built cell, its Context reset between trials."""

import dataclasses

import numpy as np
import pytest

from barrierless.diagrams.cell import build_cell
from barrierless.diagrams.simulate import TrialRunner, simulate
from barrierless.diagrams.station import station_parts
from barrierless.scenario import Operator, PathPoint
from barrierless.scenario_loading import load_scenario
from barrierless.systems.operators import PARKED_XY, STATE_SIZE

DURATION = "{duration: 3.0}"


def _walker(name, height, body_radius, start, end, speed, start_time):
    return Operator(
        name=name,
        height=height,
        body_radius=body_radius,
        start_time=start_time,
        path=[
            PathPoint(xy=list(start), speed=speed),
            PathPoint(xy=list(end), speed=speed, pause=1.0),
        ],
    )


TALL_FAST = _walker("tall", 1.95, 0.26, (0.0, -2.6), (0.0, -0.6), 2.0, 0.2)
SHORT_SLOW = _walker("short", 1.50, 0.18, (0.5, -2.6), (0.3, -0.7), 1.0, 0.0)


def _same_run(a, b):
    np.testing.assert_array_equal(a.times, b.times)
    for name in ("operator_states", "seen_states", "speed_scale", "arm_q", "separation"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=1e-9, err_msg=name)
    assert a.min_separation == pytest.approx(b.min_separation, abs=1e-9)
    assert a.stop_count == b.stop_count


def test_a_reused_cell_runs_each_trial_as_a_freshly_built_one():
    scenario = load_scenario("worst_case_approach", scenario_text=DURATION)
    runner = TrialRunner(build_cell(scenario))
    first = runner.run()
    trial = runner.run(operators=[TALL_FAST])
    again = runner.run()
    fresh = simulate(scenario=dataclasses.replace(scenario, operators=[TALL_FAST]))
    _same_run(trial, fresh)
    _same_run(again, first)
    # The trial really differs: its operator is taller and meets the arm sooner and harder.
    assert trial.operator_states[-1, 0, 2] == pytest.approx(1.95)
    assert trial.min_separation != pytest.approx(first.min_separation, abs=1e-3)


def test_a_cell_logging_only_the_judged_signals_gives_the_same_verdict():
    """What a verification cell runs (`engine.worker_cell`): only the signals the judgement
    reads are logged; those samples and the verdict are the full cell's, bit for bit."""
    import json

    from barrierless.verification.engine import _json_ready
    from barrierless.verification.judgement import JUDGED_SIGNALS, judge_trial

    scenario = load_scenario("worst_case_approach", scenario_text=DURATION)
    full_cell = build_cell(scenario)
    judged_cell = build_cell(scenario, logged_signals=JUDGED_SIGNALS)
    assert sorted(judged_cell.loggers) == sorted(JUDGED_SIGNALS)
    full = TrialRunner(full_cell).run(operators=[TALL_FAST])
    judged = TrialRunner(judged_cell).run(operators=[TALL_FAST])
    for name in ("times", "operator_states", "protective_stop", "arm_q", "arm_v", "separation"):
        np.testing.assert_array_equal(getattr(judged, name), getattr(full, name), err_msg=name)
    assert judged.min_separation == full.min_separation
    assert judged.stop_count == full.stop_count > 0
    for name in ("seen_states", "zones", "distances", "closest", "speed_scale", "path_speed"):
        assert getattr(judged, name) is None, name
    assert "zones" not in judged.arrays() and "zones" in full.arrays()

    def verdict(log):
        return json.dumps(_json_ready(judge_trial(log, p_WBase=full_cell.p_WBase)))

    assert verdict(judged) == verdict(full)


def test_a_cell_refuses_to_log_an_unknown_signal():
    scenario = load_scenario("worst_case_approach", scenario_text=DURATION)
    with pytest.raises(ValueError, match="'speed'"):
        build_cell(scenario, logged_signals=["separation", "speed"])
    with pytest.raises(ValueError, match="logged_signals=\\[\\]"):
        build_cell(scenario, logged_signals=[])


def test_unused_slots_stand_parked_and_are_not_seen():
    scenario = load_scenario("worst_case_approach", scenario_text=DURATION)
    runner = TrialRunner(build_cell(scenario, max_operators=3))
    log = runner.run(operators=[SHORT_SLOW, TALL_FAST])
    states = log.operator_states.reshape(len(log.times), 3, STATE_SIZE)
    assert np.all(states[:, :2, 3] == 1.0)
    assert np.all(states[:, 2, 3] == 0.0)
    np.testing.assert_allclose(states[-1, 2, :2], [PARKED_XY[0] + 20.0, PARKED_XY[1]])
    # The safety function sees two people; the parked slot is never classified.
    assert np.all(log.zones[:, 2] == -1)
    fresh = simulate(scenario=dataclasses.replace(scenario, operators=[SHORT_SLOW, TALL_FAST]))
    np.testing.assert_allclose(log.separation, fresh.separation, atol=1e-9)
    assert log.stop_count == fresh.stop_count


def test_a_trial_with_more_operators_than_slots_is_refused():
    runner = TrialRunner(build_cell(load_scenario("worst_case_approach")))
    with pytest.raises(ValueError, match="2 operators do not fit the cell's 1 operator slots"):
        runner.run(operators=[SHORT_SLOW, TALL_FAST], duration=0.1)


def test_a_trial_operator_is_validated_as_a_scenario_operator():
    runner = TrialRunner(build_cell(load_scenario("worst_case_approach")))
    bad = dataclasses.replace(TALL_FAST, height=-1.0)
    with pytest.raises(ValueError, match=r"operators\[0\]\.height"):
        runner.run(operators=[bad], duration=0.1)


def test_a_trial_seed_reaches_the_camera_noise_and_a_reset_restores_the_scenario_seed():
    scenario = load_scenario("one_operator", scenario_text="{perception: rendered, cameras: []}")
    cell = build_cell(scenario)
    (camera,) = station_parts(cell.station, scenario).camera_models.values()
    context = cell.diagram.CreateDefaultContext()
    camera_context = camera.GetMyContextFromRoot(context)
    cell.set_trial(context, seed=12345)
    assert camera.get_seed(camera_context) == 12345
    cell.set_trial(context)
    assert camera.get_seed(camera_context) == scenario.random_seed
