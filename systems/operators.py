"""Kinematic operators walking through the cell, registered as SceneGraph geometry."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    CollisionFilterDeclaration,
    Cylinder,
    FramePoseVector,
    GeometryFrame,
    GeometryInstance,
    GeometrySet,
    PerceptionProperties,
    ProximityProperties,
    RenderLabel,
    Rgba,
    SceneGraph,
    Sphere,
)
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

# Values per operator in the `operator_states` vector: x, y (head centre, world frame),
# height (top of head above the floor) and present (1 = seen / in the cell, 0 = empty slot).
STATE_SIZE = 4
# Render labels of operator i (for label images): FIRST_OPERATOR_LABEL + i.
FIRST_OPERATOR_LABEL = 100


@dataclasses.dataclass(frozen=True)
class WalkingPath:
    """A piecewise-linear walk with pauses, as times and positions of its knots.

    Attributes:
        times: knot times, s, non-decreasing.
        xy: knot positions (len(times), 2), metres.
    """

    times: np.ndarray
    xy: np.ndarray

    @staticmethod
    def from_waypoints(
        *,
        xy: Sequence[Sequence[float]],
        speeds: Sequence[float],
        pauses: Sequence[float],
        start_time: float,
    ) -> WalkingPath:
        """Builds the knots: stand at xy[0] until start_time, pause at each waypoint, walk at
        speeds[i] from waypoint i to i + 1.

        Raises:
            ValueError: lengths differ, or a speed on a used segment is not > 0.
        """
        points = np.asarray(xy, dtype=float).reshape(-1, 2)
        if not (len(points) == len(speeds) == len(pauses)) or len(points) == 0:
            raise ValueError(
                f"xy, speeds and pauses must have the same, non-zero length; got "
                f"{len(points)}, {len(speeds)}, {len(pauses)}"
            )
        times = [0.0, float(start_time)]
        knots = [points[0], points[0]]
        t = float(start_time)
        for i in range(len(points)):
            if pauses[i] > 0:
                t += float(pauses[i])
                times.append(t)
                knots.append(points[i])
            if i + 1 < len(points):
                if not speeds[i] > 0:
                    raise ValueError(f"speeds[{i}]={speeds[i]!r} must be > 0")
                t += float(np.linalg.norm(points[i + 1] - points[i])) / float(speeds[i])
                times.append(t)
                knots.append(points[i + 1])
        return WalkingPath(times=np.asarray(times), xy=np.asarray(knots))

    def position(self, t: float) -> np.ndarray:
        """Position at time t (held at the ends)."""
        return np.array([np.interp(t, self.times, self.xy[:, k]) for k in range(2)])

    def velocity(self, t: float) -> np.ndarray:
        """Velocity at time t (zero while standing)."""
        i = int(np.searchsorted(self.times, t, side="right"))
        if i <= 0 or i >= len(self.times):
            return np.zeros(2)
        dt = self.times[i] - self.times[i - 1]
        if dt <= 0:
            return np.zeros(2)
        return (self.xy[i] - self.xy[i - 1]) / dt


@dataclasses.dataclass(frozen=True)
class OperatorShape:
    """The geometry of one operator."""

    name: str
    height: float
    body_radius: float
    head_radius: float


class OperatorMotion(LeafSystem):
    """Operators walking their paths, as SceneGraph geometry: a cylinder body and a sphere head.

    Each operator has its own frame (on the floor, at its body axis) and two geometries with
    proximity and perception roles; the perception role carries RenderLabel(100 + i), so a label
    image tells operators apart. Operators are not drawn by the illustration role: the cell's
    ZoneMeshcatVisualizer draws them coloured by their zone. The operator geometry must be
    collision-filtered against the plant (see :meth:`filter_collisions_with`).

    The positions are discrete state updated every ``update_period`` (so the plant's 1 kHz steps
    re-use the cached poses).

    .. pydrake_system::
        name: OperatorMotion
        output_ports:
        - geometry_pose
        - operator_states

    ``operator_states`` holds ``STATE_SIZE`` values per operator: head centre x, y (world),
    height, present (always 1 here).
    """

    def __init__(
        self,
        *,
        shapes: Sequence[OperatorShape],
        paths: Sequence[WalkingPath],
        scene_graph: SceneGraph,
        update_period: float,
    ):
        super().__init__()
        if len(shapes) != len(paths):
            raise ValueError(f"len(shapes)={len(shapes)} != len(paths)={len(paths)}")
        if not update_period > 0:
            raise ValueError(f"update_period={update_period!r} must be > 0")
        self._shapes = tuple(shapes)
        self._paths = tuple(paths)
        self._source_id = scene_graph.RegisterSource("operators")
        self._frame_ids = []
        self._geometry_ids = []
        for i, shape in enumerate(self._shapes):
            frame_id = scene_graph.RegisterFrame(
                self._source_id, GeometryFrame(f"operator_{i}_{shape.name}")
            )
            self._frame_ids.append(frame_id)
            body_length = shape.height - 2 * shape.head_radius
            parts = [
                (
                    "body",
                    Cylinder(shape.body_radius, body_length),
                    RigidTransform([0.0, 0.0, body_length / 2]),
                ),
                (
                    "head",
                    Sphere(shape.head_radius),
                    RigidTransform([0.0, 0.0, shape.height - shape.head_radius]),
                ),
            ]
            for part, geometry, X_FG in parts:
                instance = GeometryInstance(X_FG, geometry, f"operator_{i}_{part}")
                instance.set_proximity_properties(ProximityProperties())
                perception = PerceptionProperties()
                perception.AddProperty("label", "id", RenderLabel(FIRST_OPERATOR_LABEL + i))
                perception.AddProperty("phong", "diffuse", Rgba(0.8, 0.6, 0.5, 1.0))
                instance.set_perception_properties(perception)
                # Illustration stays unset: the zone visualizer draws operators in zone colours.
                self._geometry_ids.append(
                    scene_graph.RegisterGeometry(self._source_id, frame_id, instance)
                )
        n = len(self._shapes)
        self._state_index = self.DeclareDiscreteState(self._states_at(0.0))
        self.DeclarePeriodicDiscreteUpdateEvent(update_period, 0.0, self._UpdatePositions)
        self.DeclareInitializationDiscreteUpdateEvent(self._UpdatePositions)
        self._pose_port = self.DeclareAbstractOutputPort(
            "geometry_pose",
            lambda: AbstractValue.Make(self._MakeFramePoses(np.zeros(STATE_SIZE * n))),
            self._CalcFramePoses,
            prerequisites_of_calc={self.xd_ticket()},
        )
        self._states_port = self.DeclareVectorOutputPort(
            "operator_states",
            BasicVector(STATE_SIZE * n),
            self._CalcStates,
            prerequisites_of_calc={self.xd_ticket()},
        )

    @property
    def source_id(self):
        """The SceneGraph source id of the operators."""
        return self._source_id

    @property
    def geometry_ids(self) -> list:
        """All operator geometry ids (body and head of each operator, in order)."""
        return list(self._geometry_ids)

    def operator_geometry_ids(self, i: int) -> list:
        """The geometry ids (body, head) of operator i."""
        return self._geometry_ids[2 * i : 2 * i + 2]

    @property
    def num_operators(self) -> int:
        """The number of operators."""
        return len(self._shapes)

    @property
    def shapes(self) -> tuple[OperatorShape, ...]:
        """The operator shapes."""
        return self._shapes

    def filter_collisions_with(self, scene_graph: SceneGraph, other: GeometrySet) -> None:
        """Excludes contact between the operators and `other` (and among operators).

        MultibodyPlant must never see contact with geometry it does not own; signed-distance
        queries between filtered pairs still answer.
        """
        mine = GeometrySet(self._geometry_ids)
        manager = scene_graph.collision_filter_manager()
        manager.Apply(CollisionFilterDeclaration().ExcludeBetween(mine, other).ExcludeWithin(mine))

    def _states_at(self, t: float) -> np.ndarray:
        values = np.zeros(STATE_SIZE * len(self._shapes))
        for i, (shape, path) in enumerate(zip(self._shapes, self._paths, strict=True)):
            x, y = path.position(t)
            values[STATE_SIZE * i : STATE_SIZE * (i + 1)] = [x, y, shape.height, 1.0]
        return values

    def _UpdatePositions(self, context, discrete_state):
        discrete_state.set_value(self._state_index, self._states_at(context.get_time()))

    def _MakeFramePoses(self, states: np.ndarray) -> FramePoseVector:
        poses = FramePoseVector()
        for i, frame_id in enumerate(self._frame_ids):
            x, y = states[STATE_SIZE * i : STATE_SIZE * i + 2]
            poses.set_value(frame_id, RigidTransform([x, y, 0.0]))
        return poses

    def _CalcFramePoses(self, context, output):
        states = context.get_discrete_state(self._state_index).value()
        poses = output.get_mutable_value()
        for i, frame_id in enumerate(self._frame_ids):
            x, y = states[STATE_SIZE * i : STATE_SIZE * i + 2]
            poses.set_value(frame_id, RigidTransform([x, y, 0.0]))

    def _CalcStates(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._state_index).value())
