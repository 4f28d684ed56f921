"""The avoidance mode's replanner: stop on a conflict ahead, detour, rejoin the routine."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, State

from barrierless.systems.avoidance_planning import (
    CHECK_STEP_RAD,
    Obstacles,
    ObstacleScene,
    blocked_end,
    first_conflict,
    plan_detour,
    segment_samples,
    walk_time_to_keep_out,
)
from barrierless.systems.leaf_system import WitnessFreeLeafSystem
from barrierless.systems.nominal_path import NominalPath
from barrierless.systems.operators import STATE_SIZE

# Replanner phases.
RUN, STOPPING, OFFERED, BLOCKED = "run", "stopping", "offered", "blocked"
# The source refused the path offered: stopped until a new plan from rest is taken.
REJECTED = "rejected"
# The detour's time estimate: seconds per rad of the largest joint displacement, from the
# slowest joint's velocity limit, doubled for the acceleration phases.
_TIME_ESTIMATE_FACTOR = 2.0
# Predictions are stopped at the keep-out footprint within this much time ahead, s (longer than
# the horizon and any detour's time estimate; beyond it they walk straight on).
_PREDICTION_SPAN_S = 5.0


@dataclasses.dataclass(frozen=True)
class Routine:
    """The routine a replanner rejoins: its loop, waypoints and the rest of it from each one."""

    path: NominalPath  # the routine loop
    q: np.ndarray  # (K, n) its waypoints, first == last (home), rad
    closed: tuple  # K gripper states held after each waypoint
    tails: dict  # k -> (path from waypoint k to home, its labels), 1 <= k <= K - 2

    @property
    def labels(self) -> tuple:
        return tuple(range(len(self.q)))

    def __copy__(self) -> Routine:
        return self

    def __deepcopy__(self, memo: dict) -> Routine:
        return self


def routine_waypoints(path: NominalPath) -> tuple[np.ndarray, list[bool]]:
    """(K, n) waypoints of a planned routine and the gripper state held after each: its
    positions and gripper states at its arrivals (see `plan_nominal_path`)."""
    q = np.array([path.position_velocity(float(t))[0] for t in path.arrivals])
    # The piece that starts at each arrival (a dwell or the next segment) holds its state.
    starts = np.searchsorted(path.breaks[:-1], path.arrivals - 1e-9)
    last = len(path.piece_closed) - 1
    closed = [bool(path.piece_closed[min(i, last)]) for i in starts]
    if path.loop:
        closed[-1] = closed[0]
    return q, closed


@dataclasses.dataclass(frozen=True)
class ReplannerState:
    """The replanner's abstract state (immutable; cloned Contexts share it)."""

    phase: str
    routine: Routine  # what detours rejoin (set_routine replaces it)
    offered: NominalPath  # on the path output
    active: NominalPath  # what the trajectory source runs (as far as the switches tell)
    active_labels: tuple  # routine waypoint index of each waypoint of `active` (-1: none)
    queue: tuple = ()  # (path, labels) to offer, one per switch, after the offered one
    offered_labels: tuple = ()
    switches_seen: float = 0.0
    rejected_seen: float = 0.0  # the source's rejected_paths count last read
    rejections: int = 0  # offered paths the source refused (each replanned from rest)
    seen_xy: np.ndarray | None = None  # the seen states velocities are measured from, and when
    seen_time: float = 0.0
    velocity: np.ndarray | None = None  # (n, 2) m/s
    # What the last failed plan saw: seen states and velocities (a change of either retries).
    failed_seen: np.ndarray | None = None
    conflicts: int = 0
    detours: int = 0
    failures: int = 0
    last_planning_s: float = float("nan")  # wall-clock time of the last replanning
    # Why the last plan failed: "goal" (the waypoint blocked), "start" (the arm stands inside
    # an inflated obstacle), "search" (no way within the budget), "retimed" (the retimed path
    # meets an obstacle over the horizon), "gripper" (stopped during a gripper move),
    # "rejected" (the source refused the path offered: replanned from rest).
    last_failure: str = ""
    # The last detour (its path's uid) and its tcp polyline, world frame, m (for the replay).
    detour_uid: str = ""
    detour_xyz: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))

    def __copy__(self) -> ReplannerState:
        return self

    def __deepcopy__(self, memo: dict) -> ReplannerState:
        return self


class AvoidanceReplanner(WitnessFreeLeafSystem):
    """Checks the path ahead against the seen operators; stops, detours and rejoins the routine.

    .. pydrake_system::
        name: AvoidanceReplanner
        input_ports:
        - seen_states
        - path_time
        - path_speed
        - position_commanded
        - path_switches
        - rejected_paths
        output_ports:
        - path
        - stop_request
        - counts
        - detour_points

    Every ``update_period`` it samples the active path from the trajectory source's
    ``path_time`` over ``horizon`` s of path time (CHECK_STEP_RAD apart) and checks each
    configuration against the obstacles (:class:`ObstacleScene`) where the seen operators are
    and where they will be that long ahead along their velocities (differences of seen states
    ``velocity_window`` apart). On a conflict it raises ``stop_request`` (the supervisor's
    category-2 stop). Once the source stands still (``path_speed`` 0) it plans a detour from the commanded
    position to the routine's next waypoint (`plan_detour`, retimed by ``plan_path``, loop
    False) and offers it on ``path``; the source takes it at once (it starts where the arm
    rests). When the source reports the switch the stop is released, and the rest of the routine
    from that waypoint (planned at construction) and then the routine loop are offered, each
    scheduled at the rest point where the previous path ends. No detour (the waypoint blocked,
    nothing within ``budget_s``): the stop holds, and the planning is tried again on each new
    seen state; as soon as the path ahead is clear the stop is released on the path it was on.
    The true operators are never read.

    **Refused paths.** When the source's ``rejected_paths`` count grows, the path offered (and
    whatever was queued behind it) cannot follow: the replanner requests the stop, offers the
    path running again and, once the source stands still, plans anew from where the arm rests
    (phase ``rejected``, counted in ``rejections``, ``last_failure`` "rejected"). A plan that
    fails then holds the stop like any other (BLOCKED, retried on new seen states); the stop is
    released on a clear way only if the path run leads on (the routine loop, or a path queued
    after it), never at the dead end of a detour whose rest was refused.

    ``counts``: [conflicts, detours, failed plans, wall-clock seconds of the last plan,
    rejections].
    ``detour_points``: (M, 3) the gripper's tcp along the detour while it is offered or run
    (the straight joint-space segments between its via configurations, CHECK_STEP_RAD apart),
    else (0, 3).
    """

    def __init__(
        self,
        *,
        scene: ObstacleScene,
        routine: NominalPath,
        q_waypoints: np.ndarray,
        gripper_closed: list[bool],
        plan_path: Callable[..., NominalPath],
        velocity_limits: np.ndarray,
        p_WBase_xy: np.ndarray,
        reach: float,
        horizon: float,
        budget_s: float,
        velocity_window: float,
        update_period: float,
        seed: int = 0,
        keep_out: tuple | None = None,
        body_radius: float = 0.0,
    ):
        """
        Args:
            scene: the obstacle scene (its slots are the seen-states slots).
            routine: the routine loop, planned from q_waypoints and gripper_closed.
            q_waypoints: (K, 6) the routine's waypoints, first == last (home), rad.
            gripper_closed: K gripper states.
            plan_path: plan_path(q_waypoints=..., gripper_closed=..., loop=False) ->
                NominalPath, the project's toppra planning with the scenario's limits.
            velocity_limits: (6,) joint velocity limits, rad/s (the detour's time estimate).
            p_WBase_xy: the robot base axis, world frame, m.
            reach: the arm's horizontal reach from it (gripper included), m: obstacles farther
                than reach + their radius are not checked.
            horizon: path time checked ahead, s.
            budget_s: wall-clock time one plan may take, s.
            velocity_window: an operator's velocity is the difference of seen states at
                least this far apart over their time, s (a shorter one amplifies the noise).
            update_period: seconds between checks (the control period).
            seed: seeds the planner's random via configurations.
            keep_out: (x_min, x_max, y_min, y_max) of the footprint nobody walks through (the
                table, `ObstacleScene.table_footprint`), m: a prediction stops where a body of
                ``body_radius`` meets it. None: predictions walk straight on.
            body_radius: the seen operators' body radius, m.
        """
        super().__init__()
        for name, value in (
            ("horizon", horizon),
            ("budget_s", budget_s),
            ("velocity_window", velocity_window),
            ("update_period", update_period),
        ):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name}={value!r} must be finite and > 0")
        q = np.asarray(q_waypoints, dtype=float)
        if q.ndim != 2 or len(q) != len(gripper_closed) or len(q) < 3:
            raise ValueError(
                f"q_waypoints (shape {q.shape}) and gripper_closed ({len(gripper_closed)}) "
                "must give K >= 3 waypoints each"
            )
        self._scene = scene
        self._plan_path = plan_path
        self._seconds_per_rad = _TIME_ESTIMATE_FACTOR / float(np.min(velocity_limits))
        self._horizon = float(horizon)
        self._p_WBase_xy = np.asarray(p_WBase_xy, dtype=float)[:2]
        self._reach = float(reach)
        self._budget = float(budget_s)
        self._velocity_window = float(velocity_window)
        self._seed = int(seed)
        if keep_out is not None and (len(keep_out) != 4 or not np.all(np.isfinite(keep_out))):
            raise ValueError(f"keep_out={keep_out!r} must be 4 finite numbers or None")
        if not (np.isfinite(body_radius) and body_radius >= 0):
            raise ValueError(f"body_radius={body_radius!r} must be finite and >= 0")
        self._keep_out = None if keep_out is None else tuple(float(v) for v in keep_out)
        self._body_radius = float(body_radius)
        self._n = scene.num_slots
        self._routine = self.make_routine(routine, q, gripper_closed)
        initial = ReplannerState(
            phase=RUN,
            routine=self._routine,
            offered=routine,
            active=routine,
            active_labels=self._routine.labels,
        )
        self._seen_port = self.DeclareVectorInputPort("seen_states", STATE_SIZE * self._n)
        self._tau_port = self.DeclareVectorInputPort("path_time", 1)
        self._sigma_port = self.DeclareVectorInputPort("path_speed", 1)
        self._q_port = self.DeclareVectorInputPort("position_commanded", q.shape[1])
        self._switches_port = self.DeclareVectorInputPort("path_switches", 1)
        self._rejected_port = self.DeclareVectorInputPort("rejected_paths", 1)
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(initial))
        self.DeclarePeriodicUnrestrictedUpdateEvent(update_period, 0.0, self._Update)
        ticket = {self.xa_ticket()}
        self.DeclareAbstractOutputPort(
            "path", lambda: AbstractValue.Make(routine), self._CalcPath, ticket
        )
        self.DeclareVectorOutputPort("stop_request", BasicVector(1), self._CalcStop, ticket)
        self.DeclareVectorOutputPort("counts", BasicVector(5), self._CalcCounts, ticket)
        self.DeclareAbstractOutputPort(
            "detour_points",
            lambda: AbstractValue.Make(np.zeros((0, 3))),
            self._CalcDetourPoints,
            ticket,
        )

    def get_state(self, context: Context) -> ReplannerState:
        return context.get_abstract_state(self._state_index).get_value()

    def make_routine(
        self, path: NominalPath, q_waypoints: np.ndarray, gripper_closed: list[bool]
    ) -> Routine:
        """Plans the rest of the routine from each of its waypoints (``plan_path``)."""
        q = np.asarray(q_waypoints, dtype=float)
        closed = tuple(bool(c) for c in gripper_closed)
        if q.ndim != 2 or len(q) != len(closed) or len(q) < 3:
            raise ValueError(
                f"q_waypoints (shape {q.shape}) and gripper_closed ({len(closed)}) "
                "must give K >= 3 waypoints each"
            )
        K = len(q)
        # The rest of the routine from waypoint k (1 <= k <= K - 2) to home: it starts at w_k
        # with the gripper as it arrives there, then dwells if the state changes at w_k.
        tails = {}
        for k in range(1, K - 1):
            tail = self._plan_path(
                q_waypoints=np.vstack([q[k], q[k:]]),
                gripper_closed=[closed[k - 1], *closed[k:]],
                loop=False,
            )
            tails[k] = (tail, (-1, *range(k, K)))
        return Routine(path=path, q=q, closed=closed, tails=tails)

    def set_routine(self, context: Context, path: NominalPath) -> None:
        """Starts this system's context over on another routine loop (e.g. a trial's, see
        ``CellDiagram.set_trial``): its waypoints are read off the path (`routine_waypoints`),
        the rest of it from each is planned anew, and it is the path offered and active.

        Raises:
            ValueError: if path is not a looping NominalPath with >= 3 waypoints.
        """
        if not isinstance(path, NominalPath) or not path.loop:
            raise ValueError(f"path={path!r} must be a looping NominalPath")
        if path.uid == self._routine.path.uid:
            routine = self._routine
        else:
            routine = self.make_routine(path, *routine_waypoints(path))
        x = self.get_state(context)
        context.get_mutable_abstract_state(self._state_index).set_value(
            dataclasses.replace(
                x,
                phase=RUN,
                routine=routine,
                offered=path,
                active=path,
                active_labels=routine.labels,
                offered_labels=(),
                queue=(),
            )
        )

    # ------------------------------------------------------------------ pure helpers

    def obstacles(self, seen: np.ndarray, velocity: np.ndarray | None) -> Obstacles:
        states = np.asarray(seen, dtype=float).reshape(self._n, STATE_SIZE)
        present = (states[:, 3] > 0.5) & np.all(np.isfinite(states[:, :3]), axis=1)
        xy = np.where(present[:, None], states[:, :2], 0.0)
        v = np.zeros((self._n, 2)) if velocity is None else np.where(present[:, None], velocity, 0)
        limit = None
        if self._keep_out is not None and np.any(v):
            limit = walk_time_to_keep_out(
                xy,
                v,
                rect=self._keep_out,
                body_radius=self._body_radius,
                span_s=_PREDICTION_SPAN_S,
            )
        return Obstacles(xy=xy, velocity=v, height=states[:, 2], present=present, walk_limit=limit)

    def path_ahead(self, path: NominalPath, tau: float) -> tuple[np.ndarray, np.ndarray]:
        """Configurations of ``path`` from tau over the horizon, and their path-time offsets."""
        speed = max(float(np.max(np.abs(path.v0))), 1e-6)
        step = CHECK_STEP_RAD / speed
        offsets = np.arange(0.0, self._horizon + 0.5 * step, step)
        q = np.array([path.position_velocity(tau + s)[0] for s in offsets])
        return q, offsets

    def conflict_ahead(self, path: NominalPath, tau: float, obstacles: Obstacles) -> bool:
        """True if a configuration of ``path`` within the horizon from tau meets an obstacle."""
        if not obstacles.present.any():
            return False
        # Nobody within reach now or at the horizon: nothing to check.
        reach = self._reach + self._scene.radius
        near = [
            np.linalg.norm(xy - self._p_WBase_xy, axis=1)[obstacles.present] <= reach
            for xy in (obstacles.xy, obstacles.at(self._horizon))
        ]
        if not (near[0].any() or near[1].any()):
            return False
        q, offsets = self.path_ahead(path, tau)
        return first_conflict(self._scene, q, offsets, obstacles) is not None

    # ------------------------------------------------------------------ update

    def _Update(self, context: Context, state: State) -> None:
        x = self.get_state(context)
        t = context.get_time()
        seen = np.asarray(self._seen_port.Eval(context), dtype=float).copy()
        tau = float(self._tau_port.Eval(context)[0])
        sigma = float(self._sigma_port.Eval(context)[0])
        switches = float(self._switches_port.Eval(context)[0])
        rejected = float(self._rejected_port.Eval(context)[0])
        changes = {}
        # Operator velocities: differences of seen states at least velocity_window apart.
        if x.seen_xy is None:
            changes["seen_xy"], changes["seen_time"] = seen, t
        elif t - x.seen_time < self._velocity_window - 1e-9:
            pass
        elif np.array_equal(seen, x.seen_xy, equal_nan=True):
            # Nothing seen moved over the whole window: everybody stands still. (Only the
            # reference is kept, so that a later change is measured from a sample's time.)
            changes["velocity"] = np.zeros((self._n, 2))
        else:
            old = x.seen_xy.reshape(self._n, STATE_SIZE)
            new = seen.reshape(self._n, STATE_SIZE)
            both = (old[:, 3] > 0.5) & (new[:, 3] > 0.5)
            v = np.where(both[:, None], (new[:, :2] - old[:, :2]) / (t - x.seen_time), 0)
            changes["velocity"] = np.nan_to_num(v)
            changes["seen_xy"], changes["seen_time"] = seen, t
        velocity = changes.get("velocity", x.velocity)
        if velocity is not None:  # a slot that was empty at the reference has no velocity yet
            reference = changes.get("seen_xy", x.seen_xy).reshape(self._n, STATE_SIZE)
            velocity = np.where((reference[:, 3] > 0.5)[:, None], velocity, 0.0)
        obstacles = self.obstacles(seen, velocity)
        # The source took the path offered: it is active now; offer the next one queued.
        if switches > x.switches_seen:
            changes.update(switches_seen=switches, active=x.offered, active_labels=x.offered_labels)
            if x.queue:
                (path, labels), *rest = x.queue
                changes.update(offered=path, offered_labels=labels, queue=tuple(rest))
            if x.phase == OFFERED:
                changes["phase"] = RUN
        x = dataclasses.replace(x, **changes)
        if rejected > x.rejected_seen:
            # The source refused a path offered (it would have made the command jump): what
            # was queued behind it cannot follow either. Stop, and replan from rest.
            x = dataclasses.replace(
                x,
                rejected_seen=rejected,
                rejections=x.rejections + 1,
                offered=x.active,
                offered_labels=x.active_labels,
                queue=(),
                phase=REJECTED,
                last_failure="rejected",
            )
        if x.phase in (RUN, BLOCKED, STOPPING):  # REJECTED holds until a plan is taken
            conflict = self.conflict_ahead(x.active, tau, obstacles)
            if x.phase == RUN and conflict:
                x = dataclasses.replace(x, phase=STOPPING, conflicts=x.conflicts + 1)
            elif (
                x.phase != RUN and not conflict and (x.active.loop or x.offered.uid != x.active.uid)
            ):
                # The way is clear and the path run leads on (a refused path's dead end, a
                # detour whose rest was dropped, is replanned instead).
                x = dataclasses.replace(x, phase=RUN, failed_seen=None)
        what_is_seen = np.concatenate([seen, np.ravel(obstacles.velocity)])
        if x.phase == BLOCKED and (
            x.failed_seen is None or not np.array_equal(what_is_seen, x.failed_seen, equal_nan=True)
        ):
            x = dataclasses.replace(x, phase=STOPPING)  # new information: try again
        if x.phase in (STOPPING, REJECTED) and sigma == 0.0:
            q_rest = np.asarray(self._q_port.Eval(context), dtype=float).copy()
            x = self._replan(x, tau, q_rest, obstacles, what_is_seen)
        state.get_mutable_abstract_state(self._state_index).set_value(x)

    def _replan(self, x, tau, q_rest, obstacles, seen) -> ReplannerState:
        """From rest: a detour to the next routine waypoint of the active path, or BLOCKED."""
        start = time.perf_counter()
        path = x.active
        labels = x.active_labels
        closed = path.gripper_closed(tau)
        opening = path.gripper_opening(tau)
        # The next waypoint of the active path that is a routine waypoint.
        K = len(labels)
        j = int(path.waypoint_index(tau)) + 1
        target = None
        for _ in range(K):
            if j >= K:
                j = 1 if path.loop else K - 1
            if labels[j] >= 0:
                target = labels[j]
                break
            j += 1
        routine = x.routine
        at_rest_opening = any(
            abs(opening - routine.path.gripper_opening(r)) < 1e-9 for r in routine.path.rest_times
        )

        def failed(why: str) -> ReplannerState:
            return dataclasses.replace(
                x,
                phase=BLOCKED,
                failures=x.failures + 1,
                failed_seen=seen,
                last_failure=why,
                last_planning_s=time.perf_counter() - start,
            )

        if target is None or not at_rest_opening:
            return failed("gripper")
        q_goal = routine.q[target]
        arrival_s = float(np.max(np.abs(q_goal - q_rest))) * self._seconds_per_rad
        why = blocked_end(self._scene, q_rest, q_goal, obstacles, arrival_s)
        if why is not None:
            return failed(why)
        detour = plan_detour(
            self._scene,
            q_start=q_rest,
            q_goal=q_goal,
            obstacles=obstacles,
            seconds_per_rad=self._seconds_per_rad,
            budget_s=self._budget,
            seed=self._seed + x.conflicts + x.failures,
        )
        if detour is None:
            return failed("search")
        last = len(routine.q) - 1
        chain = []
        drawn = {}
        if np.max(np.abs(q_rest - routine.q[target])) > 0.0:
            detour_path = self._plan_path(
                q_waypoints=detour.q_waypoints,
                gripper_closed=[bool(closed)] * len(detour.q_waypoints),
                loop=False,
            )
            chain.append((detour_path, (-1,) * (len(detour.q_waypoints) - 1) + (target,)))
            drawn["detour_uid"] = detour_path.uid
        if target not in (0, last):
            chain.append(routine.tails[target])
        chain.append((routine.path, routine.labels))
        (offered, offered_labels), *queue = chain
        # The check the run will make, on the retimed path: what passes it will not stop again
        # at once (the goal is also held against the operators' motion over the horizon).
        if offered.uid == x.active.uid or self.conflict_ahead(offered, 0.0, obstacles):
            return failed("retimed")
        planning_s = time.perf_counter() - start
        if drawn:  # the replay's polyline, outside the planning time
            samples = [
                segment_samples(a, b)
                for a, b in zip(detour.q_waypoints[:-1], detour.q_waypoints[1:], strict=True)
            ]
            drawn["detour_xyz"] = self._scene.tcp_positions(np.vstack(samples))
        return dataclasses.replace(
            x,
            phase=OFFERED,
            offered=offered,
            offered_labels=offered_labels,
            queue=tuple(queue),
            detours=x.detours + 1,
            last_planning_s=planning_s,
            **drawn,
        )

    # ------------------------------------------------------------------ outputs

    def _CalcPath(self, context: Context, output: AbstractValue) -> None:
        output.set_value(self.get_state(context).offered)

    def _CalcStop(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, 0.0 if self.get_state(context).phase == RUN else 1.0)

    def _CalcCounts(self, context: Context, output: BasicVector) -> None:
        x = self.get_state(context)
        output.SetFromVector([x.conflicts, x.detours, x.failures, x.last_planning_s, x.rejections])

    def _CalcDetourPoints(self, context: Context, output: AbstractValue) -> None:
        x = self.get_state(context)
        shown = x.detour_uid and x.detour_uid in (x.offered.uid, x.active.uid)
        output.set_value(x.detour_xyz if shown else np.zeros((0, 3)))
