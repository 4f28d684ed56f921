"""Separation after the run: a logged trial's least operator-robot distance, exact where its
verdict needs it.

The cell's SeparationMonitor asks SceneGraph for the least operator-robot distance at every
control step; in a verification trial that, with the pose update it triggers, is 43-44 % of the
trial (``benchmarks/judge_share.py``). A verdict needs the exact distance at far fewer samples
(``judgement.settle_separation``): where the bounds below leave open which side of S_p(t) a
moving sample lies, and where a least value (separation, separation while moving, margin to
S_p) may lie. :class:`TrialJudge` gives, for a trial logged with the station's
``plant.positions`` and the true operator states,

- bounds at every sample at once: from the bodies' poses (``batched_kinematics``: numpy
  forward kinematics of the whole log) and, per geometry, a swept sphere around it and one
  inside it (``bounding``): the distance of two shapes lies between those of their outer and
  their inner swept spheres; for the pairs that may be a sample's closest, witness points
  (``bounding.witness_bounds``) tighten both;
- the exact distance of any sample: the logged positions and operator states set in a Context
  of the judge's own geometry (``station.make_judge_geometry``: the same plant parsed from the
  same model, the same operator shapes), where SceneGraph answers the same query at the same
  poses as in the run, so the value is the one the monitor computed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from pydrake.geometry import CollisionFilterDeclaration, GeometrySet
from pydrake.systems.framework import Diagram

from barrierless.diagrams.station import (
    PLANT_POSITIONS,
    make_judge_geometry,
    operator_paths,
    operator_shapes,
    robot_collision_geometries,
)
from barrierless.scenario import Scenario
from barrierless.systems.batched_kinematics import BodyKinematics
from barrierless.systems.bounding import (
    bounding_segment,
    inner_segment,
    segment_distances,
    shape_kind,
    witness_bounds,
)
from barrierless.systems.operators import STATE_SIZE, frame_height
from barrierless.systems.separation import SeparationBounds

# Widening of both bounds, so that a bound never excludes SceneGraph's value: it covers the
# numpy forward kinematics' rounding and SceneGraph's own error (its distance to a cylinder
# comes from an iterative solve, up to 1.6e-5 m off the true one in tests/test_trial_judge.py).
BOUND_SLACK_M = 1.0e-3


def _matmul(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A @ B for stacks of 3 x k matrices A (..., 3, 3) and B (..., 3, k), as three
    multiply-adds of whole arrays: numpy's matmul hands each small product to BLAS, whose
    per-call overhead cost the judge a third of its instructions (einsum's loops cost more)."""
    return (
        A[..., :, 0, None] * B[..., None, 0, :]
        + A[..., :, 1, None] * B[..., None, 1, :]
        + A[..., :, 2, None] * B[..., None, 2, :]
    )


def _rotate(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R @ v for stacks of 3 x 3 matrices (..., 3, 3) and 3-vectors (..., 3) (as
    :func:`_matmul`)."""
    return (
        R[..., :, 0] * v[..., None, 0]
        + R[..., :, 1] * v[..., None, 1]
        + R[..., :, 2] * v[..., None, 2]
    )


def _segments_of(inspector, geometry_id):
    """(outer, inner) swept spheres of a geometry in its frame, or None if it has no bounds."""
    shape, X_FG = inspector.GetShape(geometry_id), inspector.GetPoseInFrame(geometry_id)
    outer, inner = bounding_segment(shape, X_FG), inner_segment(shape, X_FG)
    return None if outer is None or inner is None else (outer, inner)


class _RobotRadii(NamedTuple):
    """Per robot geometry: its bounding and inner swept spheres' radii, and the radius of the
    sphere about its bounding segment's middle that holds the bounding swept sphere."""

    outer: np.ndarray
    inner: np.ndarray
    sphere: np.ndarray


class _VerticalGeometry(NamedTuple):
    """The operators' geometries as vertical swept spheres in their slots' frames: per
    geometry its slot, horizontal offset (M, 2), and the bounding and inner swept spheres'
    z ranges and radii (M,)."""

    slots: np.ndarray
    offset: np.ndarray
    outer_z0: np.ndarray
    outer_z1: np.ndarray
    outer_radius: np.ndarray
    inner_z0: np.ndarray
    inner_z1: np.ndarray
    inner_radius: np.ndarray
    # The shapes themselves (bounding.shape_kind), centred at (offset, centre_z), axes the
    # world's: None unless every one has a kind and stands upright in its frame.
    shapes: tuple | None = None


class _Shapes(NamedTuple):
    """Per geometry: kind and dims (``bounding.shape_kind``) and pose in its frame."""

    kind: np.ndarray  # (K,)
    dims: np.ndarray  # (K, 3)
    R: np.ndarray  # (K, 3, 3)
    p: np.ndarray  # (K, 3)


def _shapes_of(inspector, geometry_ids: Sequence) -> _Shapes | None:
    """The geometries' kinds, dims and poses in their frames, or None if one has no kind."""
    kinds, dims, R, p = [], [], [], []
    for geometry_id in geometry_ids:
        found = shape_kind(inspector.GetShape(geometry_id))
        if found is None:
            return None
        X_FG = inspector.GetPoseInFrame(geometry_id)
        kinds.append(found[0])
        dims.append(found[1])
        R.append(X_FG.rotation().matrix())
        p.append(X_FG.translation())
    return _Shapes(np.array(kinds), np.array(dims), np.array(R), np.array(p))


def _vertical_geometry(inspector, slot_geometries: Sequence) -> _VerticalGeometry | None:
    """The operators' swept spheres, or None if one has none or is not vertical."""
    rows = []
    for slot, geometry_id in slot_geometries:
        segments = _segments_of(inspector, geometry_id)
        if segments is None:
            return None
        (a, b, r), (c, d, s) = segments
        if not (a[:2] == b[:2]).all() or not (c[:2] == a[:2]).all() or not (d[:2] == a[:2]).all():
            return None
        rows.append(
            (slot, a[:2], min(a[2], b[2]), max(a[2], b[2]), r, min(c[2], d[2]), max(c[2], d[2]), s)
        )
    columns = list(zip(*rows, strict=True))
    shapes = _shapes_of(inspector, [g for _, g in slot_geometries])
    upright = shapes is not None and np.allclose(shapes.R, np.eye(3), rtol=0.0, atol=0.0)
    return _VerticalGeometry(
        slots=np.array(columns[0], dtype=int),
        offset=np.array(columns[1], dtype=float).reshape(-1, 2),
        **{
            name: np.array(values, dtype=float)
            for name, values in zip(_VerticalGeometry._fields[2:8], columns[2:], strict=True)
        },
        shapes=shapes if upright else None,
    )


class TrialJudge:
    """The separation of logged trials of one cell, after each run (module docstring).

    One judge serves trial after trial of cells built from the same scenario with the same
    number of operator slots: :meth:`bounds` and :meth:`exact` read a trial's log.
    """

    def __init__(self, scenario: Scenario, *, num_slots: int):
        self.scenario = scenario
        self.num_slots = int(num_slots)
        self.diagram: Diagram = make_judge_geometry(scenario, max_operators=self.num_slots)
        self.plant = self.diagram.GetSubsystemByName("plant")
        self.scene_graph = self.diagram.GetSubsystemByName("scene_graph")
        self.operators = self.diagram.GetSubsystemByName("operators")
        self.context = self.diagram.CreateDefaultContext()
        plant = self.plant
        self._robot_ids = robot_collision_geometries(plant)
        self.kinematics = BodyKinematics(plant)
        inspector = self.scene_graph.model_inspector()
        segments = [_segments_of(inspector, g) for g in self._robot_ids]
        self._bounded = all(s is not None for s in segments)
        self._operator_bounded = False
        if self._bounded:
            self._robot_bodies = [
                int(plant.GetBodyFromFrameId(inspector.GetFrameId(g)).index())
                for g in self._robot_ids
            ]
            outer, inner = [s[0] for s in segments], [s[1] for s in segments]
            self._robot_points_B = np.stack(
                [
                    np.column_stack([a, b, c, d, (a + b) / 2, (c + d) / 2])
                    for (a, b, _), (c, d, _) in zip(outer, inner, strict=True)
                ]
            )  # (G, 3, 6)
            self._robot_radii = _RobotRadii(
                outer=np.array([r for _, _, r in outer]),
                inner=np.array([r for _, _, r in inner]),
                sphere=np.array([np.linalg.norm(b - a) / 2 + r for a, b, r in outer]),
            )
            self._robot_shapes = _shapes_of(inspector, self._robot_ids)
        self._positions_port = self.diagram.GetInputPort(PLANT_POSITIONS)
        self._positions = self._positions_port.FixValue(
            self.context, np.zeros(plant.num_positions())
        )
        self._query_port = self.diagram.GetOutputPort("query_object")
        self._operator_context = self.operators.GetMyMutableContextFromRoot(self.context)
        self._shapes_key = None

    def set_trial(self, scenario: Scenario) -> None:
        """Gives the judge's geometry the operators of a trial (``scenario.operators``), as
        ``CellDiagram.set_trial`` gives them to the cell."""
        key = tuple((op.height, op.body_radius, op.head_radius) for op in scenario.operators)
        if key == self._shapes_key:
            return
        self.diagram.SetDefaultContext(self.context)
        if scenario.operators:
            self.operators.set_operators(
                self.context,
                shapes=operator_shapes(scenario),
                paths=operator_paths(scenario.operators),
            )
        # Only the operator-robot pairs unfiltered: SceneGraph's broad phase then answers for
        # them alone (nothing steps this plant, so no contact force can meet them).
        scene_context = self.scene_graph.GetMyMutableContextFromRoot(self.context)
        inspector = self._query_port.Eval(self.context).inspector()
        self._operator_ids = list(self.operators.geometry_ids)
        robot, operators = GeometrySet(self._robot_ids), GeometrySet(self._operator_ids)
        self.scene_graph.collision_filter_manager(scene_context).Apply(
            CollisionFilterDeclaration()
            .ExcludeWithin(GeometrySet(inspector.GetAllGeometryIds()))
            .AllowBetween(robot, operators)
        )
        pairs = {(a, b) for a in self._robot_ids for b in self._operator_ids}
        candidates = self._query_port.Eval(self.context).inspector().GetCollisionCandidates()
        self._scene_phase = len(candidates) == len(pairs) and all(
            (a, b) in pairs or (b, a) in pairs for a, b in candidates
        )
        if self._bounded:
            self._operator_geometry = _vertical_geometry(
                inspector,
                [
                    (slot, g)
                    for slot in range(self.num_slots)
                    for g in self.operators.operator_geometry_ids(slot)
                ],
            )
            self._operator_bounded = self._operator_geometry is not None
        self._shapes_key = key

    def bounds(self, positions: np.ndarray, operator_states: np.ndarray) -> tuple:
        """(lower, upper) bounds (T,) on the least separation at each sample.

        Per (robot geometry, operator geometry) pair, the distance lies between that of their
        bounding swept spheres and that of their inner ones (``bounding``). Those segment
        distances are computed only for the pairs that may be the closest: a coarse pass
        bounds every pair by spheres (around each robot geometry's bounding swept sphere, and
        inside its inner one, against the operators' vertical swept spheres), and a pair whose
        coarse lower bound exceeds the sample's least coarse upper bound cannot hold the least
        distance (about 6 % of the pairs remain on the default cell).

        Args:
            positions: plant positions (T, num_positions), the station's ``plant.positions``.
            operator_states: true operator states (T, slots, 4) (OperatorMotion's state).
        """
        T = len(positions)
        if not (self._bounded and self._operator_bounded) or T == 0:
            return np.full(T, -np.inf), np.full(T, np.inf)
        rotations, translations = self.kinematics.rotations_translations(positions)
        # Time last (see BodyKinematics.rotations_translations): R (G, 3, 3, T), p (G, 3, T).
        R_WB = np.stack([rotations[b] for b in self._robot_bodies])
        p_WB = np.stack([translations[b] for b in self._robot_bodies])
        # The middles of the robot's swept spheres (G, 3, 2, T): outer, inner.
        points = self._robot_points_B[:, None, :, 4:, None]  # (G, 1, 3, 2, 1)
        middles = (R_WB[:, :, :, None, :] * points).sum(axis=2) + p_WB[:, :, None, :]
        states = np.asarray(operator_states, dtype=float).reshape(T, -1, STATE_SIZE)
        op = self._operator_geometry
        # Each operator geometry's vertical axis: x, y (M, T).
        x = states[:, :, 0].T[op.slots] + op.offset[:, 0, None]
        y = states[:, :, 1].T[op.slots] + op.offset[:, 1, None]
        # Its frame's z (M, T): 0.0 exactly while standing, lower while crouching (the rule
        # OperatorMotion poses it by).
        heights = np.array(
            [shape.height for shape in self.operators.trial(self._operator_context).shapes]
        )
        z_frame = frame_height(states[:, :, 2].T[op.slots], heights[op.slots, None])

        def coarse(point, z0, z1):
            # (G, M, T) distances from robot points (G, 3, T) to the operators' vertical
            # segments.
            dx = point[:, None, 0, :] - x[None]
            dy = point[:, None, 1, :] - y[None]
            z = point[:, None, 2, :]
            top, bottom = (z1[:, None] + z_frame)[None], (z0[:, None] + z_frame)[None]
            dz = z - np.maximum(np.minimum(z, top), bottom)
            return np.sqrt(dx * dx + dy * dy + dz * dz)

        robot = self._robot_radii
        coarse_lower = coarse(middles[:, :, 0], op.outer_z0, op.outer_z1)
        coarse_lower -= (robot.sphere[:, None] + op.outer_radius[None, :])[:, :, None]
        coarse_upper = coarse(middles[:, :, 1], op.inner_z0, op.inner_z1)
        coarse_upper -= (robot.inner[:, None] + op.inner_radius[None, :])[:, :, None]
        upper = coarse_upper.min(axis=(0, 1))
        lower = coarse_lower.min(axis=(0, 1))
        # The pairs that may hold the least distance, in sample order. A pair's two bounds can
        # be equal (a sphere's, or a capsule's against a capsule) and differ only by rounding:
        # the comparisons carry the slack, or the closest pair could be dropped.
        t, g, m = np.nonzero((coarse_lower <= upper + BOUND_SLACK_M).transpose(2, 0, 1))
        # Their segments' ends (K, 3, 4): outer start, end, inner start, end.
        pair_body = g * T + t  # rows of the (G * T, ...) stacks
        R_tg = np.moveaxis(R_WB, -1, 1).reshape(-1, 3, 3)[pair_body]
        p_tg = np.moveaxis(p_WB, -1, 1).reshape(-1, 3)[pair_body]
        w = _matmul(R_tg, self._robot_points_B[g, :, :4]) + p_tg[..., None]
        base = np.stack([x[m, t], y[m, t], z_frame[m, t]], axis=1)

        def fine(i, z0, z1, parameters=False):
            start, end = base.copy(), base.copy()
            start[:, 2], end[:, 2] = z0[m] + base[:, 2], z1[m] + base[:, 2]
            found = segment_distances(w[:, :, i], w[:, :, i + 1], start, end, parameters=parameters)
            return (found, start, end) if parameters else found

        (outer, _, along), start, end = fine(0, op.outer_z0, op.outer_z1, parameters=True)
        fine_lower = outer - robot.outer[g] - op.outer_radius[m]
        fine_upper = fine(2, op.inner_z0, op.inner_z1) - robot.inner[g] - op.inner_radius[m]
        if not len(t):
            return lower - BOUND_SLACK_M, upper + BOUND_SLACK_M

        def least_per_sample(values, t):
            first = np.flatnonzero(np.diff(t, prepend=-1))
            return t[first], np.minimum.reduceat(values, first)

        samples, least_upper = least_per_sample(fine_upper, t)
        upper[samples] = np.minimum(upper[samples], least_upper)
        if self._robot_shapes is not None and op.shapes is not None:
            # Witness points tighten the pairs that may still be a sample's closest (a pair
            # whose lower bound exceeds the sample's upper bound cannot).
            keep = np.flatnonzero(fine_lower <= upper[t] + BOUND_SLACK_M)
            t, g, m = t[keep], g[keep], m[keep]
            fine_lower, fine_upper = fine_lower[keep], fine_upper[keep]
            R_tg, p_tg = R_tg[keep], p_tg[keep]
            # The operator's axis point nearest the robot geometry's axis.
            near = (start + along[:, None] * (end - start))[keep]
            R_WG = _matmul(R_tg, self._robot_shapes.R[g])
            p_WG = _rotate(R_tg, self._robot_shapes.p[g]) + p_tg
            centre = base[keep]
            centre[:, 2] += op.shapes.p[m, 2]
            witness_lower, witness_upper = witness_bounds(
                (self._robot_shapes.kind[g], self._robot_shapes.dims[g], R_WG, p_WG),
                (op.shapes.kind[m], op.shapes.dims[m], centre),
                near,
            )
            np.maximum(fine_lower, witness_lower, out=fine_lower)
            np.minimum(fine_upper, witness_upper, out=fine_upper)
            samples, least_upper = least_per_sample(fine_upper, t)
            upper[samples] = np.minimum(upper[samples], least_upper)
        samples, least_lower = least_per_sample(fine_lower, t)
        lower[samples] = np.maximum(lower[samples], least_lower)
        return lower - BOUND_SLACK_M, upper + BOUND_SLACK_M

    def exact(
        self, positions: np.ndarray, operator_states: np.ndarray, upper: float = math.inf
    ) -> float:
        """The least separation of one sample, as SceneGraph computes it.

        Args:
            positions: the sample's plant positions (num_positions,).
            operator_states: its true operator states (slots * 4,).
            upper: a bound the least distance does not exceed (pairs farther than it may be
                left out of the search).
        """
        self._positions.GetMutableData().get_mutable_value().SetFromVector(
            np.asarray(positions, float)
        )
        self._operator_context.SetDiscreteState(np.asarray(operator_states, float).ravel())
        query = self._query_port.Eval(self.context)
        best = math.inf
        if self._scene_phase:
            limit = upper if math.isfinite(upper) else math.inf
            while True:
                for found in query.ComputeSignedDistancePairwiseClosestPoints(limit):
                    best = min(best, found.distance)
                if best <= limit or limit == math.inf:
                    return best
                limit = math.inf
        distance = query.ComputeSignedDistancePairClosestPoints
        for operator_id in self._operator_ids:
            for robot_id in self._robot_ids:
                best = min(best, distance(operator_id, robot_id).distance)
        return best

    def separation_bounds(self, log) -> SeparationBounds:
        """Bounds on a logged trial's separation, and its exact value on demand, paired as the
        cell's SeparationMonitor paired them.

        The log must be sampled at the control period (as the engine logs its trials); a
        logger publishes before the updates of its instant. So sample k >= 1 holds the
        monitor's update at t_(k-1), which saw the arm as the trajectory source's unrestricted
        update at t_(k-1) had just commanded it (as logged at sample k) and the operators
        before their own discrete update at t_(k-1) (as logged at sample k - 1); sample 0,
        logged before the first update, holds inf. When the run ends between two samples, the
        monitor's last update is in no sample, only in its least separation (``unlogged``).
        The exact values here follow the same pairing, so they equal the monitor's bit for bit
        (tests/test_trial_judge.py). That holds for the kinematic arm, whose geometry is posed
        from the command; the dynamic arm's plant moves between the control instants, and its
        cells keep the monitor.

        Args:
            log: a SimulationLog with ``plant_positions``, ``final_plant_positions`` and
                ``operator_states``; its ``scenario`` holds the trial's operators.

        Raises:
            ValueError: the log lacks those signals or is not sampled at the control period.
        """
        if log.plant_positions is None or log.operator_states is None:
            raise ValueError(
                "TrialJudge: the log holds no plant_positions or operator_states (build the "
                "cell logging them: judgement.JUDGED_AFTER_SIGNALS)"
            )
        period = log.scenario.rates.control_period
        times = np.asarray(log.times, dtype=float)
        if len(times) > 1 and not np.allclose(np.diff(times), period, rtol=0.0, atol=1e-9):
            raise ValueError(
                f"TrialJudge: the log is sampled every {np.diff(times).min():.6g} s, not at the "
                f"control period ({period:g} s): set rates.log_period to it "
                "(engine.logged_at_control_period)"
            )
        self.set_trial(log.scenario)
        positions = np.asarray(log.plant_positions, dtype=float)
        states = np.asarray(log.operator_states, dtype=float)
        T = len(positions)
        lower, upper = np.full(T, np.inf), np.full(T, np.inf)
        if T > 1:
            lower[1:], upper[1:] = self.bounds(positions[1:], states[:-1])

        # Samples at which the arm and the operators stand as at another: the same distance.
        known: dict[bytes, float] = {}

        def exact(k: int) -> float:
            if k == 0:
                return math.inf
            key = positions[k].tobytes() + states[k - 1].tobytes()
            if key not in known:
                known[key] = self.exact(positions[k], states[k - 1], upper=upper[k])
            return known[key]

        # The update at the last sample's instant ran if the run went on past it: its value is
        # in no sample (the arm as it ended, the operators as last logged).
        unlogged = math.inf
        if T and times[-1] < log.simulated_s:
            unlogged = self.exact(log.final_plant_positions, states[-1])
        return SeparationBounds(lower=lower, upper=upper, exact=exact, unlogged=unlogged)
