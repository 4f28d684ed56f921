"""Separation after the run: a logged trial's least operator-robot distance, exact where its
verdict needs it.

The cell's SeparationMonitor asks SceneGraph for the least operator-robot distance at every
control step; in a verification trial that, with the pose update it triggers, is 43-44 % of the
trial (``benchmarks/judge_share.py``). A verdict needs the exact distance at far fewer samples
(``judgement.settle_separation``): where the bounds below leave open which side of S_p(t) a
moving sample lies, and where a least value (separation, separation while moving, margin to
S_p) may lie. :class:`TrialJudge` gives, for a trial logged with the station's
``plant.positions`` and the true operator states,

- bounds at every sample at once: from the bodies' poses (:class:`BodyKinematics`, numpy
  forward kinematics of the whole log) and, per geometry, a swept sphere around it and one
  inside it (``bounding``): the distance of two shapes lies between those of their outer and
  their inner swept spheres;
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
from pydrake.multibody.tree import BodyIndex, JointIndex
from pydrake.systems.framework import Diagram

from barrierless.diagrams.station import (
    PLANT_POSITIONS,
    make_judge_geometry,
    operator_paths,
    operator_shapes,
)
from barrierless.models import GRIPPER_MODEL_NAME, UR3_MODEL_NAME
from barrierless.scenario import Scenario
from barrierless.systems.bounding import bounding_segment, inner_segment, segment_distances
from barrierless.systems.operators import STATE_SIZE
from barrierless.systems.separation import SeparationBounds

# Widening of both bounds: covers the numpy forward kinematics' and SceneGraph's rounding (far
# below this) so that a bound never excludes the exact value.
BOUND_SLACK_M = 1.0e-3
# How far numpy's forward kinematics may lie from the plant's (checked when built), m.
_KINEMATICS_TOLERANCE_M = 1.0e-9
_JOINT_TYPES = ("revolute", "prismatic", "weld")


def _homogeneous(X) -> np.ndarray:
    return np.asarray(X.GetAsMatrix4())


class BodyKinematics:
    """World poses of a plant's bodies for many joint positions at once (numpy).

    Built from the plant's joints (revolute, prismatic and weld; any other joint type raises
    ValueError), checked against the plant's own forward kinematics at random positions.
    """

    def __init__(self, plant, *, seed: int = 0):
        joints = [plant.get_joint(JointIndex(i)) for i in range(plant.num_joints())]
        unsupported = sorted({j.type_name() for j in joints} - set(_JOINT_TYPES))
        if unsupported:
            raise ValueError(
                f"BodyKinematics: joint types {unsupported} are not supported (only "
                f"{', '.join(_JOINT_TYPES)})"
            )
        self.num_positions = plant.num_positions()
        world = plant.world_body().index()
        resolved, steps = {world}, []
        pending = list(joints)
        while pending:
            ready = [j for j in pending if j.parent_body().index() in resolved]
            if not ready:
                names = [j.child_body().name() for j in pending]
                raise ValueError(f"BodyKinematics: bodies {names} hang from no joint chain")
            for joint in ready:
                X_FM = np.eye(4)
                axis = np.zeros(3)
                if joint.type_name() == "weld":
                    X_FM = _homogeneous(joint.X_FM())
                elif joint.type_name() == "revolute":
                    axis = np.asarray(joint.revolute_axis(), dtype=float)
                else:
                    axis = np.asarray(joint.translation_axis(), dtype=float)
                X_PF = _homogeneous(joint.frame_on_parent().GetFixedPoseInBodyFrame())
                X_CM = _homogeneous(joint.frame_on_child().GetFixedPoseInBodyFrame())
                steps.append(
                    (
                        int(joint.parent_body().index()),
                        int(joint.child_body().index()),
                        joint.type_name(),
                        int(joint.position_start()) if joint.num_positions() else -1,
                        X_PF @ X_FM,
                        axis,
                        np.linalg.inv(X_CM),
                    )
                )
                resolved.add(joint.child_body().index())
                pending.remove(joint)
        self._steps = steps
        self._world = int(world)
        self._check(plant, seed)

    def poses(self, positions: np.ndarray) -> dict[int, np.ndarray]:
        """Body index -> X_WB (T, 4, 4) for plant positions (T, num_positions)."""
        q = np.asarray(positions, dtype=float).reshape(-1, self.num_positions)
        T = len(q)
        poses = {self._world: np.broadcast_to(np.eye(4), (T, 4, 4))}
        for parent, child, kind, start, X_PM0, axis, X_MC in self._steps:
            X = poses[parent] @ X_PM0
            if kind == "revolute":
                c, s = np.cos(q[:, start]), np.sin(q[:, start])
                k = np.array(
                    [[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]]
                )
                R = np.zeros((T, 4, 4))
                R[:, :3, :3] = (
                    c[:, None, None] * np.eye(3)
                    + s[:, None, None] * k
                    + (1.0 - c)[:, None, None] * np.outer(axis, axis)
                )
                R[:, 3, 3] = 1.0
                X = X @ R
            elif kind == "prismatic":
                shift = np.broadcast_to(np.eye(4), (T, 4, 4)).copy()
                shift[:, :3, 3] = q[:, start, None] * axis
                X = X @ shift
            poses[child] = X @ X_MC
        return poses

    def _check(self, plant, seed: int) -> None:
        rng = np.random.default_rng(seed)
        lower = np.nan_to_num(plant.GetPositionLowerLimits(), neginf=-np.pi)
        upper = np.nan_to_num(plant.GetPositionUpperLimits(), posinf=np.pi)
        q = rng.uniform(lower, upper, size=(4, self.num_positions))
        mine = self.poses(q)
        context = plant.CreateDefaultContext()
        for row, positions in enumerate(q):
            plant.SetPositions(context, positions)
            for index, X in mine.items():
                body = plant.get_body(BodyIndex(index))
                X_WB = _homogeneous(plant.EvalBodyPoseInWorld(context, body))
                error = np.abs(X[row] - X_WB).max()
                if not error < _KINEMATICS_TOLERANCE_M:
                    raise RuntimeError(
                        f"BodyKinematics: body {body.name()} is {error:.3g} "
                        "off the plant's forward kinematics"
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
    return _VerticalGeometry(
        slots=np.array(columns[0], dtype=int),
        offset=np.array(columns[1], dtype=float).reshape(-1, 2),
        **{
            name: np.array(values, dtype=float)
            for name, values in zip(_VerticalGeometry._fields[2:], columns[2:], strict=True)
        },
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
        self._robot_ids = [
            geometry_id
            for name in (UR3_MODEL_NAME, GRIPPER_MODEL_NAME)
            for body_index in plant.GetBodyIndices(plant.GetModelInstanceByName(name))
            for geometry_id in plant.GetCollisionGeometriesForBody(plant.get_body(body_index))
        ]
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
        self._positions_port = self.diagram.GetInputPort(PLANT_POSITIONS)
        self._positions = self._positions_port.FixValue(
            self.context, np.zeros(plant.num_positions())
        )
        self._query_port = self.diagram.GetOutputPort("query_object")
        self._operator_context = self.operators.GetMyMutableContextFromRoot(self.context)
        self._shapes_key = None

    @property
    def robot_geometry_ids(self) -> list:
        """The robot's geometries whose distance to the operators is judged (arm, gripper)."""
        return list(self._robot_ids)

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
        distance (about 10 % of the pairs remain).

        Args:
            positions: plant positions (T, num_positions), the station's ``plant.positions``.
            operator_states: true operator states (T, slots, 4) (OperatorMotion's state).
        """
        T = len(positions)
        if not (self._bounded and self._operator_bounded) or T == 0:
            return np.full(T, -np.inf), np.full(T, np.inf)
        poses = self.kinematics.poses(positions)
        X_WB = np.stack([poses[b] for b in self._robot_bodies], axis=1)  # (T, G, 4, 4)
        # The robot's points (T, G, 3, 6): outer start, end, inner start, end, their middles.
        W = X_WB[..., :3, :3] @ self._robot_points_B + X_WB[..., :3, 3:4]
        states = np.asarray(operator_states, dtype=float).reshape(T, -1, STATE_SIZE)
        op = self._operator_geometry
        x = states[:, op.slots, 0] + op.offset[:, 0]  # (T, M): each vertical axis' x, y
        y = states[:, op.slots, 1] + op.offset[:, 1]

        def coarse(point, z0, z1):
            # (T, G, M) distances from robot points to the operators' vertical segments.
            dx = point[:, :, 0, None] - x[:, None, :]
            dy = point[:, :, 1, None] - y[:, None, :]
            z = point[:, :, 2, None]
            dz = z - np.maximum(np.minimum(z, z1), z0)
            return np.sqrt(dx * dx + dy * dy + dz * dz)

        robot = self._robot_radii
        coarse_lower = coarse(W[..., 4], op.outer_z0, op.outer_z1)
        coarse_lower -= robot.sphere[:, None] + op.outer_radius
        coarse_upper = coarse(W[..., 5], op.inner_z0, op.inner_z1)
        coarse_upper -= robot.inner[:, None] + op.inner_radius
        upper = coarse_upper.reshape(T, -1).min(axis=1)
        lower = coarse_lower.reshape(T, -1).min(axis=1)
        # The pairs that may hold the least distance, in sample order.
        pairs = np.flatnonzero(coarse_lower <= upper[:, None, None])
        t, rest = np.divmod(pairs, coarse_lower.shape[1] * coarse_lower.shape[2])
        g, m = np.divmod(rest, coarse_lower.shape[2])
        w = W[t, g]  # (K, 3, 6)
        base = np.stack([x[t, m], y[t, m], np.zeros(len(t))], axis=1)

        def fine(i, z0, z1):
            start, end = base.copy(), base.copy()
            start[:, 2], end[:, 2] = z0[m], z1[m]
            return segment_distances(w[:, :, i], w[:, :, i + 1], start, end)

        fine_lower = fine(0, op.outer_z0, op.outer_z1) - robot.outer[g] - op.outer_radius[m]
        fine_upper = fine(2, op.inner_z0, op.inner_z1) - robot.inner[g] - op.inner_radius[m]
        if len(t):
            first = np.flatnonzero(np.diff(t, prepend=-1))
            samples = t[first]
            lower[samples] = np.maximum(lower[samples], np.minimum.reduceat(fine_lower, first))
            upper[samples] = np.minimum(upper[samples], np.minimum.reduceat(fine_upper, first))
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
            ValueError: the log is not sampled at the control period.
        """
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
