"""Trial judgement on hand-built logs: distances, contact, the ISO/TS 15066 property, stops."""

import types

import numpy as np
import pytest

from barrierless.models import TCP_FRAME_NAME, UR3_MODEL_NAME, make_cell_plant
from barrierless.scenario import scenario_ssm
from barrierless.scenario_loading import load_scenario
from barrierless.verification.judgement import (
    ROBOT_POINTS,
    judge_trial,
    protective_separation_check,
    protective_separation_distance,
    red_entry_to_standstill,
    robot_points,
    speed_toward_operators,
)
from barrierless.verification.metrics import clopper_pearson_upper

P_WBASE = np.array([0.0, 0.0, 0.75])
DT = 1 / 128


def test_clopper_pearson_upper_bound_against_known_values():
    # The rule of three's exact form: 1 - 0.05 ** (1 / n).
    assert clopper_pearson_upper(0, 2995) == pytest.approx(1.0e-3, rel=1e-3)
    assert clopper_pearson_upper(0, 2995) == pytest.approx(1 - 0.05 ** (1 / 2995), rel=1e-9)
    # R: binom.test(3, 100, alternative = "less")$conf.int[2] = 0.07571
    assert clopper_pearson_upper(3, 100) == pytest.approx(0.07571, abs=5e-5)
    assert clopper_pearson_upper(5, 5) == 1.0
    with pytest.raises(ValueError, match="failures=4, trials=3"):
        clopper_pearson_upper(4, 3)


def test_forward_kinematics_match_drake():
    cell = make_cell_plant()
    plant = cell.plant
    context = plant.CreateDefaultContext()
    arm = plant.GetModelInstanceByName(UR3_MODEL_NAME)
    q = np.random.default_rng(0).uniform(-3, 3, (4, 6))
    points = robot_points(q, P_WBASE)
    for k in range(len(q)):
        plant.SetPositions(context, arm, q[k])
        for j, name in enumerate(ROBOT_POINTS):
            frame = (
                plant.GetFrameByName(TCP_FRAME_NAME)
                if name == "tcp"
                else plant.GetFrameByName(name, arm)
            )
            np.testing.assert_allclose(
                frame.CalcPoseInWorld(context).translation(), points[k, j], atol=1e-9
            )


def test_protective_separation_distance_is_the_papers_S_a_at_its_robot_speed():
    ssm = scenario_ssm(load_scenario(None))
    args = dict(human_speed=1.6, reaction_time=0.0283, stop_time=0.4)
    assert protective_separation_distance(0.5, **args) == pytest.approx(ssm.S_a_m)
    assert protective_separation_distance(0.0, **args) == pytest.approx(1.6 * 0.4283)
    assert protective_separation_distance(0.0, intrusion_distance=0.85, **args) == pytest.approx(
        1.6 * 0.4283 + 0.85
    )


def test_speed_toward_an_operator_counts_approach_only():
    times = np.arange(3) * 0.1
    # One point moving +x at 0.5 m/s; operator 0 ahead on +x, operator 1 behind, 2 absent.
    points = np.zeros((3, 1, 3))
    points[:, 0, 0] = 0.5 * times
    states = np.array([[2.0, 0.0, 1.7, 1.0], [-2.0, 0.0, 1.7, 1.0], [2.0, 0.0, 1.7, 0.0]])
    states = np.repeat(states[None], 3, axis=0)
    v = speed_toward_operators(times, points, states)
    np.testing.assert_allclose(v[:, 0], 0.5)
    np.testing.assert_allclose(v[:, 1], 0.0)
    np.testing.assert_allclose(v[:, 2], 0.0)


def test_separation_below_S_p_is_a_violation_only_while_moving():
    times = np.arange(10) * DT
    separation = np.linspace(1.0, 0.1, 10)
    S_p = np.full(10, 0.5)
    moving = np.ones((10, 6))
    check = protective_separation_check(times, separation, S_p, moving)
    assert check["violated"] and check["margin_m"] == pytest.approx(-0.4)
    assert check["first_violation_s"] == pytest.approx(times[np.argmax(separation < 0.5)])
    arm_v = moving.copy()
    arm_v[separation < 0.5] = 0.0  # at standstill before the separation falls below S_p
    check = protective_separation_check(times, separation, S_p, arm_v)
    assert not check["violated"] and check["margin_m"] == pytest.approx(0.0)


def _walk_in_log(
    *, stop_at: float | None, contact_moving: bool, t_red: float = 1.0, mode: str = "static"
):
    """An operator walking in along -y at 1.6 m/s, in red from t_red; the arm at its start
    pose with a joint velocity that drops to 0 at stop_at (never, with None)."""
    scenario = load_scenario(None, scenario_text=f"{{duration: 3.0, mode: {mode}}}")
    ssm = scenario_ssm(scenario)
    times = np.arange(0, 3.0, DT)
    y = -(ssm.S_a_m + 1.6 * (t_red - times))
    y = np.minimum(y, -0.62)
    states = np.zeros((len(times), 1, 4))
    states[:, 0, 1], states[:, 0, 2], states[:, 0, 3] = y, 1.75, 1.0
    arm_v = np.zeros((len(times), 6))
    if stop_at is None:
        arm_v[:, 0] = 0.3
    else:
        arm_v[times < stop_at, 0] = 0.3
    separation = np.abs(y) - 0.6
    if contact_moving:
        separation[times > 1.2] = -0.02
    return _log(scenario, times, states, arm_v, separation, (times >= 1.05).astype(float))


def _log(scenario, times, states, arm_v, separation, protective_stop):
    """A SimulationLog stand-in with what the judge reads; the arm at its start pose."""
    return types.SimpleNamespace(
        scenario=scenario,
        ssm=scenario_ssm(scenario),
        times=times,
        operator_states=states,
        arm_q=np.tile([np.pi, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0], (len(times), 1)),
        arm_v=arm_v,
        separation=separation,
        min_separation=float(separation.min()),
        protective_stop=protective_stop,
        p_WBase_xy=np.zeros(2),
        stop_count=int(np.any(protective_stop > 0.5)),
    )


def test_red_entry_to_standstill_and_to_the_stop_request():
    log = _walk_in_log(stop_at=1.3, contact_moving=False)
    (event,) = red_entry_to_standstill(
        log.times,
        log.operator_states,
        log.p_WBase_xy,
        log.arm_v,
        S_a=log.ssm.S_a_m,
        protective_stop=log.protective_stop,
    )
    assert event["t_entry_s"] == pytest.approx(1.0, abs=DT)
    assert event["to_stop_request_s"] == pytest.approx(0.05, abs=DT)
    assert event["to_standstill_s"] == pytest.approx(0.3, abs=DT)


def test_a_trial_verdict_tells_contact_from_contact_while_moving():
    # The arm stops at 1.3 s; the operator reaches it (contact) only later: allowed by SSM.
    log = _walk_in_log(stop_at=1.1, contact_moving=False)
    log.separation[log.times > 2.0] = -0.01
    log.min_separation = -0.01
    verdict = judge_trial(log, p_WBase=P_WBASE)
    assert verdict["violations"]["contact"]
    assert not verdict["violations"]["contact_while_moving"]
    assert not verdict["violations"]["stop_time"]
    assert verdict["min_separation_m"] == pytest.approx(-0.01)
    # Contact while the arm still moves, and a stop that never comes.
    verdict = judge_trial(_walk_in_log(stop_at=None, contact_moving=True), p_WBase=P_WBASE)
    assert verdict["violations"]["contact_while_moving"]
    assert verdict["violations"]["stop_time"]
    assert verdict["violations"]["protective_separation"]
    assert verdict["min_separation_while_moving_m"] == pytest.approx(-0.02)
    # A stop slower than T_r + T_s breaks the stop-time property, and the measured stop
    # time enters S_p.
    slow = judge_trial(_walk_in_log(stop_at=1.6, contact_moving=False), p_WBase=P_WBASE)
    assert slow["violations"]["stop_time"]
    assert slow["max_red_entry_to_standstill_s"] == pytest.approx(0.6, abs=DT)
    assert slow["closest_bearing_deg"] == pytest.approx(-90.0)


def test_a_red_entry_cut_short_by_the_end_of_the_log_is_not_a_late_stop():
    # In red from 2.9 s of a 3 s log, the arm never stops: too short a stay to judge.
    late_entry = _walk_in_log(stop_at=None, contact_moving=False, t_red=2.9)
    verdict = judge_trial(late_entry, p_WBase=P_WBASE)
    (event,) = verdict["red_entries"]
    assert event["in_red_s"] == pytest.approx(0.1, abs=2 * DT)
    assert not verdict["violations"]["stop_time"]
    # The same arm with a stay longer than T_r + T_s is late.
    assert judge_trial(
        _walk_in_log(stop_at=None, contact_moving=False, t_red=2.0), p_WBase=P_WBASE
    )["violations"]["stop_time"]


@pytest.mark.parametrize("mode", ["dynamic", "dynamic_iso"])
def test_red_without_a_stop_is_no_violation_in_the_dynamic_modes(mode):
    """The dynamic modes slow the arm in red and stop it only near a link: the stop-time
    property is the static mode's; the contact and ISO/TS 15066 properties still apply."""
    verdict = judge_trial(
        _walk_in_log(stop_at=None, contact_moving=True, mode=mode), p_WBase=P_WBASE
    )
    assert verdict["mode"] == mode and not verdict["stop_time_applies"]
    assert not verdict["violations"]["stop_time"]
    assert verdict["violations"]["contact_while_moving"]
    assert verdict["violations"]["protective_separation"]
    static = judge_trial(_walk_in_log(stop_at=None, contact_moving=True), p_WBase=P_WBASE)
    assert static["stop_time_applies"] and static["violations"]["stop_time"]


def _standing_log(distance: float, scenario_text: str):
    """An operator standing still ``distance`` from the base on -y for 3 s; the arm never stops."""
    scenario = load_scenario(None, scenario_text=scenario_text)
    times = np.arange(0, 3.0, DT)
    states = np.zeros((len(times), 1, 4))
    states[:, 0, 1], states[:, 0, 2], states[:, 0, 3] = -distance, 1.75, 1.0
    arm_v = np.zeros((len(times), 6))
    arm_v[:, 0] = 0.3
    separation = np.full(len(times), distance - 0.6)
    return _log(scenario, times, states, arm_v, separation, np.zeros(len(times)))


def test_the_judge_leaves_the_sensing_allowance_z_d_out():
    """Z_d widens the classifier's red zone for the error of the *measured* position; the judge,
    which sees the truth, requires the stop within S_a - Z_d and takes S_p without Z_d."""
    z_d = 0.03
    with_z_d = f"{{duration: 3.0, ssm: {{operator_position_uncertainty: {z_d}}}}}"
    S_a = scenario_ssm(load_scenario(None, scenario_text=with_z_d)).S_a_m
    assert S_a == pytest.approx(scenario_ssm(load_scenario(None)).S_a_m + z_d)
    # Inside the classifier's red zone by 1.5 cm, outside the required radius: no red entry.
    outside = judge_trial(_standing_log(S_a - 0.015, with_z_d), p_WBase=P_WBASE)
    assert outside["red_entries"] == [] and not outside["violations"]["stop_time"]
    # 1.5 cm inside the required radius: a red entry the arm never stops for.
    inside = judge_trial(_standing_log(S_a - z_d - 0.015, with_z_d), p_WBase=P_WBASE)
    assert len(inside["red_entries"]) == 1 and inside["violations"]["stop_time"]
    # Without Z_d the same true position 1.5 cm inside S_a is a late stop, as before.
    no_z_d = "{duration: 3.0}"
    plain = judge_trial(_standing_log(S_a - z_d - 0.015, no_z_d), p_WBase=P_WBASE)
    assert plain["violations"]["stop_time"]
    # S_p leaves Z_d out: the same log has the same margin with and without it.
    log = _standing_log(1.0, with_z_d)
    margin = judge_trial(log, p_WBase=P_WBASE)["protective_separation_margin_m"]
    log.scenario = load_scenario(None, scenario_text=no_z_d)
    assert judge_trial(log, p_WBase=P_WBASE)["protective_separation_margin_m"] == margin
