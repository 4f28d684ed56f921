"""Tests for NominalPath and plan_nominal_path beyond what the trajectory source exercises."""

from __future__ import annotations

import copy
import math
import re

import numpy as np
import pytest
from test_trajectory_source import (
    DWELL_S,
    GRIPPER_CLOSED,
    HOME,
    PICK,
    PICK_ABOVE,
    PICK_INDEX,
    PLACE_INDEX,
    Q_WAYPOINTS,
    make_path,
)

from barrierless.systems.nominal_path import NominalPath


@pytest.fixture(scope="module")
def routine() -> NominalPath:
    return make_path()


def test_rest_points_are_waypoints_and_dwell_ends(routine):
    dwell_ends = routine.arrivals[[PICK_INDEX, PLACE_INDEX]] + DWELL_S
    expected = np.unique(np.r_[routine.arrivals, dwell_ends])
    np.testing.assert_allclose(routine.rest_times, expected, rtol=0, atol=1e-12)
    assert routine.rest_times[-1] == routine.duration
    for tau in routine.rest_times:
        np.testing.assert_array_equal(routine.position_velocity(tau)[1], 0.0)
    # Between rest points the arm moves, except in the two dwells.
    middles = 0.5 * (routine.rest_times[1:] + routine.rest_times[:-1])
    speeds = np.array([np.max(np.abs(routine.position_velocity(t)[1])) for t in middles])
    assert np.count_nonzero(speeds > 0.1) == len(middles) - 2
    assert np.count_nonzero(speeds == 0.0) == 2


def test_uid_tells_paths_apart_and_copies_share(routine):
    assert make_path().uid == routine.uid  # planning is deterministic
    assert make_path(dwell_s=0.2).uid != routine.uid
    assert make_path(loop=False).uid != routine.uid
    assert copy.deepcopy(routine) is routine and copy.copy(routine) is routine
    with pytest.raises(ValueError, match="read-only"):
        routine.q0[0, 0] = 1.0
    assert "loop=True" in repr(routine) and len(repr(routine)) < 120


def test_position_velocity_and_opening_equal_the_numpy_expressions_bit_for_bit(routine):
    rng = np.random.default_rng(8)
    holding = make_path(loop=False)
    taus = np.r_[rng.uniform(-1.0, 2.5 * routine.duration, 600), routine.breaks, -0.0]
    speeds = np.r_[1.0, 0.0, rng.uniform(0.0, 1.0, 5)]
    for path in (routine, holding):
        for tau in taus:
            for speed in speeds:
                q, qd = path.position_velocity(float(tau), speed=float(speed))
                if path.at_end(tau):
                    want_q, want_qd = path.q_end, np.zeros(6)
                else:
                    i, dt = path.locate(tau)
                    # The array expressions the float loop replaces (numpy, element by element).
                    want_q = path.q0[i] + (path.v0[i] + 0.5 * path.a[i] * dt) * dt
                    want_qd = path.v0[i] + path.a[i] * dt
                    if speed != 1.0:
                        want_qd = want_qd * speed
                assert q.tobytes() == want_q.tobytes() and qd.tobytes() == want_qd.tobytes()
                m_q, m_qd, opening = path.motion(float(tau), speed=float(speed))
                assert m_q.tobytes() == q.tobytes() and m_qd.tobytes() == qd.tobytes()
                # The opening as numpy scalars computed it (the former implementation).
                i, dt = path.locate(tau)
                f = min(max(dt / path.durations[i], 0.0), 1.0)
                blend = f * f * f * (10.0 + f * (-15.0 + 6.0 * f))
                want = float(path.width_from[i] + (path.width_to[i] - path.width_from[i]) * blend)
                assert opening == path.gripper_opening(tau) == want
                assert math.copysign(1.0, opening) == math.copysign(1.0, want)


def test_eval_matches_piecewise_quadratic(routine):
    taus = np.linspace(0.0, 2.0 * routine.duration, 997)
    for tau in taus:
        q, qd, qdd = routine.eval(tau)
        i, dt = routine.locate(tau)
        np.testing.assert_array_equal(qdd, routine.a[i])
        np.testing.assert_array_equal((q, qd), routine.position_velocity(tau))
        # A forward difference agrees with the analytic velocity away from the breaks.
        if 1e-5 < dt < routine.durations[i] - 1e-5:
            q_ahead = routine.position_velocity(tau + 1e-6)[0]
            np.testing.assert_allclose((q_ahead - q) / 1e-6, qd, rtol=0, atol=1e-4)
    np.testing.assert_array_equal(routine.start, HOME)
    np.testing.assert_allclose(routine.eval(routine.duration)[0], HOME, rtol=0, atol=0)


def test_path_without_loop_ends_and_holds():
    path = make_path(
        q_waypoints=[PICK_ABOVE, PICK, HOME], gripper_closed=[False, True, True], loop=False
    )
    assert not path.loop and len(path.arrivals) == 3
    for tau in (path.duration, path.duration + 5.0):
        q, qd, qdd = path.eval(tau)
        np.testing.assert_array_equal(q, HOME)
        np.testing.assert_array_equal(qd, 0.0)
        np.testing.assert_array_equal(qdd, 0.0)
        assert path.waypoint_index(tau) == 2.0
        assert path.gripper_closed(tau) == 1.0 and path.gripper_opening(tau) == 0.0
    # Just before the end it approaches HOME continuously.
    q, qd = path.position_velocity(path.duration - 1e-9)
    np.testing.assert_allclose(q, HOME, rtol=0, atol=1e-9)
    np.testing.assert_allclose(qd, 0.0, rtol=0, atol=1e-6)
    two = make_path(q_waypoints=[PICK_ABOVE, PICK], gripper_closed=[False, False], loop=False)
    assert two.duration > 0.0


@pytest.mark.parametrize(
    "overrides, message",
    [
        (
            dict(q_waypoints=Q_WAYPOINTS[:1], gripper_closed=GRIPPER_CLOSED[:1], loop=False),
            "K >= 2, got shape (1, 6)",
        ),
        (
            dict(q_waypoints=Q_WAYPOINTS[:2], gripper_closed=GRIPPER_CLOSED[:2]),
            "K >= 3, got shape (2, 6)",
        ),
        (dict(gripper_open_m=-0.1), "gripper_open_m=-0.1"),
        (dict(q_waypoints=[HOME, HOME, HOME], gripper_closed=[False] * 3), "neither moves"),
    ],
)
def test_bad_plans_raise(overrides, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        make_path(**overrides)
