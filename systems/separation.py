"""Ground-truth separation between operators and the robot, from SceneGraph distance queries."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np
from pydrake.common.value import AbstractValue, Value
from pydrake.geometry import (
    CollisionFilterDeclaration,
    GeometrySet,
    QueryObject,
    SceneGraph,
    SceneGraphInspector,
)
from pydrake.systems.framework import BasicVector, Context

from barrierless.systems.bounding import (
    bounding_segment,
    inverse_squared_lengths,
    sphere_of,
)
from barrierless.systems.leaf_system import WitnessFreeLeafSystem

# Reported when there is no operator-robot pair at all.
NO_PAIR_DISTANCE = np.inf
# Slack between a broad-phase bound and SceneGraph's distance of two apart shapes (which is
# exact to far better than this); bounds that overlap are not trusted at all (always queried).
_BOUND_SLACK_M = 1.0e-3
_WORLD_POSE = np.eye(3, 4)
# SceneGraph's broad phase (open_scene_broad_phase) is first asked for the pairs within the
# last least distance plus this much: more than the least distance grows in one control
# period (operators walk at most 2 m/s, the arm's points move at most a few centimetres), so
# one call nearly always answers; if not, the call is repeated without a limit.
_SCENE_QUERY_GROWTH_M = 0.1


class Separation(NamedTuple):
    """One separation search: the least distance, its operator slot, the exact queries made."""

    distance: float
    operator: int
    exact_queries: int


class SeparationBounds(NamedTuple):
    """A trial's separation known by bounds at every sample, exactly on demand.

    Attributes:
        lower: a lower bound at each sample (T,), m.
        upper: an upper bound at each sample (T,), m.
        exact: sample index -> the separation at it (what the log's separation would hold).
        unlogged: the least separation of the monitor's updates that no sample holds (its
            last, when the run ends between two samples), inf if none: a part of the least
            separation the monitor reports.
    """

    lower: np.ndarray
    upper: np.ndarray
    exact: Callable[[int], float]
    unlogged: float = math.inf


def geometry_pairs(
    operator_geometry_ids: Sequence[Sequence], robot_geometry_ids: Sequence
) -> list[tuple[int, object, object]]:
    """(operator slot, operator geometry, robot geometry) for every pair, in the order that
    breaks ties (operator slot, then its geometries, then the robot's)."""
    return [
        (i, operator_id, robot_id)
        for i, ids in enumerate(operator_geometry_ids)
        for operator_id in ids
        for robot_id in robot_geometry_ids
    ]


def brute_force_separation(
    query_object: QueryObject, pairs: Sequence[tuple[int, object, object]]
) -> tuple[float, int]:
    """The reference: (least signed distance, operator slot) over all pairs, one query each
    (the first pair in order wins a tie; (inf, -1) without pairs)."""
    best, best_i = NO_PAIR_DISTANCE, -1
    for i, operator_id, robot_id in pairs:
        d = query_object.ComputeSignedDistancePairClosestPoints(operator_id, robot_id).distance
        if d < best:
            best, best_i = d, i
    return best, best_i


@dataclasses.dataclass(frozen=True)
class _Layout:
    """The broad phase's bounding volumes, for the geometry of the SceneGraph they were taken
    from (immutable: cloned Contexts share it)."""

    frames: list  # the frames whose poses are read, world frame excluded
    point_frames: np.ndarray  # per bounding point, its row in the pose stack
    # (K, 4, 1) homogeneous robot centres, operator segment starts and directions (end - start,
    # a direction: 0 as its fourth coordinate), in their frames.
    points_F: np.ndarray
    pair_radii: np.ndarray  # (operator geometries, robot geometries): the sum; inf: unbounded
    inverse_length2: np.ndarray  # (M, 1, 1): 1 / squared length of each operator segment (0: point)

    def __copy__(self) -> _Layout:
        return self

    def __deepcopy__(self, memo: dict) -> _Layout:
        return self


class SeparationMonitor(WitnessFreeLeafSystem):
    """The least signed distance between any operator geometry and any robot geometry.

    Every ``update_period`` it finds the least signed distance over all (operator geometry,
    robot geometry) pairs, as ``ComputeSignedDistancePairClosestPoints`` gives it (which also
    answers collision-filtered pairs), and keeps the current and the running minimum in its
    discrete state. A distance <= 0 is contact. This is the judge of a run, not a part of the
    safety function: it sees the true geometry.

    The result is exactly that of the pair-by-pair loop (:func:`brute_force_separation`, the
    reference), found with fewer queries: a broad phase bounds each robot geometry by a sphere
    and each operator geometry by a swept sphere (see ``bounding``), giving a lower bound per
    pair; the pairs are queried exactly in increasing bound order until the next bound exceeds
    the least distance found. Ties go to the first pair in the reference's order. Pairs whose
    bounds overlap, and shapes without a bound, are always queried. Parked operator slots are
    not special: their bounds are far larger than any present operator's distance. Where
    nothing computes contact, :meth:`open_scene_broad_phase` hands the search to SceneGraph's
    own broad phase in a Context (the same results, one C++ call an update).

    The bounding volumes are taken from the SceneGraph's geometry when the simulation is
    initialized (an initialization event stores them in the Context), so geometry resized in a
    Context (``OperatorMotion.set_operators``) must be resized before ``Simulator.Initialize``,
    as that method requires anyway. (SceneGraph's geometry version does not change on
    ``ChangeShape`` in a Context, so it cannot tell.)

    .. pydrake_system::
        name: SeparationMonitor
        input_ports:
        - query_object
        output_ports:
        - separation

    ``separation``: [current least distance, least distance so far, operator index of the
    current least distance], metres.
    """

    def __init__(
        self,
        *,
        operator_geometry_ids: Sequence[Sequence],
        robot_geometry_ids: Sequence,
        update_period: float,
    ):
        """
        Args:
            operator_geometry_ids: per operator, its geometry ids.
            robot_geometry_ids: the geometry ids of the robot (arm and gripper) with a
                proximity role.
            update_period: seconds between queries.
        """
        super().__init__()
        if not update_period > 0:
            raise ValueError(f"update_period={update_period!r} must be > 0")
        self._pairs = geometry_pairs(operator_geometry_ids, robot_geometry_ids)
        self._robot_ids = list(robot_geometry_ids)
        self._operator_ids = [g for ids in operator_geometry_ids for g in ids]
        self._operator_slots = [i for i, ids in enumerate(operator_geometry_ids) for _ in ids]
        self._query_port = self.DeclareAbstractInputPort(
            "query_object", AbstractValue.Make(QueryObject())
        )
        self._state_index = self.DeclareDiscreteState(
            np.array([NO_PAIR_DISTANCE, NO_PAIR_DISTANCE, -1.0])
        )
        # Anything but a _Layout (here ()): not initialized (the bounds are then taken at each
        # search). Not None: drake >= 1.58's Value[object] refuses None.
        self._layout_index = self.DeclareAbstractState(Value[object](()))
        # 1: this Context's collision filters leave exactly the monitor's pairs unfiltered
        # (open_scene_broad_phase); SceneGraph's broad phase then answers the search.
        self._scene_phase_index = self.DeclareNumericParameter(BasicVector([0.0]))
        self._pair_of_ids = {
            key: k
            for k, (_, operator_id, robot_id) in enumerate(self._pairs)
            for key in ((operator_id, robot_id), (robot_id, operator_id))
        }
        self.DeclareInitializationUnrestrictedUpdateEvent(self._StoreBounds)
        self.DeclarePeriodicDiscreteUpdateEvent(update_period, 0.0, self._Update)
        # The state itself, copied by Drake (no Python callback).
        self.DeclareStateOutputPort("separation", self._state_index)

    @property
    def num_pairs(self) -> int:
        """How many geometry pairs the reference loop queries."""
        return len(self._pairs)

    @property
    def pairs(self) -> list[tuple[int, object, object]]:
        """(operator slot, operator geometry, robot geometry), in the reference's order."""
        return list(self._pairs)

    def current_separation(self, query_object: QueryObject, context=None) -> tuple[float, int]:
        """(least signed distance, operator index) over all pairs, for this query object, by
        :meth:`search` (see it for ``context``; the pair loop's result). The broad phase pays
        from one operator on: with the UR3 and gripper's 13 geometries, its 26 pairs cost
        385 k instructions by the search (11 pose reads, 2 exact queries) against 444 k by the
        pair loop."""
        found = self.search(query_object, context)
        return found.distance, found.operator

    def reference_separation(self, query_object: QueryObject) -> tuple[float, int]:
        """:meth:`current_separation` by the pair-by-pair loop (the reference)."""
        return brute_force_separation(query_object, self._pairs)

    def search(self, query_object: QueryObject, context=None) -> Separation:
        """The broad-phase search (class docstring), with the number of exact queries made.

        Args:
            query_object: the SceneGraph query object.
            context: this system's Context, whose bounds (taken at initialization) are used;
                None (or a Context not initialized) takes them from ``query_object``. Where
                :meth:`open_scene_broad_phase` opened it, SceneGraph's broad phase searches
                instead, from this Context's last least distance.
        """
        if not self._pairs:
            return Separation(NO_PAIR_DISTANCE, -1, 0)
        layout = ()
        if context is not None:
            if context.get_numeric_parameter(self._scene_phase_index).GetAtIndex(0):
                last = context.get_discrete_state(self._state_index).GetAtIndex(0)
                return self._scene_search(query_object, last)
            layout = context.get_abstract_state(self._layout_index).get_value()
        if not isinstance(layout, _Layout):
            layout = self._layout_of(query_object.inspector())
        pose = query_object.GetPoseInWorld
        poses = [pose(frame).GetAsMatrix34() for frame in layout.frames]
        poses.append(_WORLD_POSE)  # the world frame's row, last
        points = (np.array(poses)[layout.point_frames] @ layout.points_F)[:, :, 0]
        n, m = len(self._robot_ids), len(self._operator_ids)
        # Each robot sphere's centre against each operator segment (start, direction): the
        # arithmetic of point_segment_distances, in fewer numpy calls.
        offset = points[None, :n] - points[n : n + m, None]
        direction = points[n + m :]
        t = offset @ direction[:, :, None]
        t *= layout.inverse_length2
        np.maximum(np.minimum(t, 1.0, out=t), 0.0, out=t)
        offset -= t * direction[:, None]
        offset *= offset
        bounds = np.sqrt(np.add.reduce(offset, axis=2))
        bounds -= layout.pair_radii
        # Overlapping bounds (and NaN) as 0: always queried (below), first in the order.
        np.fmax(bounds, 0.0, out=bounds)
        bounds = bounds.ravel()
        order = bounds.argsort(kind="stable").tolist()
        bounds = bounds.tolist()
        distance = query_object.ComputeSignedDistancePairClosestPoints
        operator_ids, robot_ids = self._operator_ids, self._robot_ids
        best, best_k, queries = NO_PAIR_DISTANCE, -1, 0
        for k in order:
            bound = bounds[k]
            if bound > 0.0 and bound - _BOUND_SLACK_M > best:
                break
            row, column = divmod(k, n)
            d = distance(operator_ids[row], robot_ids[column]).distance
            queries += 1
            if d < best or (d == best and k < best_k):
                best, best_k = d, k
        operator = self._operator_slots[best_k // n] if best_k >= 0 else -1
        return Separation(best, operator, queries)

    def _scene_search(self, query_object: QueryObject, last: float) -> Separation:
        """The search by SceneGraph's broad phase, where only the monitor's pairs are
        unfiltered: every pair within ``last`` (the previous least distance) plus a growth
        allowance, or, if none of them is that close, every pair. Exact queries made: one."""
        limit = last + _SCENE_QUERY_GROWTH_M if math.isfinite(last) else math.inf
        pair_of_ids, n = self._pair_of_ids, len(self._robot_ids)
        while True:
            best, best_k = NO_PAIR_DISTANCE, -1
            for found in query_object.ComputeSignedDistancePairwiseClosestPoints(limit):
                k = pair_of_ids.get((found.id_A, found.id_B))
                if k is None:
                    continue  # a pair a shape change in the Context unfiltered: not ours
                d = found.distance
                if d < best or (d == best and k < best_k):
                    best, best_k = d, k
            # Pairs beyond the limit may be left out: only a least distance within it counts.
            if best <= limit or limit == math.inf:
                break
            limit = math.inf
        operator = self._operator_slots[best_k // n] if best_k >= 0 else -1
        return Separation(best, operator, 1)

    def open_scene_broad_phase(
        self, root_context: Context, scene_graph: SceneGraph, *, clearance: float
    ) -> bool:
        """Lets SceneGraph's own broad phase answer the search, in this Context only.

        Every geometry pair is collision-filtered in the SceneGraph's Context except the
        monitor's (operator, robot) pairs, which are opened; each update then asks SceneGraph
        for the unfiltered pairs' signed distances within a limit
        (``ComputeSignedDistancePairwiseClosestPoints``, one call, in C++) instead of the pose
        reads, bounds and exact queries of the Python broad phase. The least distance and its
        operator are the same (the same narrow phase; ties to the same pair), the number of
        exact queries reported is 1.

        Opening operator-robot pairs is only safe where nothing computes contact on them
        (MultibodyPlant throws on contact with geometry it does not own): the caller must know
        that no plant steps again in this run, and the pairs are opened only if every operator
        is now farther than ``clearance`` from the robot (a plant step due at this instant
        still sees no contact if nothing closes that gap first). Resetting the Context
        (``SetDefaultContext``) restores the filters and the Python broad phase.

        Args:
            root_context: the root Context holding this system's and the SceneGraph's.
            scene_graph: the SceneGraph whose query object the monitor reads.
            clearance: the least separation (m) that allows it.

        Returns:
            Whether the SceneGraph's broad phase is now in use.
        """
        context = self.GetMyMutableContextFromRoot(root_context)
        if not self._pairs:
            return False
        query_object = self._query_port.Eval(context)
        if not self.search(query_object, context).distance > clearance:
            return False
        inspector = query_object.inspector()
        robot = GeometrySet(self._robot_ids)
        operators = GeometrySet(self._operator_ids)
        scene_context = scene_graph.GetMyMutableContextFromRoot(root_context)
        scene_graph.collision_filter_manager(scene_context).Apply(
            CollisionFilterDeclaration()
            .ExcludeWithin(GeometrySet(inspector.GetAllGeometryIds()))
            .AllowBetween(robot, operators)
        )
        candidates = self._query_port.Eval(context).inspector().GetCollisionCandidates()
        if len(candidates) != len(self._pairs) or any(
            pair not in self._pair_of_ids for pair in candidates
        ):
            # Not exactly the monitor's pairs (a geometry without a proximity role?): filter
            # the operator-robot pairs again, which is what a plant step must not see. The
            # other pairs stay excluded until the Context is reset; nothing in the cell but
            # this monitor asks for distances or contact between them.
            scene_graph.collision_filter_manager(scene_context).Apply(
                CollisionFilterDeclaration().ExcludeBetween(robot, operators)
            )
            return False
        context.get_mutable_numeric_parameter(self._scene_phase_index).SetAtIndex(0, 1.0)
        return True

    def _layout_of(self, inspector: SceneGraphInspector) -> _Layout:
        world = inspector.world_frame_id()
        frames: list = []

        def frame_row(geometry_id) -> int:
            frame = inspector.GetFrameId(geometry_id)
            if frame == world:
                return -1
            if frame not in frames:
                frames.append(frame)
            return frames.index(frame)

        rows, centres, robot_radii = [], [], []
        for geometry_id in self._robot_ids:
            rows.append(frame_row(geometry_id))
            segment = bounding_segment(
                inspector.GetShape(geometry_id), inspector.GetPoseInFrame(geometry_id)
            )
            centre, radius = (np.zeros(3), np.inf) if segment is None else sphere_of(segment)
            centres.append(centre)
            robot_radii.append(radius)
        operator_rows, starts, ends, operator_radii = [], [], [], []
        for geometry_id in self._operator_ids:
            operator_rows.append(frame_row(geometry_id))
            segment = bounding_segment(
                inspector.GetShape(geometry_id), inspector.GetPoseInFrame(geometry_id)
            )
            a, b, radius = (np.zeros(3), np.zeros(3), np.inf) if segment is None else segment
            starts.append(a)
            ends.append(b)
            operator_radii.append(radius)
        world_row = len(frames)
        point_frames = np.array(rows + operator_rows + operator_rows, dtype=int)
        point_frames[point_frames < 0] = world_row
        directions = (np.array(ends) - np.array(starts)).reshape(-1, 3)
        homogeneous = np.array([1.0] * (len(centres) + len(starts)) + [0.0] * len(starts))
        return _Layout(
            frames=frames,
            point_frames=point_frames,
            points_F=np.column_stack(
                [
                    np.concatenate(
                        [np.array(centres + starts, dtype=float).reshape(-1, 3), directions]
                    ),
                    homogeneous,
                ]
            )[:, :, None],
            pair_radii=np.add.outer(operator_radii, robot_radii),
            inverse_length2=inverse_squared_lengths(directions)[:, None, None],
        )

    def _StoreBounds(self, context, state):
        if not self._pairs:
            return
        inspector = self._query_port.Eval(context).inspector()
        state.get_mutable_abstract_state(self._layout_index).set_value(self._layout_of(inspector))

    def _Update(self, context, discrete_state):
        query_object = self._query_port.Eval(context)
        current, index = self.current_separation(query_object, context)
        old_min = context.get_discrete_state(self._state_index).GetAtIndex(1)
        discrete_state.set_value(
            self._state_index, np.array([current, min(old_min, current), index], dtype=float)
        )
