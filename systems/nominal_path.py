"""The nominal pick-and-place path in joint space and the path-speed limits it allows.

`plan_nominal_path` is pure: waypoints and limits in, an immutable `NominalPath` out. The path is
time-optimal under a share of the joint acceleration limits (toppra); the jerk-limited path speed
that `SpeedScaledTrajectorySource` runs it at (ruckig, `solve_path_speed`) is limited so that a
category-2 stop meets ``stop_time_s``.
"""

from __future__ import annotations

import bisect
import dataclasses
import hashlib
import math
from collections.abc import Sequence

import numpy as np
import ruckig
import toppra
import toppra.algorithm
import toppra.constraint
from numpy.typing import ArrayLike

# Share of the acceleration limits the nominal path may use is searched in this range; the rest
# is the headroom for speed-scale transitions (see SpeedScaledTrajectorySource).
_MIN_ACCELERATION_FRACTION = 0.05
_MAX_ACCELERATION_FRACTION = 0.9
# The path-speed ramps are fixed fractions of the stop time: sigma_dot reaches its limit
# in stop_time_s / 16 of constant sigma_ddot plus stop_time_s / 32 of jerk ramps.
_ACCELERATION_RAMP_SHARE = 1.0 / 16.0
_JERK_RAMP_SHARE = 1.0 / 32.0
# toppra is asked for limits this much tighter, to absorb its solver tolerance (~1e-8 relative).
_TOPPRA_SHRINK = 1e-6
# Path-speed states are pulled this far inside the ruckig limits before each solve: ruckig 0.19
# can fail (RuckigError) or return a needlessly slow profile from a state exactly on a limit.
_RUCKIG_STATE_SHRINK = (1e-9, 1e-6, 1e-3)


@dataclasses.dataclass(frozen=True)
class PathSpeedLimits:
    """The limits derived for the path speed sigma = d(tau)/dt and what they give."""

    nominal_acceleration_fraction: float  # share of the joint acceleration limits toppra used
    velocity: float  # |sigma_dot| limit, 1/s
    acceleration: float  # |sigma_ddot| limit, 1/s^2
    jerk: float  # |sigma_dddot| limit, 1/s^3
    full_speed_stop_s: float  # ruckig duration of the stop from steady sigma = 1 to rest
    stopping_time_bound_s: float  # input at 0 -> commanded velocity 0 (see the class docstring)
    # The category-2 stop's own limits (speed_scale 0), from the joint stop deceleration.
    stop_velocity: float = math.nan  # |sigma_dot| limit during a stop, 1/s
    stop_acceleration: float = math.nan  # |sigma_ddot| limit during a stop, 1/s^2
    stop_jerk: float = math.nan  # |sigma_dddot| limit during a stop, 1/s^3


@dataclasses.dataclass(frozen=True, eq=False, repr=False)
class NominalPath:
    """A planned joint-space path q_nom(tau): N pieces of constant path acceleration.

    Piece i starts at path time ``breaks[i]`` and lasts ``durations[i]``; within it
    q_nom(tau) = q0[i] + v0[i] dt + a[i] dt^2 / 2 with dt = tau - breaks[i]. Made by
    `plan_nominal_path`; immutable (arrays read-only), so Contexts share one object instead of
    copying it, and ``uid`` (a digest of the contents) tells two paths apart.
    """

    breaks: np.ndarray  # (N+1,) path time of each piece's start, then the end (s)
    q0: np.ndarray  # (N, n) position at each piece's start (rad)
    v0: np.ndarray  # (N, n) dq/dtau at each piece's start (rad/s)
    a: np.ndarray  # (N, n) d2q/dtau2 within each piece (rad/s^2)
    width_from: np.ndarray  # (N,) gripper opening at each piece's start (m)
    width_to: np.ndarray  # (N,) gripper opening at its end, minimum-jerk blend between (m)
    piece_waypoint: np.ndarray  # (N,) last waypoint reached within each piece
    piece_closed: np.ndarray  # (N,) gripper state (0/1) within each piece
    arrivals: np.ndarray  # (K,) path time of each waypoint's arrival, before its dwell (s)
    rest_times: np.ndarray  # ascending path times at rest: 0, each arrival, each dwell end (s)
    q_end: np.ndarray  # (n,) the last waypoint (rad), where a path with loop=False holds
    limits: PathSpeedLimits  # path-speed limits this path allows
    update_period_s: float  # the path-speed update period the limits were derived for (s)
    loop: bool  # True: tau wraps at the end; False: the path holds at its end
    durations: np.ndarray = dataclasses.field(init=False)  # (N,) piece durations (s)
    uid: str = dataclasses.field(init=False)  # digest of the contents

    def __post_init__(self) -> None:
        digest = hashlib.sha256()
        for name in (
            "breaks",
            "q0",
            "v0",
            "a",
            "width_from",
            "width_to",
            "piece_waypoint",
            "piece_closed",
            "arrivals",
            "rest_times",
            "q_end",
        ):
            array = np.array(getattr(self, name), dtype=float)
            array.setflags(write=False)
            object.__setattr__(self, name, array)
            digest.update(array.tobytes())
        durations = np.diff(self.breaks)
        durations.setflags(write=False)
        object.__setattr__(self, "durations", durations)
        # The breaks as floats, for locate's bisection (faster than np.searchsorted on a scalar).
        object.__setattr__(self, "_break_list", self.breaks.tolist())
        # Per piece, its rows as float lists, for position_velocity at every update.
        rows = zip(self.q0.tolist(), self.v0.tolist(), self.a.tolist(), strict=True)
        object.__setattr__(self, "_piece_rows", list(rows))
        rows = zip(
            durations.tolist(), self.width_from.tolist(), self.width_to.tolist(), strict=True
        )
        object.__setattr__(self, "_gripper_rows", list(rows))
        digest.update(repr((self.limits, self.update_period_s, self.loop)).encode())
        object.__setattr__(self, "uid", digest.hexdigest())

    def __repr__(self) -> str:
        return (
            f"NominalPath(duration={self.duration:.4g}, waypoints={len(self.arrivals)}, "
            f"joints={self.num_joints}, loop={self.loop}, uid={self.uid[:12]!r})"
        )

    def __copy__(self) -> NominalPath:
        return self

    def __deepcopy__(self, memo: dict) -> NominalPath:
        # Immutable: a cloned Context shares the path (pydrake deep-copies Python values).
        return self

    @property
    def duration(self) -> float:
        """Path time of the whole path, T (s): one loop at sigma = 1."""
        return float(self.breaks[-1])

    @property
    def num_joints(self) -> int:
        """Number of joints n."""
        return int(self.q0.shape[1])

    @property
    def acceleration_fraction(self) -> float:
        """Share of the joint acceleration limits the nominal path uses."""
        return self.limits.nominal_acceleration_fraction

    @property
    def start(self) -> np.ndarray:
        """q_nom(0) (rad): the pose where the path starts (at rest)."""
        return self.q0[0]

    def locate(self, tau: float) -> tuple[int, float]:
        """Returns (piece index, time into that piece) for path time tau.

        tau wraps into [0, T) for a loop; without loop it is clamped to [0, T].
        """
        breaks = self._break_list
        end = breaks[-1]
        if self.loop:
            tau = math.fmod(tau, end)
            if tau < 0.0:
                tau += end
        else:
            tau = min(max(tau, 0.0), end)
        i = bisect.bisect_right(breaks, tau) - 1
        i = min(max(i, 0), len(breaks) - 2)
        return i, tau - breaks[i]

    def at_end(self, tau: float) -> bool:
        """True where a path with loop=False holds: tau >= T."""
        return not self.loop and tau >= self.breaks[-1]

    def position_velocity(self, tau: float, speed: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Returns (q_nom(tau), q_nom'(tau) * speed); exactly (q_end, 0) where the path holds.

        Computed joint by joint in Python floats (six joints: numpy's per-call cost is many
        times the arithmetic), the operations of the array expressions ``q0 + (v0 + 0.5 * a *
        dt) * dt`` and ``(v0 + a * dt) * speed`` in the same order, so the same values
        (tests/test_nominal_path.py)."""
        return self._position_velocity(tau, *self.locate(tau), speed)

    def motion(self, tau: float, speed: float = 1.0) -> tuple[np.ndarray, np.ndarray, float]:
        """(:meth:`position_velocity`, :meth:`gripper_opening`) at tau, with one :meth:`locate`."""
        i, dt = self.locate(tau)
        return (*self._position_velocity(tau, i, dt, speed), self._opening(i, dt))

    def _position_velocity(
        self, tau: float, i: int, dt: float, speed: float
    ) -> tuple[np.ndarray, np.ndarray]:
        if self.at_end(tau):
            return self.q_end, np.zeros_like(self.q_end)
        q0, v0, a = self._piece_rows[i]
        joints = range(len(q0))
        q = [q0[k] + (v0[k] + 0.5 * a[k] * dt) * dt for k in joints]
        qd = [(v0[k] + a[k] * dt) * speed for k in joints]  # x * 1.0 is x, bit for bit
        return np.array(q), np.array(qd)

    def eval(self, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Evaluates the path at path time tau (see `locate`).

        Args:
            tau: path time (s).

        Returns:
            (q, qd, qdd): position, velocity and acceleration of q_nom with respect to tau.
        """
        q, qd = self.position_velocity(tau)
        if self.at_end(tau):
            return q.copy(), qd, np.zeros_like(qd)
        return q, qd, self.a[self.locate(tau)[0]].copy()

    def gripper_opening(self, tau: float) -> float:
        """Gripper opening command at tau (m), blended with minimum jerk across a dwell."""
        return self._opening(*self.locate(tau))

    def _opening(self, i: int, dt: float) -> float:
        # Python floats (the values of the former numpy scalars); a piece of zero duration
        # divides as numpy does (nan or inf, not ZeroDivisionError).
        duration, width_from, width_to = self._gripper_rows[i]
        f = dt / duration if duration != 0.0 else float(np.divide(dt, duration))
        f = min(max(f, 0.0), 1.0)
        blend = f * f * f * (10.0 + f * (-15.0 + 6.0 * f))  # minimum jerk, 0 -> 1
        return width_from + (width_to - width_from) * blend

    def gripper_closed(self, tau: float) -> float:
        """Gripper state at tau (0/1); it switches on arrival at the waypoint."""
        return float(self.piece_closed[self.locate(tau)[0]])

    def waypoint_index(self, tau: float) -> float:
        """Index of the last waypoint reached at tau; K-1 where a path with loop=False holds."""
        if self.at_end(tau):
            return float(len(self.arrivals) - 1)
        return float(self.piece_waypoint[self.locate(tau)[0]])


def solve_path_speed(
    sigma: float,
    sigma_dot: float,
    sigma_ddot: float,
    target: float,
    velocity: float,
    acceleration: float,
    jerk: float,
) -> ruckig.Trajectory:
    """Solves the time-optimal jerk-limited path-speed trajectory to rest at target.

    The ruckig objects are made per call (~3 us): held by a System they outlive the interpreter
    and nanobind reports them as leaks at exit.
    """
    inp = ruckig.InputParameter(1)
    inp.max_velocity = [velocity]
    inp.max_acceleration = [acceleration]
    inp.max_jerk = [jerk]
    inp.target_position = [target]
    inp.target_velocity = [0.0]
    inp.target_acceleration = [0.0]
    trajectory = ruckig.Trajectory(1)
    otg = ruckig.Ruckig(1)
    error: object = None
    for shrink in _RUCKIG_STATE_SHRINK:
        v_in = velocity * (1.0 - shrink)
        a_in = acceleration * (1.0 - shrink)
        inp.current_position = [sigma]
        inp.current_velocity = [min(max(sigma_dot, -v_in), v_in)]
        inp.current_acceleration = [min(max(sigma_ddot, -a_in), a_in)]
        try:
            result = otg.calculate(inp, trajectory)
        except ruckig.RuckigError as e:
            error = e
            continue
        if result in (ruckig.Result.Working, ruckig.Result.Finished):
            return trajectory
        error = result
    raise RuntimeError(
        f"ruckig failed from sigma={sigma!r}, sigma_dot={sigma_dot!r}, "
        f"sigma_ddot={sigma_ddot!r} to {target!r}: {error}"
    )


def plan_nominal_path(
    *,
    q_waypoints: ArrayLike,
    gripper_closed: Sequence[bool],
    dwell_s: float,
    velocity_limits: ArrayLike,
    acceleration_limits: ArrayLike,
    stop_time_s: float = 0.4,
    stop_deceleration_limits: ArrayLike | None = None,
    update_period_s: float,
    gripper_open_m: float = 0.085,
    gripper_closed_m: float = 0.0,
    loop: bool = True,
) -> NominalPath:
    """Plans the nominal path through the waypoints and the path-speed limits it allows.

    **Path.** Segment k runs from waypoint k to waypoint k+1 along a toppra
    ``SplineInterpolator`` through those two points, i.e. the straight joint-space line (a moveJ),
    from rest to rest, so every waypoint is passed exactly and is a rest point. Each segment is
    time-parameterized by TOPP-RA under the joint velocity limits and a fraction ``alpha`` of the
    joint acceleration limits. Where the gripper state changes at a waypoint the arm then rests
    for ``dwell_s`` while the gripper opening moves with a minimum-jerk blend. The result is
    piecewise quadratic (exact for a straight line under TOPP-RA's piecewise-constant path
    acceleration).

    **Path-speed limits** (for sigma = d(tau)/dt, see SpeedScaledTrajectorySource):

    - V = min_j (a_j - max|q_nom''_j|) / max|q_nom'_j|: with |sigma| <= 1 the joint acceleration
      stays within a_j during any transition; |qdot_j| <= v_j holds because sigma <= 1.
    - A = V / (stop_time_s / 16) and J = A / (stop_time_s / 32): the ramps scale with the stop time.
    - The stop bound is one update period (the input is read at the next update) + the ruckig
      stop from steady sigma = 1 + V/A + A/J (a stop that interrupts a speed-up must first reverse
      sigma_dot; this allowance covered every stop in thousands of random switch histories, an
      empirical bound, not a proof). ``alpha`` is the largest value in [0.05, 0.9] whose bound
      fits ``stop_time_s``: max|q_nom'| grows with alpha (bounded analytically for the search,
      then taken from the toppra plan), so the bound does too and a bisection finds it.
      UR3 speed limits with 10/20 rad/s^2, T_s = 0.4 s and 125 Hz give V ~ 3.15/s, A ~ 126/s^2,
      J ~ 1.0e4/s^3, alpha ~ 0.34 on a typical loop; the stop from full speed takes ~0.355 s.
    - The category-2 stop (speed_scale 0) has limits of its own from the joint stop
      decelerations d_j (``stop_deceleration_limits``, >= the acceleration limits):
      V_stop = min_j (d_j - max|q_nom''_j|) / max|q_nom'_j|, and A_stop, J_stop from V_stop with
      the same ramps, so no joint decelerates faster than d_j during a stop. The
      ``full_speed_stop_s`` and ``stopping_time_bound_s`` reported are the stop's; alpha is still
      chosen so that even a stop at the acceleration limits would meet ``stop_time_s``, so the
      nominal path does not depend on d_j. With d_j = a_j (the default) the stop limits are the
      transition limits.

    Args:
        q_waypoints: K x n joint positions (rad) visited in order. With loop, K >= 3 and the last
            row equals the first (a closed loop); without, K >= 2.
        gripper_closed: K flags, the gripper state held after arriving at each waypoint; with
            loop, the last equals the first.
        dwell_s: rest (s of path time) at each waypoint whose gripper state changes.
        velocity_limits: n joint speed limits (rad/s), > 0.
        acceleration_limits: n joint acceleration limits (rad/s^2), > 0.
        stop_time_s: a stop commanded by speed_scale = 0 reaches standstill within this (s).
        stop_deceleration_limits: n joint decelerations a category-2 stop may use (rad/s^2),
            each >= its acceleration limit; None: the acceleration limits.
        update_period_s: period of the path-speed update (s), e.g. 0.008 for 125 Hz.
        gripper_open_m: opening width command when open (m).
        gripper_closed_m: opening width command when closed (m).
        loop: True: the path repeats; False: it ends at the last waypoint (e.g. a detour).

    Returns:
        The path, its gripper commands, waypoint times, rest points and path-speed limits.

    Raises:
        ValueError: on malformed arguments, or when the limits cannot give both the joint
            limits during transitions and the stop within stop_time_s.
    """
    q = np.array(q_waypoints, dtype=float)
    min_waypoints = 3 if loop else 2
    if q.ndim != 2 or q.shape[0] < min_waypoints or q.shape[1] < 1:
        raise ValueError(
            f"q_waypoints must be a K x n array with K >= {min_waypoints}, got shape {q.shape}"
        )
    if not np.all(np.isfinite(q)):
        raise ValueError(f"q_waypoints must be finite, got {q!r}")
    num_waypoints, n = q.shape
    closed = [bool(c) for c in gripper_closed]
    if loop:
        if not np.allclose(q[-1], q[0], rtol=0.0, atol=1e-9):
            raise ValueError(f"q_waypoints must form a loop: last {q[-1]!r} != first {q[0]!r}")
        q[-1] = q[0]
    if len(closed) != num_waypoints:
        raise ValueError(
            f"gripper_closed has {len(closed)} entries, q_waypoints has {num_waypoints} rows"
        )
    if loop and closed[-1] != closed[0]:
        raise ValueError(
            f"gripper_closed must form a loop: last {closed[-1]!r} != first {closed[0]!r}"
        )
    v_max = _positive_vector("velocity_limits", velocity_limits, n)
    a_max = _positive_vector("acceleration_limits", acceleration_limits, n)
    if stop_deceleration_limits is None:
        d_max = a_max
    else:
        d_max = _positive_vector("stop_deceleration_limits", stop_deceleration_limits, n)
        if np.any(d_max < a_max):
            raise ValueError(
                f"stop_deceleration_limits={d_max.tolist()!r} must be >= "
                f"acceleration_limits={a_max.tolist()!r} joint by joint: a category-2 stop "
                "may not be gentler than the path's own speed changes"
            )
    if not (math.isfinite(dwell_s) and dwell_s >= 0.0):
        raise ValueError(f"dwell_s={dwell_s!r} must be finite and >= 0")
    if not (math.isfinite(update_period_s) and update_period_s > 0.0):
        raise ValueError(f"update_period_s={update_period_s!r} must be finite and > 0")
    if not (math.isfinite(stop_time_s) and stop_time_s > update_period_s):
        raise ValueError(
            f"stop_time_s={stop_time_s!r} must be finite and > update_period_s={update_period_s!r}"
        )
    for name, width in (("gripper_open_m", gripper_open_m), ("gripper_closed_m", gripper_closed_m)):
        if not (math.isfinite(width) and width >= 0.0):
            raise ValueError(f"{name}={width!r} must be finite and >= 0")
    dt = float(update_period_s)

    # Path speed limits and the share of the acceleration limits the nominal path gets.
    ramp_a = _ACCELERATION_RAMP_SHARE * stop_time_s
    ramp_j = _JERK_RAMP_SHARE * stop_time_s
    displacements = np.diff(q, axis=0)

    def bound_for(alpha: float) -> float:
        peak = _peak_joint_speeds(displacements, v_max, alpha * a_max)
        velocity = _sigma_velocity_limit(a_max - alpha * a_max, peak, dt)
        return _limits_for(velocity, ramp_a, ramp_j, dt).stopping_time_bound_s

    if bound_for(_MIN_ACCELERATION_FRACTION) > stop_time_s:
        alpha = _MIN_ACCELERATION_FRACTION
        peak = _peak_joint_speeds(displacements, v_max, alpha * a_max)
        velocity = _sigma_velocity_limit(a_max - alpha * a_max, peak, dt)
        limits = _limits_for(velocity, ramp_a, ramp_j, dt)
        raise ValueError(
            f"stop_time_s={stop_time_s!r} cannot be met: with the nominal path at "
            f"{alpha:.0%} of acceleration_limits={a_max.tolist()!r} (peak joint speeds "
            f"{np.round(peak, 3).tolist()!r} rad/s) the path speed may change by at most "
            f"{velocity:.3g}/s, so the stop needs {limits.stopping_time_bound_s:.3f} s "
            f"(incl. update_period_s={update_period_s!r})"
        )
    if bound_for(_MAX_ACCELERATION_FRACTION) <= stop_time_s:
        alpha = _MAX_ACCELERATION_FRACTION
    else:
        low, high = _MIN_ACCELERATION_FRACTION, _MAX_ACCELERATION_FRACTION
        for _ in range(40):
            middle = 0.5 * (low + high)
            low, high = (middle, high) if bound_for(middle) <= stop_time_s else (low, middle)
        alpha = low

    pieces = _plan_pieces(
        q, closed, dwell_s, v_max, alpha * a_max, gripper_open_m, gripper_closed_m
    )
    # The planned path: recompute the headroom from what toppra actually produced.
    v1 = pieces["v0"] + pieces["a"] * pieces["durations"][:, None]
    peak = np.max(np.abs(np.concatenate([pieces["v0"], v1])), axis=0)
    peak_accel = np.max(np.abs(pieces["a"]), axis=0)
    if np.any(peak > v_max) or np.any(peak_accel > a_max * alpha):
        raise RuntimeError(f"toppra exceeded the limits: {peak!r}, {peak_accel!r}")
    velocity = _sigma_velocity_limit(a_max - peak_accel, peak, dt)
    transition = _limits_for(velocity, ramp_a, ramp_j, dt)
    if transition.stopping_time_bound_s > stop_time_s:
        raise ValueError(
            f"stop_time_s={stop_time_s!r} cannot be met: the planned path gives a stopping "
            f"bound of {transition.stopping_time_bound_s:.4f} s"
        )
    # d_j >= a_j, so the stop's limits are at least the transition's: its bound is no longer.
    stop = _limits_for(_sigma_velocity_limit(d_max - peak_accel, peak, dt), ramp_a, ramp_j, dt)
    limits = dataclasses.replace(
        transition,
        full_speed_stop_s=stop.full_speed_stop_s,
        stopping_time_bound_s=stop.stopping_time_bound_s,
        stop_velocity=stop.velocity,
        stop_acceleration=stop.acceleration,
        stop_jerk=stop.jerk,
    )
    breaks = np.concatenate([[0.0], np.cumsum(pieces["durations"])])
    return NominalPath(
        breaks=breaks,
        q0=pieces["q0"],
        v0=pieces["v0"],
        a=pieces["a"],
        width_from=pieces["width_from"],
        width_to=pieces["width_to"],
        piece_waypoint=pieces["waypoint"],
        piece_closed=pieces["closed"],
        arrivals=pieces["arrivals"],
        rest_times=breaks[pieces["rest_pieces"]],
        q_end=q[-1].copy(),
        limits=dataclasses.replace(limits, nominal_acceleration_fraction=alpha),
        update_period_s=dt,
        loop=bool(loop),
    )


def _positive_vector(name: str, value: ArrayLike, n: int) -> np.ndarray:
    vector = np.array(value, dtype=float)
    if vector.shape != (n,) or not np.all(np.isfinite(vector)) or np.any(vector <= 0.0):
        raise ValueError(f"{name}={value!r} must be {n} finite values > 0")
    return vector


def _peak_joint_speeds(
    displacements: np.ndarray, v_max: np.ndarray, a_nominal: np.ndarray
) -> np.ndarray:
    """Bounds max |q_nom'_j| over rest-to-rest straight segments (triangle or trapezoid)."""
    peak = np.zeros(displacements.shape[1])
    for d in displacements:
        moving = np.abs(d) > 0.0
        if not np.any(moving):
            continue
        s_velocity = np.min(v_max[moving] / np.abs(d[moving]))
        s_acceleration = np.min(a_nominal[moving] / np.abs(d[moving]))
        peak = np.maximum(peak, np.abs(d) * min(s_velocity, math.sqrt(s_acceleration)))
    return peak


def _sigma_velocity_limit(headroom: np.ndarray, peak_speed: np.ndarray, dt: float) -> float:
    moving = peak_speed > 0.0
    # A path that does not move allows any rate; cap it at 0 -> 1 within one period.
    cap = 1.0 / dt
    if not np.any(moving):
        return cap
    return float(min(cap, np.min(headroom[moving] / peak_speed[moving])))


def _limits_for(velocity: float, ramp_a: float, ramp_j: float, dt: float) -> PathSpeedLimits:
    acceleration = velocity / ramp_a
    jerk = acceleration / ramp_j
    stop = solve_path_speed(1.0, 0.0, 0.0, 0.0, velocity, acceleration, jerk)
    return PathSpeedLimits(
        nominal_acceleration_fraction=math.nan,
        velocity=velocity,
        acceleration=acceleration,
        jerk=jerk,
        full_speed_stop_s=stop.duration,
        stopping_time_bound_s=dt + stop.duration + ramp_a + ramp_j,
    )


def _plan_pieces(
    q: np.ndarray,
    closed: list[bool],
    dwell_s: float,
    v_max: np.ndarray,
    a_nominal: np.ndarray,
    open_m: float,
    closed_m: float,
) -> dict[str, np.ndarray]:
    """Time-parameterizes each segment with toppra and adds the dwells; returns the pieces."""
    n = q.shape[1]
    width = {False: float(open_m), True: float(closed_m)}
    durations: list[float] = []
    q0: list[np.ndarray] = []
    v0: list[np.ndarray] = []
    accelerations: list[np.ndarray] = []
    waypoint: list[int] = []
    width_from: list[float] = []
    width_to: list[float] = []
    arrivals = [0.0]
    rest_pieces = [0]  # indices of the breaks where the arm is at rest
    velocity_constraint = toppra.constraint.JointVelocityConstraint(
        np.column_stack([-v_max, v_max]) * (1.0 - _TOPPRA_SHRINK)
    )
    acceleration_constraint = toppra.constraint.JointAccelerationConstraint(
        np.column_stack([-a_nominal, a_nominal]) * (1.0 - _TOPPRA_SHRINK)
    )
    for k in range(q.shape[0] - 1):
        d = q[k + 1] - q[k]
        w = width[closed[k]]
        if np.max(np.abs(d)) > 0.0:
            path = toppra.SplineInterpolator([0.0, 1.0], np.vstack([q[k], q[k + 1]]))
            instance = toppra.algorithm.TOPPRA([velocity_constraint, acceleration_constraint], path)
            _, s_dot, _ = instance.compute_parameterization(0.0, 0.0)
            if s_dot is None or not np.all(np.isfinite(s_dot)):
                raise RuntimeError(f"toppra failed on segment {k}: {q[k]!r} -> {q[k + 1]!r}")
            s = np.asarray(instance.gridpoints, dtype=float)
            s_dot = np.maximum(np.asarray(s_dot, dtype=float), 0.0)
            s_dot[0] = s_dot[-1] = 0.0
            ds = np.diff(s)
            x = s_dot**2
            s_ddot = np.diff(x) / (2.0 * ds)  # constant per grid interval
            piece_durations = 2.0 * ds / (s_dot[:-1] + s_dot[1:])
            for i in range(len(ds)):
                durations.append(float(piece_durations[i]))
                q0.append(q[k] + s[i] * d)
                v0.append(s_dot[i] * d)
                accelerations.append(s_ddot[i] * d)
                waypoint.append(k)
                width_from.append(w)
                width_to.append(w)
        arrivals.append(float(np.sum(durations)))
        rest_pieces.append(len(durations))
        if closed[k + 1] != closed[k] and dwell_s > 0.0:
            durations.append(float(dwell_s))
            q0.append(q[k + 1].copy())
            v0.append(np.zeros(n))
            accelerations.append(np.zeros(n))
            waypoint.append(k + 1)
            width_from.append(w)
            width_to.append(width[closed[k + 1]])
            rest_pieces.append(len(durations))
    if not durations:
        raise ValueError(
            "the loop neither moves nor dwells: q_waypoints are all equal and no gripper "
            f"change (gripper_closed={closed!r}, dwell_s={dwell_s!r})"
        )
    return {
        "durations": np.array(durations),
        "q0": np.array(q0),
        "v0": np.array(v0),
        "a": np.array(accelerations),
        "waypoint": np.array(waypoint, dtype=float),
        "width_from": np.array(width_from),
        "width_to": np.array(width_to),
        # Motion pieces of segment k hold waypoint k's state; a dwell holds its waypoint's.
        "closed": np.array([float(closed[k]) for k in waypoint]),
        "arrivals": np.array(arrivals),
        "rest_pieces": np.unique(rest_pieces),
    }
