"""Tests for SpeedScaledTrajectorySource: speed scaling, stops, limits, loop and gripper."""

from __future__ import annotations

import re
from collections.abc import Callable

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator

from barrierless.systems.nominal_path import NominalPath, plan_nominal_path
from barrierless.systems.trajectory_source import SpeedScaledTrajectorySource

# A synthetic pick-and-place loop: home, above pick, pick (close), above pick, above place,
# place (open), above place, home.
HOME = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]
PICK_ABOVE = [0.6, -1.3, 1.6, -1.9, -1.57, 0.6]
PICK = [0.6, -1.1, 1.7, -2.2, -1.57, 0.6]
PLACE_ABOVE = [-0.7, -1.3, 1.6, -1.9, -1.57, -0.7]
PLACE = [-0.7, -1.1, 1.7, -2.2, -1.57, -0.7]
Q_WAYPOINTS = np.array([HOME, PICK_ABOVE, PICK, PICK_ABOVE, PLACE_ABOVE, PLACE, PLACE_ABOVE, HOME])
PICK_INDEX, PLACE_INDEX = 2, 5
GRIPPER_CLOSED = [False, False, True, True, True, False, False, False]
# UR3 speed limits (facts.md): 180 deg/s base/shoulder/elbow, 360 deg/s wrists.
V_MAX = np.array([np.pi] * 3 + [2.0 * np.pi] * 3)
# The measured category-0 stops (facts.md) brake ~3.2 rad/s in 0.154-0.159 s on base and
# shoulder, ~20 rad/s^2. A controlled motion plans with half of that braking capacity on the
# big joints, 10 rad/s^2, and twice it, 20 rad/s^2, on the lighter wrists.
A_MAX = np.array([10.0] * 3 + [20.0] * 3)
STOP_TIME_S = 0.4  # SSM T_s
PERIOD_S = 0.008  # UR controller, 125 Hz
DWELL_S = 0.3


def make_path(**overrides) -> NominalPath:
    kwargs = dict(
        q_waypoints=Q_WAYPOINTS,
        gripper_closed=GRIPPER_CLOSED,
        dwell_s=DWELL_S,
        velocity_limits=V_MAX,
        acceleration_limits=A_MAX,
        stop_time_s=STOP_TIME_S,
        update_period_s=PERIOD_S,
    )
    kwargs.update(overrides)
    return plan_nominal_path(**kwargs)


def make_source(**overrides) -> SpeedScaledTrajectorySource:
    """Plans the test loop and builds a source on it; the path input stays unconnected."""
    source_kwargs = {
        name: overrides.pop(name) for name in ("initial_speed_scale",) if name in overrides
    }
    path = make_path(**overrides)
    return SpeedScaledTrajectorySource(
        default_path=path, update_period_s=path.update_period_s, **source_kwargs
    )


@pytest.fixture(scope="module")
def source() -> SpeedScaledTrajectorySource:
    return make_source()


@pytest.fixture(scope="module")
def path(source) -> NominalPath:
    return source.default_path()


def simulate(
    system: SpeedScaledTrajectorySource, scale_at: Callable[[float], float], duration_s: float
) -> dict[str, np.ndarray]:
    """Runs the system in a Simulator and samples every output once per update period.

    The scale for the update at t = k * period is scale_at(t); sample k is read half a period
    later (clear of rounding in the event times), i.e. after that update, and stamped with t.
    """
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    port = system.get_input_port(0)
    names = [system.get_output_port(i).get_name() for i in range(system.num_output_ports())]
    log: dict[str, list] = {name: [] for name in names}
    log["t"] = []
    log["scale"] = []
    simulator.Initialize()
    for k in range(round(duration_s / PERIOD_S)):
        t = k * PERIOD_S
        scale = scale_at(t)
        port.FixValue(context, [scale])
        simulator.AdvanceTo(t + 0.5 * PERIOD_S)
        log["t"].append(t)
        log["scale"].append(scale)
        for name in names:
            log[name].append(system.GetOutputPort(name).Eval(context).copy())
    out = {name: np.array(values) for name, values in log.items()}
    for name in ("path_time", "path_speed", "gripper_opening", "gripper_closed", "waypoint_index"):
        out[name] = out[name][:, 0]
    return out


def nominal(system: SpeedScaledTrajectorySource, taus: np.ndarray) -> tuple[np.ndarray, ...]:
    values = [system.eval_nominal(tau) for tau in taus]
    return tuple(np.array(v) for v in zip(*values, strict=True))


def test_ports_and_feedthrough(source):
    sizes = {
        source.get_output_port(i).get_name(): source.get_output_port(i).size()
        for i in range(source.num_output_ports())
    }
    assert sizes == {
        "position": 6,
        "velocity": 6,
        "state": 12,
        "gripper_opening": 1,
        "gripper_closed": 1,
        "path_time": 1,
        "path_speed": 1,
        "waypoint_index": 1,
        "path_switches": 1,
        "rejected_paths": 1,
    }
    assert source.get_input_port(0).get_name() == "speed_scale"
    assert source.get_input_port(0).size() == 1
    assert source.get_input_port(1).get_name() == "path"
    # Outputs come from the state only: no algebraic loop through speed_scale or path.
    for i in range(source.num_output_ports()):
        assert not source.HasDirectFeedthrough(0, i)
        assert not source.HasDirectFeedthrough(1, i)
    context = source.CreateDefaultContext()
    q_nom, _, _ = source.eval_nominal(0.0)
    np.testing.assert_array_equal(source.GetOutputPort("position").Eval(context), q_nom)


def test_the_command_is_the_path_at_the_path_time_and_speed(source, path):
    """position, velocity and gripper_opening (kept in the state by the update) are exactly
    q_nom(tau), q_nom'(tau) sigma and the opening at tau, for the path time and speed shown,
    through a slow-down, a stop and a resume; ``state`` is position then velocity."""
    out = simulate(source, lambda t: 1.0 if t < 0.6 else (0.0 if t < 1.2 else 0.4), 2.0)
    assert np.ptp(out["path_speed"]) == 1.0  # it stopped and ran at full speed
    for k in range(len(out["t"])):
        tau, sigma = out["path_time"][k], out["path_speed"][k]
        q, qd, opening = path.motion(tau, speed=sigma)
        np.testing.assert_array_equal(out["position"][k], q)
        np.testing.assert_array_equal(out["velocity"][k], qd)
        assert out["gripper_opening"][k] == opening
        np.testing.assert_array_equal(out["state"][k], np.r_[q, qd])


def test_half_speed_after_transition(source, path):
    switch_s = 1.0
    out = simulate(source, lambda t: 1.0 if t < switch_s else 0.5, 3.0)
    sigma, tau, qd = out["path_speed"], out["path_time"], out["velocity"]
    assert np.all(np.diff(tau) > 0.0)  # no wrap inside this window (T_loop > 3 s)
    before = out["t"] < switch_s
    np.testing.assert_array_equal(sigma[before], 1.0)
    np.testing.assert_allclose(np.diff(tau[before]) / PERIOD_S, 1.0, rtol=0, atol=1e-9)
    settled = np.flatnonzero((out["t"] >= switch_s) & (sigma == 0.5))
    assert settled.size > 0
    first = settled[0]
    # The ruckig transition ends well within the stop bound and stays at 0.5 afterwards.
    assert out["t"][first] - switch_s <= path.limits.stopping_time_bound_s
    assert np.all(sigma[first:] == 0.5)
    np.testing.assert_allclose(np.diff(tau[first:]) / PERIOD_S, 0.5, rtol=0, atol=1e-6)
    _, qd_nom, _ = nominal(source, tau[first:])
    np.testing.assert_allclose(qd[first:], 0.5 * qd_nom, rtol=0, atol=1e-12)
    assert np.max(np.abs(qd[first:])) > 0.1  # the arm is moving, so the check says something


def test_stop_holds_and_resumes_on_path(source):
    stop_s, resume_s = 1.0, 2.0
    out = simulate(source, lambda t: 0.0 if stop_s <= t < resume_s else 1.0, 3.5)
    t, tau, sigma, q, qd = (
        out["t"],
        out["path_time"],
        out["path_speed"],
        out["position"],
        out["velocity"],
    )
    assert np.max(np.abs(qd[t < stop_s][-1])) > 0.5  # moving fast when the stop comes
    still = (t >= stop_s) & (sigma == 0.0) & np.all(qd == 0.0, axis=1)
    first = np.flatnonzero(still)[0]
    assert t[first] - stop_s <= STOP_TIME_S
    held = (t >= t[first]) & (t < resume_s)
    assert np.all(still[held])
    np.testing.assert_array_equal(q[held], np.broadcast_to(q[first], q[held].shape))
    np.testing.assert_array_equal(tau[held], tau[first])
    # Along the path throughout: decelerating, held and resuming.
    q_nom, qd_nom, _ = nominal(source, tau)
    np.testing.assert_allclose(q, q_nom, rtol=0, atol=1e-12)
    np.testing.assert_allclose(qd, qd_nom * sigma[:, None], rtol=0, atol=1e-12)
    # Resumes from the held tau: tau never jumps or goes back, q moves continuously.
    steps = np.diff(tau)
    assert np.all(steps >= 0.0) and np.all(steps <= PERIOD_S * (1 + 1e-9))
    assert np.all(np.abs(np.diff(q, axis=0)) <= V_MAX * PERIOD_S)
    after = t >= resume_s
    assert tau[after][0] - tau[first] <= PERIOD_S
    assert sigma[-1] == 1.0 and tau[-1] > tau[first] + 0.5


def test_joint_limits_hold_with_random_scale_switches(source, path):
    rng = np.random.default_rng(20240611)
    switch_times = np.cumsum(rng.uniform(0.05, 0.6, size=60))
    choices = [0.0, 0.1, 0.25, 0.5, 1.0, 1.7, -0.3, np.nan]
    values = [rng.uniform() if rng.uniform() < 0.3 else rng.choice(choices) for _ in switch_times]

    def scale_at(t: float) -> float:
        i = np.searchsorted(switch_times, t, side="right")
        return 1.0 if i == 0 else values[i - 1]

    duration_s = 3.0 * path.duration
    out = simulate(source, scale_at, duration_s)
    q, qd, tau, sigma = out["position"], out["velocity"], out["path_time"], out["path_speed"]
    assert np.any(np.diff(tau) < 0.0)  # a full loop went by
    assert np.all((sigma >= 0.0) & (sigma <= 1.0))
    assert np.all(np.abs(qd) <= V_MAX * (1 + 1e-9))
    accel_ratio = np.abs(np.diff(q, 2, axis=0)) / PERIOD_S**2 / A_MAX
    assert np.max(accel_ratio) <= 1 + 1e-3
    assert np.max(np.abs(np.diff(qd, axis=0)) / PERIOD_S / A_MAX) <= 1 + 1e-6
    assert np.max(accel_ratio) > 0.5  # transitions do use the headroom
    # d(tau)/dt = sigma: per period, tau grows by the mean of sigma, which differs from the
    # trapezoid of the sampled sigma by at most sigma_ddot_max * period^2 / 12.
    rate = np.diff(tau) / PERIOD_S
    trapezoid = 0.5 * (sigma[1:] + sigma[:-1])
    no_wrap = rate >= 0.0
    tolerance = path.limits.acceleration * PERIOD_S**2 / 12.0 + 1e-9
    assert np.all(np.abs(rate - trapezoid)[no_wrap] <= tolerance)
    low, high = Q_WAYPOINTS.min(axis=0), Q_WAYPOINTS.max(axis=0)
    assert np.all((q >= low - 1e-12) & (q <= high + 1e-12))
    # Every stop (0, negative or NaN) held long enough reaches standstill within T_s.
    scale = np.nan_to_num(out["scale"], nan=0.0)
    stopped = (sigma == 0.0) & np.all(qd == 0.0, axis=1)
    starts = np.flatnonzero((scale <= 0.0) & np.r_[True, scale[:-1] > 0.0])
    checked = 0
    for start in starts:
        window = np.flatnonzero(out["t"] >= out["t"][start] + STOP_TIME_S)
        if window.size == 0 or np.any(scale[start : window[0] + 1] > 0.0):
            continue
        assert stopped[window[0]], f"not stopped {STOP_TIME_S} s after t={out['t'][start]}"
        checked += 1
    assert checked >= 3


def test_loop_repeats_and_gripper_follows_pick_and_place(source, path):
    loop_s = path.duration
    arrivals = path.arrivals
    out = simulate(source, lambda t: 1.0, 1.5 * loop_s)
    t, tau, q, closed = out["t"], out["path_time"], out["position"], out["gripper_closed"]
    wraps = np.flatnonzero(np.diff(tau) < 0.0)
    assert wraps.size == 1
    np.testing.assert_allclose(q[wraps[0] : wraps[0] + 2], [HOME, HOME], rtol=0, atol=1e-3)
    # At sigma = 1 the path time is the wrapped time, so the motion repeats after one loop.
    np.testing.assert_allclose(tau, np.mod(t + PERIOD_S, loop_s), rtol=0, atol=1e-9)
    q_nom, _, _ = nominal(source, np.mod(t + PERIOD_S, loop_s))
    np.testing.assert_allclose(q, q_nom, rtol=0, atol=1e-8)
    holding = (tau >= arrivals[PICK_INDEX]) & (tau < arrivals[PLACE_INDEX])
    np.testing.assert_array_equal(closed, holding.astype(float))
    assert np.any(holding) and not np.all(holding)
    # The arm is still while the gripper closes; the width blends from open to closed.
    dwell = (tau >= arrivals[PICK_INDEX]) & (tau < arrivals[PICK_INDEX] + DWELL_S)
    assert np.count_nonzero(dwell) >= 2 * round(DWELL_S / PERIOD_S) - 2  # two loops' worth
    np.testing.assert_array_equal(out["velocity"][dwell], 0.0)
    np.testing.assert_allclose(q[dwell], np.broadcast_to(PICK, q[dwell].shape), atol=1e-12)
    width = out["gripper_opening"]
    first_dwell = np.flatnonzero(dwell & (t < loop_s))
    assert np.all(np.diff(width[first_dwell]) <= 0.0)
    assert width[first_dwell[0]] > 0.08 and width[first_dwell[-1]] < 0.005
    assert np.all(np.abs(np.diff(width)) < 0.085 * 2.0 * PERIOD_S / DWELL_S)  # no jumps
    np.testing.assert_array_equal(width[~dwell & (closed == 1.0)], 0.0)
    np.testing.assert_array_equal(width[(tau < arrivals[PICK_INDEX])], 0.085)
    index = out["waypoint_index"]
    np.testing.assert_array_equal(index, np.searchsorted(arrivals, tau, side="right") - 1)


def test_nominal_path_passes_waypoints_and_leaves_headroom(source, path):
    arrivals = path.arrivals
    for k, tau in enumerate(arrivals[:-1]):
        q, qd, _ = source.eval_nominal(tau)
        np.testing.assert_allclose(q, Q_WAYPOINTS[k], rtol=0, atol=1e-12)
        np.testing.assert_allclose(qd, 0.0, rtol=0, atol=1e-9)
    limits = path.limits
    taus = np.linspace(0.0, path.duration, 4001)
    _, qd, qdd = nominal(source, taus)
    assert np.all(np.abs(qd) <= V_MAX)
    assert np.all(np.abs(qdd) <= limits.nominal_acceleration_fraction * A_MAX * (1 + 1e-9))
    # Worst joint acceleration during a transition at full speed stays within the limits.
    assert np.all(np.abs(qdd) + np.abs(qd) * limits.velocity <= A_MAX * (1 + 1e-9))
    assert limits.stopping_time_bound_s <= STOP_TIME_S


def test_stop_from_full_speed_within_stop_time(source, path):
    limits = path.limits
    assert limits.full_speed_stop_s + PERIOD_S <= limits.stopping_time_bound_s <= STOP_TIME_S
    stop_s = 0.8
    out = simulate(source, lambda t: 1.0 if t < stop_s else 0.0, stop_s + 0.6)
    sigma = out["path_speed"]
    assert sigma[out["t"] < stop_s][-1] == 1.0
    stopped = np.flatnonzero((out["t"] >= stop_s) & (sigma == 0.0))
    # Sample k is output from t_k on. The command came exactly at an update; one arriving just
    # after an update waits up to one period more.
    stop_time = out["t"][stopped[0]] - stop_s
    assert limits.full_speed_stop_s - PERIOD_S <= stop_time <= limits.full_speed_stop_s
    assert stop_time + PERIOD_S <= limits.stopping_time_bound_s
    np.testing.assert_array_equal(out["velocity"][stopped[0] :], 0.0)
    assert np.all(np.diff(sigma[out["t"] >= stop_s]) <= 0.0)  # a monotonic stop


def test_nan_scale_stops(source):
    out = simulate(source, lambda t: 1.0 if t < 0.5 else np.nan, 1.2)
    assert out["path_speed"][-1] == 0.0
    np.testing.assert_array_equal(out["velocity"][-1], 0.0)


@pytest.mark.parametrize(
    "overrides, message",
    [
        (dict(gripper_closed=GRIPPER_CLOSED[:-1]), "gripper_closed has 7 entries"),
        (dict(q_waypoints=Q_WAYPOINTS[:-1]), "last array([-0.7"),
        (dict(gripper_closed=[True] + GRIPPER_CLOSED[1:]), "last False != first True"),
        (dict(update_period_s=-0.008), "update_period_s=-0.008"),
        (dict(stop_time_s=0.005), "stop_time_s=0.005"),
        (dict(stop_time_s=0.1), "stop_time_s=0.1 cannot be met"),
        (dict(velocity_limits=V_MAX[:5]), "velocity_limits=array("),
        (dict(acceleration_limits=-A_MAX), "acceleration_limits=array([-10."),
        (dict(dwell_s=-0.3), "dwell_s=-0.3"),
        (dict(initial_speed_scale=1.5), "initial_speed_scale=1.5"),
        (dict(q_waypoints=Q_WAYPOINTS[:2, :]), "shape (2, 6)"),
    ],
)
def test_bad_arguments_raise(overrides, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        make_source(**overrides)


def test_source_checks_its_path(path):
    with pytest.raises(
        ValueError, match=re.escape("update_period_s=0.008, not update_period_s=0.004")
    ):
        SpeedScaledTrajectorySource(default_path=path, update_period_s=0.004)
    with pytest.raises(ValueError, match=re.escape("default_path=[[0.0]] must be a NominalPath")):
        SpeedScaledTrajectorySource(default_path=[[0.0]], update_period_s=PERIOD_S)
    source = SpeedScaledTrajectorySource(default_path=path, update_period_s=PERIOD_S)
    simulator = Simulator(source)
    context = simulator.get_mutable_context()
    source.get_speed_scale_input_port().FixValue(context, [1.0])
    source.get_path_input_port().FixValue(context, AbstractValue.Make([1.0, 2.0]))
    with pytest.raises(ValueError, match=re.escape("holds [1.0, 2.0], not a NominalPath")):
        simulator.AdvanceTo(0.1)


def _stop_from_full_speed(source, stop_s=0.4):
    """Commands a stop at stop_s from full speed; returns the output log and the stop time."""
    out = simulate(source, lambda t: 1.0 if t < stop_s else 0.0, stop_s + 0.6)
    assert out["path_speed"][out["t"] < stop_s][-1] == 1.0
    still = (out["t"] >= stop_s) & np.all(out["velocity"] == 0.0, axis=1)
    return out, out["t"][np.flatnonzero(still)[0]] - stop_s


def test_a_higher_stop_deceleration_stops_sooner_and_keeps_its_limit():
    gentle = make_source()
    hard_limits = 2.5 * A_MAX
    hard = make_source(stop_deceleration_limits=hard_limits)
    # Same nominal path (the stop deceleration does not retime it), other stop limits.
    np.testing.assert_array_equal(gentle.default_path().breaks, hard.default_path().breaks)
    limits = hard.default_path().limits
    assert limits.velocity == gentle.default_path().limits.velocity
    assert limits.stop_velocity > 2.0 * limits.velocity
    out_gentle, gentle_s = _stop_from_full_speed(gentle)
    out_hard, hard_s = _stop_from_full_speed(hard)
    # Measured: the stop at 2.5x the deceleration takes well under half as long.
    assert hard_s < 0.5 * gentle_s
    assert hard_s <= limits.full_speed_stop_s + PERIOD_S <= limits.stopping_time_bound_s
    # At 0.4 s the base moves at 1.35 rad/s, near its peak of the loop.
    for out, bound in ((out_gentle, A_MAX), (out_hard, hard_limits)):
        stopping = out["t"] >= 0.4 - PERIOD_S
        qdd = np.diff(out["velocity"][stopping], axis=0) / PERIOD_S
        ratio = np.max(np.abs(qdd) / bound)
        assert 0.5 < ratio <= 1.0 + 1e-6  # the stop uses its deceleration, never more
    # The harder stop brakes beyond the acceleration limits the gentle one keeps.
    qdd_hard = np.diff(out_hard["velocity"][out_hard["t"] >= 0.4 - PERIOD_S], axis=0) / PERIOD_S
    assert np.max(np.abs(qdd_hard) / A_MAX) > 1.5


def test_a_hard_stop_interrupted_by_a_resume_stays_continuous():
    hard_limits = 3.0 * A_MAX
    source = make_source(stop_deceleration_limits=hard_limits)
    rng = np.random.default_rng(7)
    switch_times = np.cumsum(rng.uniform(0.02, 0.3, size=40))
    values = rng.choice([0.0, 0.25, 0.5, 1.0], size=switch_times.size)

    def scale_at(t: float) -> float:
        i = np.searchsorted(switch_times, t, side="right")
        return 1.0 if i == 0 else float(values[i - 1])

    out = simulate(source, scale_at, float(switch_times[-1]) + 0.5)
    q, qd = out["position"], out["velocity"]
    q_nom, qd_nom, _ = nominal(source, out["path_time"])
    np.testing.assert_allclose(q, q_nom, rtol=0, atol=1e-12)
    np.testing.assert_allclose(qd, qd_nom * out["path_speed"][:, None], rtol=0, atol=1e-12)
    assert np.all(np.abs(qd) <= V_MAX * (1 + 1e-9))
    # Joint accelerations never beyond the stop decelerations, even when a resume cuts a stop.
    assert np.max(np.abs(np.diff(qd, axis=0)) / PERIOD_S / hard_limits) <= 1 + 1e-6


def test_stop_deceleration_below_the_acceleration_limits_is_refused():
    with pytest.raises(ValueError, match=r"stop_deceleration_limits=\[5\.0.*must be >="):
        make_path(stop_deceleration_limits=[5.0] + [20.0] * 5)
    with pytest.raises(ValueError, match="stop_deceleration_limits=.*finite values > 0"):
        make_path(stop_deceleration_limits=[np.nan] * 6)
