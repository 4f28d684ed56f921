"""A looping, speed-scaled pick-and-place reference in joint space.

The nominal loop is time-optimal under a share of the joint acceleration limits (toppra); a
jerk-limited path speed (ruckig) scales it from the ``speed_scale`` input that the Speed and
Separation Monitoring supervisor drives (1 = nominal, 0 = category-2 stop on the path).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
import ruckig
import toppra
import toppra.algorithm
import toppra.constraint
from numpy.typing import ArrayLike
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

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

# Discrete-state layout.
_TAU, _SIGMA, _SIGMA_DOT, _SIGMA_DDOT = range(4)


@dataclasses.dataclass(frozen=True)
class PathSpeedLimits:
    """The limits derived for the path speed sigma = d(tau)/dt and what they give."""

    nominal_acceleration_fraction: float  # share of the joint acceleration limits toppra used
    velocity: float  # |sigma_dot| limit, 1/s
    acceleration: float  # |sigma_ddot| limit, 1/s^2
    jerk: float  # |sigma_dddot| limit, 1/s^3
    full_speed_stop_s: float  # ruckig duration of the stop from steady sigma = 1 to rest
    stopping_time_bound_s: float  # input at 0 -> commanded velocity 0 (see the class docstring)


def _solve_sigma(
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


class SpeedScaledTrajectorySource(LeafSystem):
    """Loops a pick-and-place routine in joint space at a commanded share of its nominal speed.

    .. pydrake_system::

        name: SpeedScaledTrajectorySource
        input_ports:
        - speed_scale
        output_ports:
        - position
        - velocity
        - state
        - gripper_opening
        - gripper_closed
        - path_time
        - path_speed
        - waypoint_index

    **Nominal path.** Segment k runs from waypoint k to waypoint k+1 along a toppra
    ``SplineInterpolator`` through those two points, i.e. the straight joint-space line (a moveJ),
    from rest to rest, so every waypoint is passed exactly. Each segment is time-parameterized by
    TOPP-RA under the joint velocity limits and a fraction ``alpha`` of the joint acceleration
    limits. Where the gripper state changes at a waypoint the arm then rests for ``dwell_s`` while
    ``gripper_opening`` moves with a minimum-jerk blend. The result, q_nom(tau) over the path time
    tau in [0, T_loop), is stored as piecewise-quadratic numpy arrays (exact for a straight line
    under TOPP-RA's piecewise-constant path acceleration).

    **Path speed.** The path time advances as d(tau)/dt = sigma and the command is
    q = q_nom(tau), qdot = q_nom'(tau) sigma, so
    qddot = q_nom''(tau) sigma^2 + q_nom'(tau) sigma_dot.
    sigma follows the clamped input through a 1-dof ruckig position-interface trajectory
    (target velocity and acceleration 0) limited by V (sigma_dot), A (sigma_ddot) and J (jerk):

    - V = min_j (a_j - max|q_nom''_j|) / max|q_nom'_j|: with |sigma| <= 1 the joint acceleration
      stays within a_j during any transition; |qdot_j| <= v_j holds because sigma <= 1.
    - A = V / (stop_time_s / 16) and J = A / (stop_time_s / 32): the ramps scale with the stop time.
    - The stop bound is one update period (the input is read at the next update) + the ruckig
      stop from steady sigma = 1 + V/A + A/J (a stop that interrupts a speed-up must first reverse
      sigma_dot; this allowance covered every stop in thousands of random switch histories, an
      empirical bound, not a proof). ``alpha`` is the largest value in [0.05, 0.9] whose bound
      fits ``stop_time_s``: max|q_nom'| grows with alpha (bounded analytically for the search,
      then taken from the toppra plan), so the bound does too and a bisection finds it. If even
      alpha = 0.05 misses, the constructor raises ValueError.
      UR3 speed limits with 10/20 rad/s^2, T_s = 0.4 s and 125 Hz give V ~ 3.15/s, A ~ 126/s^2,
      J ~ 1.0e4/s^3, alpha ~ 0.34 on a typical loop; the stop from full speed takes ~0.355 s.

    **Speed scale input.** Values are clamped to [0, 1] and NaN reads as 0 (stop, the safe side).
    0 is a category-2 stop: sigma decelerates to 0 along the path, the output holds q_nom(tau)
    with zero velocity (still powered), and a later positive scale resumes from the same tau.

    **State** (discrete, updated every ``update_period_s``): [tau, sigma, sigma_dot, sigma_ddot].
    The update at t_k reads the input, re-solves ruckig from the stored state (no hidden solver
    state), advances sigma by one period and tau by the integral of sigma over it (Simpson's rule
    on the ruckig profile), wrapping at T_loop; the outputs show the new state from t_k on
    (a zero-order hold). They depend on this state only, so they are computed once per update
    however often a 1 kHz plant asks. One update costs ~15 us, one output evaluation ~10 us.

    Outputs: ``position`` / ``velocity`` (n), ``state`` (2n, position then velocity, e.g. for an
    InverseDynamicsController), ``gripper_opening`` (m, blended across the dwell),
    ``gripper_closed`` (0/1, switches on arrival at the waypoint, i.e. at the start of the dwell),
    ``path_time`` (tau, s), ``path_speed`` (sigma), ``waypoint_index`` (last waypoint reached;
    K-1 only during the final dwell, then 0 again).
    """

    def __init__(
        self,
        *,
        q_waypoints: ArrayLike,
        gripper_closed: Sequence[bool],
        dwell_s: float,
        velocity_limits: ArrayLike,
        acceleration_limits: ArrayLike,
        stop_time_s: float = 0.4,
        update_period_s: float,
        gripper_open_m: float = 0.085,
        gripper_closed_m: float = 0.0,
        initial_speed_scale: float = 1.0,
    ) -> None:
        """Plans the nominal loop and declares the ports, state and update.

        Args:
            q_waypoints: K x n joint positions (rad) visited in order; K >= 3 and the last row
                equals the first (a closed loop).
            gripper_closed: K flags, the gripper state held after arriving at each waypoint; the
                last equals the first.
            dwell_s: rest (s of path time) at each waypoint whose gripper state changes.
            velocity_limits: n joint speed limits (rad/s), > 0.
            acceleration_limits: n joint acceleration limits (rad/s^2), > 0.
            stop_time_s: a stop commanded by speed_scale = 0 reaches standstill within this (s).
            update_period_s: period of the discrete update (s), e.g. 0.008 for 125 Hz.
            gripper_open_m: opening width command when open (m).
            gripper_closed_m: opening width command when closed (m).
            initial_speed_scale: sigma in the default context, in [0, 1].

        Raises:
            ValueError: on malformed arguments, or when the limits cannot give both the joint
                limits during transitions and the stop within stop_time_s.
        """
        super().__init__()
        q = np.array(q_waypoints, dtype=float)
        if q.ndim != 2 or q.shape[0] < 3 or q.shape[1] < 1:
            raise ValueError(f"q_waypoints must be a K x n array with K >= 3, got shape {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError(f"q_waypoints must be finite, got {q!r}")
        num_waypoints, n = q.shape
        if not np.allclose(q[-1], q[0], rtol=0.0, atol=1e-9):
            raise ValueError(f"q_waypoints must form a loop: last {q[-1]!r} != first {q[0]!r}")
        q[-1] = q[0]
        closed = [bool(c) for c in gripper_closed]
        if len(closed) != num_waypoints:
            raise ValueError(
                f"gripper_closed has {len(closed)} entries, q_waypoints has {num_waypoints} rows"
            )
        if closed[-1] != closed[0]:
            raise ValueError(
                f"gripper_closed must form a loop: last {closed[-1]!r} != first {closed[0]!r}"
            )
        v_max = self._positive_vector("velocity_limits", velocity_limits, n)
        a_max = self._positive_vector("acceleration_limits", acceleration_limits, n)
        if not (math.isfinite(dwell_s) and dwell_s >= 0.0):
            raise ValueError(f"dwell_s={dwell_s!r} must be finite and >= 0")
        if not (math.isfinite(update_period_s) and update_period_s > 0.0):
            raise ValueError(f"update_period_s={update_period_s!r} must be finite and > 0")
        if not (math.isfinite(stop_time_s) and stop_time_s > update_period_s):
            raise ValueError(
                f"stop_time_s={stop_time_s!r} must be finite and > "
                f"update_period_s={update_period_s!r}"
            )
        for name, width in (
            ("gripper_open_m", gripper_open_m),
            ("gripper_closed_m", gripper_closed_m),
        ):
            if not (math.isfinite(width) and width >= 0.0):
                raise ValueError(f"{name}={width!r} must be finite and >= 0")
        if not (0.0 <= initial_speed_scale <= 1.0):
            raise ValueError(f"initial_speed_scale={initial_speed_scale!r} must be in [0, 1]")

        self._dt = float(update_period_s)

        # Path speed limits and the share of the acceleration limits the nominal path gets.
        ramp_a = _ACCELERATION_RAMP_SHARE * stop_time_s
        ramp_j = _JERK_RAMP_SHARE * stop_time_s
        displacements = np.diff(q, axis=0)

        def bound_for(alpha: float) -> float:
            peak = self._peak_joint_speeds(displacements, v_max, alpha * a_max)
            velocity = self._sigma_velocity_limit(a_max - alpha * a_max, peak)
            return self._limits_for(velocity, ramp_a, ramp_j).stopping_time_bound_s

        if bound_for(_MIN_ACCELERATION_FRACTION) > stop_time_s:
            alpha = _MIN_ACCELERATION_FRACTION
            peak = self._peak_joint_speeds(displacements, v_max, alpha * a_max)
            velocity = self._sigma_velocity_limit(a_max - alpha * a_max, peak)
            limits = self._limits_for(velocity, ramp_a, ramp_j)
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

        self._plan_nominal(
            q, closed, dwell_s, v_max, alpha * a_max, gripper_open_m, gripper_closed_m
        )
        # The planned path: recompute the headroom from what toppra actually produced.
        peak = np.max(np.abs(np.concatenate([self._v0, self._v1])), axis=0)
        peak_accel = np.max(np.abs(self._a), axis=0)
        if np.any(peak > v_max) or np.any(peak_accel > a_max * alpha):
            raise RuntimeError(f"toppra exceeded the limits: {peak!r}, {peak_accel!r}")
        velocity = self._sigma_velocity_limit(a_max - peak_accel, peak)
        limits = self._limits_for(velocity, ramp_a, ramp_j)
        if limits.stopping_time_bound_s > stop_time_s:
            raise ValueError(
                f"stop_time_s={stop_time_s!r} cannot be met: the planned path gives a stopping "
                f"bound of {limits.stopping_time_bound_s:.4f} s"
            )
        self._limits = dataclasses.replace(limits, nominal_acceleration_fraction=alpha)

        # Ports, state and update.
        self._speed_scale_port = self.DeclareVectorInputPort("speed_scale", 1)
        self._state_index = self.DeclareDiscreteState(
            BasicVector([0.0, float(initial_speed_scale), 0.0, 0.0])
        )
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self._dt, offset_sec=0.0, update=self._UpdatePathState
        )
        on_state = {self.xd_ticket()}
        self.DeclareVectorOutputPort("position", n, self._CalcPosition, on_state)
        self.DeclareVectorOutputPort("velocity", n, self._CalcVelocity, on_state)
        self.DeclareVectorOutputPort("state", 2 * n, self._CalcState, on_state)
        self.DeclareVectorOutputPort("gripper_opening", 1, self._CalcGripperOpening, on_state)
        self.DeclareVectorOutputPort("gripper_closed", 1, self._CalcGripperClosed, on_state)
        self.DeclareVectorOutputPort("path_time", 1, self._CalcPathTime, on_state)
        self.DeclareVectorOutputPort("path_speed", 1, self._CalcPathSpeed, on_state)
        self.DeclareVectorOutputPort("waypoint_index", 1, self._CalcWaypointIndex, on_state)

    # ---------------------------------------------------------------- helpers for others

    def nominal_loop_time(self) -> float:
        """Returns T_loop, the path time of one loop at sigma = 1 (s)."""
        return float(self._breaks[-1])

    def waypoint_arrival_times(self) -> np.ndarray:
        """Returns the path time at which each of the K waypoints is reached (before its dwell)."""
        return self._arrivals.copy()

    def eval_nominal(self, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Evaluates the nominal path at path time tau (wrapped into [0, T_loop)).

        Args:
            tau: path time (s).

        Returns:
            (q, qd, qdd): position, velocity and acceleration of q_nom with respect to tau.
        """
        i, dt = self._locate(tau)
        a = self._a[i]
        qd = self._v0[i] + a * dt
        return self._q0[i] + (self._v0[i] + 0.5 * a * dt) * dt, qd, a.copy()

    def path_speed_limits(self) -> PathSpeedLimits:
        """Returns the derived sigma limits and the stop timing."""
        return self._limits

    def stopping_time_bound(self) -> float:
        """Returns the bound (s) from speed_scale = 0 to zero commanded velocity, <= stop_time_s."""
        return self._limits.stopping_time_bound_s

    def get_speed_scale_input_port(self):
        """Returns the ``speed_scale`` input port."""
        return self._speed_scale_port

    # ---------------------------------------------------------------- construction

    @staticmethod
    def _positive_vector(name: str, value: ArrayLike, n: int) -> np.ndarray:
        vector = np.array(value, dtype=float)
        if vector.shape != (n,) or not np.all(np.isfinite(vector)) or np.any(vector <= 0.0):
            raise ValueError(f"{name}={value!r} must be {n} finite values > 0")
        return vector

    @staticmethod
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

    def _sigma_velocity_limit(self, headroom: np.ndarray, peak_speed: np.ndarray) -> float:
        moving = peak_speed > 0.0
        # A path that does not move allows any rate; cap it at 0 -> 1 within one period.
        cap = 1.0 / self._dt
        if not np.any(moving):
            return cap
        return float(min(cap, np.min(headroom[moving] / peak_speed[moving])))

    def _limits_for(self, velocity: float, ramp_a: float, ramp_j: float) -> PathSpeedLimits:
        acceleration = velocity / ramp_a
        jerk = acceleration / ramp_j
        stop = _solve_sigma(1.0, 0.0, 0.0, 0.0, velocity, acceleration, jerk)
        return PathSpeedLimits(
            nominal_acceleration_fraction=math.nan,
            velocity=velocity,
            acceleration=acceleration,
            jerk=jerk,
            full_speed_stop_s=stop.duration,
            stopping_time_bound_s=self._dt + stop.duration + ramp_a + ramp_j,
        )

    def _plan_nominal(
        self,
        q: np.ndarray,
        closed: list[bool],
        dwell_s: float,
        v_max: np.ndarray,
        a_nominal: np.ndarray,
        open_m: float,
        closed_m: float,
    ) -> None:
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
                instance = toppra.algorithm.TOPPRA(
                    [velocity_constraint, acceleration_constraint], path
                )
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
            if closed[k + 1] != closed[k] and dwell_s > 0.0:
                durations.append(float(dwell_s))
                q0.append(q[k + 1].copy())
                v0.append(np.zeros(n))
                accelerations.append(np.zeros(n))
                waypoint.append(k + 1)
                width_from.append(w)
                width_to.append(width[closed[k + 1]])
        if not durations:
            raise ValueError(
                "the loop neither moves nor dwells: q_waypoints are all equal and no gripper "
                f"change (gripper_closed={closed!r}, dwell_s={dwell_s!r})"
            )
        self._breaks = np.concatenate([[0.0], np.cumsum(durations)])
        self._durations = np.array(durations)
        self._q0 = np.array(q0)
        self._v0 = np.array(v0)
        self._a = np.array(accelerations)
        self._v1 = self._v0 + self._a * self._durations[:, None]
        self._waypoint = np.array(waypoint, dtype=float)
        self._width_from = np.array(width_from)
        self._width_to = np.array(width_to)
        self._arrivals = np.array(arrivals)
        # Motion pieces of segment k hold waypoint k's state; a dwell holds its waypoint's.
        self._piece_closed = np.array([float(closed[k]) for k in waypoint])

    # ---------------------------------------------------------------- runtime

    def _UpdatePathState(self, context: Context, discrete_state: DiscreteValues) -> None:
        tau, sigma, sigma_dot, sigma_ddot = context.get_discrete_state(self._state_index).value()
        scale = float(self._speed_scale_port.Eval(context)[0])
        target = 0.0 if math.isnan(scale) else min(max(scale, 0.0), 1.0)
        dt = self._dt
        if sigma == target and sigma_dot == 0.0 and sigma_ddot == 0.0:
            new = (target, 0.0, 0.0)
            sigma_middle = target
        else:
            limits = self._limits
            trajectory = _solve_sigma(
                sigma,
                sigma_dot,
                sigma_ddot,
                target,
                limits.velocity,
                limits.acceleration,
                limits.jerk,
            )
            sigma_middle = trajectory.at_time(0.5 * dt)[0][0]
            if trajectory.duration <= dt:
                new = (target, 0.0, 0.0)
            else:
                p, v, a = trajectory.at_time(dt)
                new = (min(max(p[0], 0.0), 1.0), v[0], a[0])
        # Simpson's rule: exact for the cubic pieces of a jerk-limited profile.
        tau += dt * (sigma + 4.0 * min(max(sigma_middle, 0.0), 1.0) + new[0]) / 6.0
        loop_time = self._breaks[-1]
        if tau >= loop_time:
            tau = math.fmod(tau, loop_time)
        discrete_state.get_mutable_vector(self._state_index).SetFromVector(
            [tau, new[0], new[1], new[2]]
        )

    def _locate(self, tau: float) -> tuple[int, float]:
        tau = math.fmod(tau, self._breaks[-1])
        if tau < 0.0:
            tau += self._breaks[-1]
        i = int(np.searchsorted(self._breaks, tau, side="right")) - 1
        i = min(max(i, 0), len(self._durations) - 1)
        return i, tau - self._breaks[i]

    def _tau_sigma(self, context: Context) -> tuple[float, float]:
        x = context.get_discrete_state(self._state_index).value()
        return float(x[_TAU]), float(x[_SIGMA])

    def _position_velocity(self, context: Context) -> tuple[np.ndarray, np.ndarray]:
        tau, sigma = self._tau_sigma(context)
        i, dt = self._locate(tau)
        a = self._a[i]
        q = self._q0[i] + (self._v0[i] + 0.5 * a * dt) * dt
        return q, (self._v0[i] + a * dt) * sigma

    def _CalcPosition(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._position_velocity(context)[0])

    def _CalcVelocity(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._position_velocity(context)[1])

    def _CalcState(self, context: Context, output: BasicVector) -> None:
        q, qd = self._position_velocity(context)
        output.SetFromVector(np.concatenate([q, qd]))

    def _CalcGripperOpening(self, context: Context, output: BasicVector) -> None:
        i, dt = self._locate(self._tau_sigma(context)[0])
        f = min(max(dt / self._durations[i], 0.0), 1.0)
        blend = f * f * f * (10.0 + f * (-15.0 + 6.0 * f))  # minimum jerk, 0 -> 1
        output.SetAtIndex(
            0, self._width_from[i] + (self._width_to[i] - self._width_from[i]) * blend
        )

    def _CalcGripperClosed(self, context: Context, output: BasicVector) -> None:
        i, _ = self._locate(self._tau_sigma(context)[0])
        output.SetAtIndex(0, self._piece_closed[i])

    def _CalcPathTime(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, self._tau_sigma(context)[0])

    def _CalcPathSpeed(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, self._tau_sigma(context)[1])

    def _CalcWaypointIndex(self, context: Context, output: BasicVector) -> None:
        i, _ = self._locate(self._tau_sigma(context)[0])
        output.SetAtIndex(0, self._waypoint[i])
