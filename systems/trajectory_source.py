"""A speed-scaled reference along a nominal joint-space path that can be replaced at run time.

The path comes from the ``path`` input (a `NominalPath`, e.g. from a `RoutinePlanner`); a
jerk-limited path speed (ruckig) scales it from the ``speed_scale`` input that the Speed and
Separation Monitoring supervisor drives (1 = nominal, 0 = category-2 stop on the path).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, State, ValueProducer

from barrierless.systems.leaf_system import WitnessFreeLeafSystem
from barrierless.systems.nominal_path import NominalPath, PathSpeedLimits, solve_path_speed

__all__ = ["PathState", "PathSpeedLimits", "SpeedScaledTrajectorySource"]

# A new path may start where the arm is (or will rest) this close, per joint (rad), and with the
# gripper opening this close (m); anything further would be a jump.
_POSITION_TOLERANCE_RAD = 1e-9
_OPENING_TOLERANCE_M = 1e-9

# Discrete-state layout.
_TAU, _SIGMA, _SIGMA_DOT, _SIGMA_DDOT = range(4)


@dataclasses.dataclass(frozen=True)
class PathState:
    """The source's abstract state: the path it runs and what it did with those it was sent."""

    active: NominalPath  # the path tau runs along
    pending: NominalPath | None = None  # takes over when tau reaches switch_tau
    switch_tau: float = math.nan  # rest point of the active path where pending starts (s)
    seen_uid: str = ""  # uid of the last path read on the input, so each is judged once
    switches: int = 0  # paths that became active at run time
    rejected: int = 0  # paths refused because they would have made the command jump

    def __copy__(self) -> PathState:
        return self

    def __deepcopy__(self, memo: dict) -> PathState:
        # Immutable: cloned Contexts share it (pydrake deep-copies Python values).
        return self


class SpeedScaledTrajectorySource(WitnessFreeLeafSystem):
    """Runs the nominal path from its ``path`` input at a commanded share of its nominal speed.

    .. pydrake_system::

        name: SpeedScaledTrajectorySource
        input_ports:
        - speed_scale
        - path
        output_ports:
        - position
        - velocity
        - state
        - gripper_opening
        - gripper_closed
        - path_time
        - path_speed
        - waypoint_index
        - path_switches
        - rejected_paths

    **Path speed.** The path time tau along the active path q_nom (see `plan_nominal_path`)
    advances as d(tau)/dt = sigma and the command is q = q_nom(tau), qdot = q_nom'(tau) sigma,
    so qddot = q_nom''(tau) sigma^2 + q_nom'(tau) sigma_dot. sigma follows the clamped
    ``speed_scale`` through a 1-dof ruckig position-interface trajectory (target velocity and
    acceleration 0) under the active path's `PathSpeedLimits`, which keep the joint velocity and
    acceleration limits during any transition and a stop within the path's ``stop_time_s``.
    Values are clamped to [0, 1] and NaN reads as 0 (stop, the safe side). 0 is a category-2
    stop: sigma decelerates to 0 along the path under the path's stop limits (each joint within
    its stop deceleration, see `plan_nominal_path`), the output holds q_nom(tau) with zero
    velocity (still powered), and a later positive scale resumes from the same tau. A positive
    scale read during a stop's deceleration solves from the state pulled inside the transition
    limits: sigma and q stay continuous, the joint acceleration may step down to within them.

    **Path input.** A path on ``path`` that differs (by ``uid``) from the last one read is judged
    once, at the next update, against the commanded motion; the command never jumps:

    - It starts at the commanded position (within 1e-9 rad per joint, gripper opening within
      1e-9 m) and the commanded velocity is exactly 0 (sigma = 0, or q_nom' = 0 at a rest
      point): it becomes active at once, tau := 0 on it.
    - Else, it starts at the position (and gripper opening) of a rest point of the active path
      ahead of tau, up to its end T (where a loop wraps): the first such one is scheduled, and
      when tau reaches it the new path continues from its tau 0 (the overshoot of that update
      carried over). Both ends are at rest, so q and qdot are continuous; the sigma state carries
      over and the ruckig limits become the new path's. A stop before the rest point delays the
      switch; a later accepted path replaces a scheduled one.
    - Else it is rejected: the active path and any scheduled switch stay, ``rejected_paths``
      counts it. So is a path with another number of joints or update period.

    The active path sent again cancels a scheduled switch. ``path_switches`` counts the paths
    that became active at run time. At Initialize the source adopts the path on its input, from
    tau = 0, if it is not the active one (nothing has moved yet; counted neither way). The input
    may stay unconnected: the source then runs ``default_path``; anything but a NominalPath on
    it raises ValueError. A path with ``loop=False`` holds at its end (q_end, zero velocity;
    sigma keeps following the input) until it is replaced; a looping path wraps tau at T.

    **State**: discrete [tau, sigma, sigma_dot, sigma_ddot] and an abstract `PathState` (the
    active and scheduled paths, the counts), both advanced by one unrestricted update every
    ``update_period_s``. The update at t_k reads the inputs, re-solves ruckig from the stored
    state (no hidden solver state), advances sigma by one period and tau by the integral of
    sigma over it (Simpson's rule on the ruckig profile); the outputs show the new state from
    t_k on (a zero-order hold). They depend on the state only. The same update (and the one
    adopting a path at Initialize) also stores the command it implies, q_nom(tau),
    q_nom'(tau) sigma and the gripper opening, in three more discrete groups, which the
    ``position``, ``velocity`` and ``gripper_opening`` outputs are (state output ports: a step
    that pulls them makes no Python call; 1.07x less CPU time a verification trial than
    computing them in output callbacks). So the state is only to be changed by the updates.
    One update costs ~15-20 us with a RoutinePlanner connected, ~7 us of it the copies of the
    abstract state and the read of the path input.

    Outputs: ``position`` / ``velocity`` (n), ``state`` (2n, position then velocity, e.g. for an
    InverseDynamicsController), ``gripper_opening`` (m, blended across a dwell),
    ``gripper_closed`` (0/1, switches on arrival at the waypoint, i.e. at the start of the dwell),
    ``path_time`` (tau on the active path, s), ``path_speed`` (sigma), ``waypoint_index`` (last
    waypoint of the active path reached; on a loop K-1 only during the final dwell, then 0
    again), ``path_switches`` and ``rejected_paths`` (counts).
    """

    def __init__(
        self,
        *,
        default_path: NominalPath,
        update_period_s: float,
        initial_speed_scale: float = 1.0,
    ) -> None:
        """Declares the ports, state and update.

        Args:
            default_path: the active path in a default Context and the ``path`` input's model
                value; it sets the number of joints n.
            update_period_s: period of the update (s), e.g. 0.008 for 125 Hz; every path must
                have been planned for it.
            initial_speed_scale: sigma in the default context, in [0, 1].

        Raises:
            ValueError: on malformed arguments.
        """
        super().__init__()
        if not isinstance(default_path, NominalPath):
            raise ValueError(f"default_path={default_path!r} must be a NominalPath")
        if not (math.isfinite(update_period_s) and update_period_s > 0.0):
            raise ValueError(f"update_period_s={update_period_s!r} must be finite and > 0")
        if default_path.update_period_s != update_period_s:
            raise ValueError(
                f"default_path was planned for update_period_s="
                f"{default_path.update_period_s!r}, not update_period_s={update_period_s!r}"
            )
        if not (0.0 <= initial_speed_scale <= 1.0):
            raise ValueError(f"initial_speed_scale={initial_speed_scale!r} must be in [0, 1]")
        self._dt = float(update_period_s)
        self._default_path = default_path
        n = default_path.num_joints
        self._num_joints = n

        self._speed_scale_port = self.DeclareVectorInputPort("speed_scale", 1)
        self._path_port = self.DeclareAbstractInputPort("path", AbstractValue.Make(default_path))
        self._path_speed_index = self.DeclareDiscreteState(
            BasicVector([0.0, float(initial_speed_scale), 0.0, 0.0])
        )
        self._path_state_index = self.DeclareAbstractState(
            AbstractValue.Make(PathState(active=default_path, seen_uid=default_path.uid))
        )
        # The command q_nom(tau), q_nom'(tau) sigma and the gripper opening, kept in the state
        # by the same updates that move tau, sigma or the path (the outputs are copies of it:
        # no Python call when a step pulls them).
        q0, qd0, opening0 = default_path.motion(0.0, speed=float(initial_speed_scale))
        self._position_index = self.DeclareDiscreteState(BasicVector(q0))
        self._velocity_index = self.DeclareDiscreteState(BasicVector(qd0))
        self._opening_index = self.DeclareDiscreteState(BasicVector([opening0]))
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            period_sec=self._dt, offset_sec=0.0, update=self._UpdatePath
        )
        self.DeclareInitializationUnrestrictedUpdateEvent(self._AdoptInputPath)
        on_state = {self.xd_ticket(), self.xa_ticket()}
        # (tau, sigma, active path), computed once per update for the other outputs.
        self._motion_cache = self.DeclareCacheEntry(
            "path time, path speed, active path",
            ValueProducer(
                allocate=lambda: AbstractValue.Make((0.0, 0.0, default_path)),
                calc=self._CalcMotion,
            ),
            on_state,
        )
        self.DeclareStateOutputPort("position", self._position_index)
        self.DeclareStateOutputPort("velocity", self._velocity_index)
        self.DeclareVectorOutputPort("state", 2 * n, self._CalcState, on_state)
        self.DeclareStateOutputPort("gripper_opening", self._opening_index)
        self.DeclareVectorOutputPort("gripper_closed", 1, self._CalcGripperClosed, on_state)
        self.DeclareVectorOutputPort("path_time", 1, self._CalcPathTime, on_state)
        self.DeclareVectorOutputPort("path_speed", 1, self._CalcPathSpeed, on_state)
        self.DeclareVectorOutputPort("waypoint_index", 1, self._CalcWaypointIndex, on_state)
        self.DeclareVectorOutputPort("path_switches", 1, self._CalcPathSwitches, on_state)
        self.DeclareVectorOutputPort("rejected_paths", 1, self._CalcRejectedPaths, on_state)

    # ---------------------------------------------------------------- helpers for others

    def default_path(self) -> NominalPath:
        """Returns the path given to the constructor (active in a default Context)."""
        return self._default_path

    def eval_nominal(self, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Evaluates ``default_path`` at path time tau (see `NominalPath.eval`).

        Args:
            tau: path time (s).

        Returns:
            (q, qd, qdd): position, velocity and acceleration of q_nom with respect to tau.
        """
        return self._default_path.eval(tau)

    def get_path_state(self, context: Context) -> PathState:
        """Returns the active and scheduled paths and the counts in this system's context."""
        return context.get_abstract_state(self._path_state_index).get_value()

    def get_active_path(self, context: Context) -> NominalPath:
        """Returns the path that tau runs along in this system's context."""
        return self.get_path_state(context).active

    def get_speed_scale_input_port(self):
        """Returns the ``speed_scale`` input port."""
        return self._speed_scale_port

    def get_path_input_port(self):
        """Returns the ``path`` input port."""
        return self._path_port

    # ---------------------------------------------------------------- runtime

    def _read_path(self, context: Context) -> NominalPath | None:
        """Returns the path on the input, None if it is not connected."""
        if not self._path_port.HasValue(context):
            return None
        path = self._path_port.Eval(context)
        if not isinstance(path, NominalPath):
            raise ValueError(f"the path input holds {path!r}, not a NominalPath")
        return path

    def _AdoptInputPath(self, context: Context, state: State) -> None:
        path = self._read_path(context)
        record = self.get_path_state(context)
        if path is None or path.uid == record.active.uid or not self._compatible(path):
            return
        state.get_mutable_abstract_state(self._path_state_index).set_value(
            dataclasses.replace(
                record, active=path, pending=None, switch_tau=math.nan, seen_uid=path.uid
            )
        )
        state.get_mutable_discrete_state(self._path_speed_index).SetAtIndex(_TAU, 0.0)
        sigma = context.get_discrete_state(self._path_speed_index).GetAtIndex(_SIGMA)
        self._set_command(state, path, 0.0, sigma)

    def _UpdatePath(self, context: Context, state: State) -> None:
        x = context.get_discrete_state(self._path_speed_index).value()
        tau, sigma, sigma_dot, sigma_ddot = x.tolist()
        old_record = self.get_path_state(context)
        record = old_record
        requested = self._read_path(context)
        if requested is not None and requested.uid != record.seen_uid:
            record, tau = self._judge(record, requested, tau, sigma)
        path = record.active

        scale = float(self._speed_scale_port.Eval(context)[0])
        target = 0.0 if math.isnan(scale) else min(max(scale, 0.0), 1.0)
        dt = self._dt
        if sigma == target and sigma_dot == 0.0 and sigma_ddot == 0.0:
            new = (target, 0.0, 0.0)
            sigma_middle = target
        else:
            limits = path.limits
            if target == 0.0:  # a category-2 stop: the stop deceleration's limits
                bounds = (limits.stop_velocity, limits.stop_acceleration, limits.stop_jerk)
            else:
                bounds = (limits.velocity, limits.acceleration, limits.jerk)
            trajectory = solve_path_speed(sigma, sigma_dot, sigma_ddot, target, *bounds)
            sigma_middle = trajectory.at_time(0.5 * dt)[0][0]
            if trajectory.duration <= dt:
                new = (target, 0.0, 0.0)
            else:
                p, v, a = trajectory.at_time(dt)
                new = (min(max(p[0], 0.0), 1.0), v[0], a[0])
        # Simpson's rule: exact for the cubic pieces of a jerk-limited profile.
        tau += dt * (sigma + 4.0 * min(max(sigma_middle, 0.0), 1.0) + new[0]) / 6.0
        if record.pending is not None and tau >= record.switch_tau:
            tau -= record.switch_tau
            record = dataclasses.replace(
                record,
                active=record.pending,
                pending=None,
                switch_tau=math.nan,
                switches=record.switches + 1,
            )
            path = record.active
        end = path.breaks[-1]
        if tau >= end:
            tau = math.fmod(tau, end) if path.loop else end
        state.get_mutable_discrete_state(self._path_speed_index).SetFromVector(
            [tau, new[0], new[1], new[2]]
        )
        self._set_command(state, path, tau, new[0])
        if record is not old_record:
            state.get_mutable_abstract_state(self._path_state_index).set_value(record)

    def _set_command(self, state: State, path: NominalPath, tau: float, sigma: float) -> None:
        """The command the outputs show for path time tau and path speed sigma on ``path``."""
        q, qd, opening = path.motion(tau, speed=sigma)
        state.get_mutable_discrete_state(self._position_index).SetFromVector(q)
        state.get_mutable_discrete_state(self._velocity_index).SetFromVector(qd)
        state.get_mutable_discrete_state(self._opening_index).SetAtIndex(0, opening)

    def _compatible(self, path: NominalPath) -> bool:
        return path.num_joints == self._num_joints and path.update_period_s == self._dt

    def _judge(
        self, record: PathState, path: NominalPath, tau: float, sigma: float
    ) -> tuple[PathState, float]:
        """Applies the switching policy (class docstring) to a newly read path.

        Returns:
            The new PathState and tau (0 on an immediate switch, else unchanged).
        """
        seen = dataclasses.replace(record, seen_uid=path.uid)
        if not self._compatible(path):
            return dataclasses.replace(seen, rejected=record.rejected + 1), tau
        if path.uid == record.active.uid:
            return dataclasses.replace(seen, pending=None, switch_tau=math.nan), tau
        active = record.active
        q, qd = active.position_velocity(tau)
        if not np.any(qd * sigma) and self._starts_at(path, q, active.gripper_opening(tau)):
            switched = dataclasses.replace(
                seen,
                active=path,
                pending=None,
                switch_tau=math.nan,
                switches=record.switches + 1,
            )
            return switched, 0.0
        for rest in active.rest_times:
            if rest <= tau:
                continue
            q_rest = active.position_velocity(rest)[0]
            if self._starts_at(path, q_rest, active.gripper_opening(rest)):
                return dataclasses.replace(seen, pending=path, switch_tau=float(rest)), tau
        return dataclasses.replace(seen, rejected=record.rejected + 1), tau

    @staticmethod
    def _starts_at(path: NominalPath, q: np.ndarray, opening: float) -> bool:
        return bool(
            np.max(np.abs(path.start - q)) <= _POSITION_TOLERANCE_RAD
            and abs(path.gripper_opening(0.0) - opening) <= _OPENING_TOLERANCE_M
        )

    def _tau_sigma_path(self, context: Context) -> tuple[float, float, NominalPath]:
        return self._motion_cache.Eval(context)[:3]

    def _CalcMotion(self, context: Context, value: AbstractValue) -> None:
        x = context.get_discrete_state(self._path_speed_index).value()
        value.set_value((float(x[_TAU]), float(x[_SIGMA]), self.get_path_state(context).active))

    def _CalcState(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(
            np.concatenate(
                [
                    context.get_discrete_state(self._position_index).value(),
                    context.get_discrete_state(self._velocity_index).value(),
                ]
            )
        )

    def _CalcGripperClosed(self, context: Context, output: BasicVector) -> None:
        tau, _, path = self._tau_sigma_path(context)
        output.SetAtIndex(0, path.gripper_closed(tau))

    def _CalcPathTime(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, self._tau_sigma_path(context)[0])

    def _CalcPathSpeed(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, self._tau_sigma_path(context)[1])

    def _CalcWaypointIndex(self, context: Context, output: BasicVector) -> None:
        tau, _, path = self._tau_sigma_path(context)
        output.SetAtIndex(0, path.waypoint_index(tau))

    def _CalcPathSwitches(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, float(self.get_path_state(context).switches))

    def _CalcRejectedPaths(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, float(self.get_path_state(context).rejected))
