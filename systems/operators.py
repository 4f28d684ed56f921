"""Kinematic operators walking through the cell, registered as SceneGraph geometry."""

from __future__ import annotations

import bisect
import dataclasses
import math
from collections.abc import Callable, Sequence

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
    Shape,
    Sphere,
)
from pydrake.math import RigidTransform
from pydrake.systems.framework import AbstractParameterIndex

from barrierless.systems.leaf_system import WitnessFreeLeafSystem

# Values per operator in the `operator_states` vector: x, y (head centre, world frame),
# height (top of head above the floor, lower while crouching) and present (1 = seen / in the
# cell, 0 = empty slot).
STATE_SIZE = 4
# Render labels of operator i (for label images): FIRST_OPERATOR_LABEL + i.
FIRST_OPERATOR_LABEL = 100
# Time a crouching operator takes to go down, and to come up again, s (at most half the
# waypoint's pause): about a squat's descent.
CROUCH_MOVE_S = 0.7


@dataclasses.dataclass(frozen=True)
class WalkingPath:
    """A piecewise-linear walk with pauses, as times and positions of its knots, and how far
    the head is lowered (crouching) at each knot.

    Attributes:
        times: knot times, s, non-decreasing.
        xy: knot positions (len(times), 2), metres.
        drops: how far the head top lies below standing height at each knot (len(times),),
            metres, linear between knots; None: standing all along.
    """

    times: np.ndarray
    xy: np.ndarray
    drops: np.ndarray | None = None

    def __post_init__(self):
        # Knot times and coordinates as float lists, for position_xy at every update.
        xy = np.asarray(self.xy, dtype=float).reshape(-1, 2)
        lists = (np.asarray(self.times, dtype=float).tolist(), xy[:, 0].tolist(), xy[:, 1].tolist())
        object.__setattr__(self, "_lists", lists)
        drops = None
        if self.drops is not None:
            drops = np.asarray(self.drops, dtype=float).tolist()
            if len(drops) != len(lists[0]):
                raise ValueError(f"{len(drops)} drops for {len(lists[0])} knots")
        object.__setattr__(self, "_drops", drops)

    @staticmethod
    def from_waypoints(
        *,
        xy: Sequence[Sequence[float]],
        speeds: Sequence[float],
        pauses: Sequence[float],
        start_time: float,
        crouches: Sequence[float | None] | None = None,
    ) -> WalkingPath:
        """Builds the knots: stand at xy[0] until start_time, pause at each waypoint, walk at
        speeds[i] from waypoint i to i + 1. An operator with crouches[i] > 0 lowers his head
        by that much while pausing at waypoint i: down over the pause's first
        :data:`CROUCH_MOVE_S` (at most half the pause), up over its last.

        Raises:
            ValueError: lengths differ, a speed on a used segment is not > 0, or a crouch is
                < 0 or asked where the operator does not pause.
        """
        points = np.asarray(xy, dtype=float).reshape(-1, 2)
        if crouches is None:
            crouches = [None] * len(points)
        if not (len(points) == len(speeds) == len(pauses) == len(crouches)) or len(points) == 0:
            raise ValueError(
                f"xy, speeds, pauses (and crouches) must have the same, non-zero length; got "
                f"{len(points)}, {len(speeds)}, {len(pauses)}, {len(crouches)}"
            )
        times = [0.0, float(start_time)]
        knots = [points[0], points[0]]
        drops = [0.0, 0.0]
        t = float(start_time)
        for i in range(len(points)):
            crouch = 0.0 if crouches[i] is None else float(crouches[i])
            if not crouch >= 0 or (crouch > 0 and not pauses[i] > 0):
                raise ValueError(
                    f"crouches[{i}]={crouches[i]!r} must be >= 0, and > 0 only with a pause "
                    f"(pauses[{i}]={pauses[i]!r})"
                )
            if crouch > 0:
                move = min(CROUCH_MOVE_S, float(pauses[i]) / 2)
                down = [t + move, t + float(pauses[i]) - move]
                for when in down[: 1 if down[0] == down[1] else 2]:
                    times.append(when)
                    knots.append(points[i])
                    drops.append(crouch)
            if pauses[i] > 0:
                t += float(pauses[i])
                times.append(t)
                knots.append(points[i])
                drops.append(0.0)
            if i + 1 < len(points):
                if not speeds[i] > 0:
                    raise ValueError(f"speeds[{i}]={speeds[i]!r} must be > 0")
                t += float(np.linalg.norm(points[i + 1] - points[i])) / float(speeds[i])
                times.append(t)
                knots.append(points[i + 1])
                drops.append(0.0)
        return WalkingPath(
            times=np.asarray(times),
            xy=np.asarray(knots),
            drops=np.asarray(drops) if any(drops) else None,
        )

    def position(self, t: float) -> np.ndarray:
        """Position at time t (held at the ends)."""
        return np.array(self.position_xy(t))

    def position_xy(self, t: float) -> tuple[float, float]:
        """:meth:`position` as two floats: the same values as ``np.interp(t, times, x)`` and
        ``np.interp(t, times, y)`` (its arithmetic, step by step), with one bisection."""
        times, xs, ys = self._lists
        if len(times) == 1:
            return xs[0], ys[0]
        if t != t:  # nan, as np.interp gives it
            return t, t
        if t < times[0]:
            return xs[0], ys[0]
        if t > times[-1]:
            return xs[-1], ys[-1]
        j = bisect.bisect_right(times, t) - 1
        if j == len(times) - 1 or times[j] == t:
            return xs[j], ys[j]
        return _lerp(t, times, xs, j), _lerp(t, times, ys, j)

    def drop(self, t: float) -> float:
        """How far the head top lies below standing height at time t, m (0.0 exactly while
        standing; held at the ends)."""
        if self._drops is None:
            return 0.0
        times, drops = self._lists[0], self._drops
        if t <= times[0] or t != t:
            return drops[0]
        if t >= times[-1]:
            return drops[-1]
        j = bisect.bisect_right(times, t) - 1
        if times[j] == t or drops[j] == drops[j + 1]:
            return drops[j]
        return _lerp(t, times, drops, j)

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


# What the camera sees of an operator: (shape, slot) -> [(part name, Shape, X_FG), ...].
PerceptionBodies = Callable[[OperatorShape, int], Sequence[tuple[str, Shape, RigidTransform]]]

# Where an unused operator slot stands: far outside any cell, so that no camera sees it and no
# separation query finds it near the robot (slot i at PARKED_XY + (10 i, 0)).
PARKED_XY = (1000.0, 1000.0)


@dataclasses.dataclass(frozen=True)
class OperatorTrial:
    """Who walks in one trial: a shape and a path per slot, None for an unused slot."""

    shapes: tuple[OperatorShape, ...]
    paths: tuple[WalkingPath | None, ...]


class OperatorMotion(WitnessFreeLeafSystem):
    """Operators walking their paths, as SceneGraph geometry: a cylinder body and a sphere head.

    The system has ``num_slots`` operator slots, each with its own frame (on the floor, at its
    body axis; lowered by as much as the head while the operator crouches, so that his body
    sinks into the floor as a rigid whole) and two geometries with proximity and perception
    roles; the perception role carries RenderLabel(100 + i), so a label image tells operators
    apart. Operators are not drawn by the illustration role: the cell's ZoneMeshcatVisualizer
    draws them coloured by their zone. The operator geometry must be collision-filtered
    against the plant (see :meth:`filter_collisions_with`).

    Who walks where lives in the Context (an abstract parameter holding an
    :class:`OperatorTrial`), so one built cell runs trial after trial: :meth:`set_operators`
    sets the shapes and paths of a trial, resizing the SceneGraph geometry in the same Context.
    An unused slot stands at :data:`PARKED_XY` and reports present = 0.

    The positions are discrete state updated every ``update_period`` (so the plant's 1 kHz steps
    re-use the cached poses).

    .. pydrake_system::
        name: OperatorMotion
        output_ports:
        - geometry_pose
        - operator_states

    ``operator_states`` holds ``STATE_SIZE`` values per slot: head centre x, y (world), height
    (of the head top: the shape's, less the path's crouch, :meth:`WalkingPath.drop`), present (1
    for a slot in use, 0 for an unused one).
    """

    def __init__(
        self,
        *,
        shapes: Sequence[OperatorShape],
        paths: Sequence[WalkingPath],
        scene_graph: SceneGraph,
        update_period: float,
        num_slots: int | None = None,
        perception_bodies: PerceptionBodies | None = None,
    ):
        """
        Args:
            shapes: the default trial's operators.
            paths: their paths, one per shape.
            scene_graph: the SceneGraph to register the geometry with.
            update_period: seconds between position updates.
            num_slots: operator slots (the most operators a trial may have); default
                len(shapes).
            perception_bodies: None (default): the cylinder and sphere carry the perception
                role too. Otherwise ``perception_bodies(shape, slot)`` gives the
                ``(part name, Shape, X_FG)`` geometries that the camera sees of an operator
                (same parts for every shape), registered with the perception role only and
                the slot's render label; the cylinder and sphere keep the proximity role (the
                judge's separation stays theirs).

        Raises:
            ValueError: on mismatched lengths, a period <= 0 or fewer slots than shapes.
        """
        super().__init__()
        if len(shapes) != len(paths):
            raise ValueError(f"len(shapes)={len(shapes)} != len(paths)={len(paths)}")
        if not update_period > 0:
            raise ValueError(f"update_period={update_period!r} must be > 0")
        num_slots = len(shapes) if num_slots is None else int(num_slots)
        if num_slots < len(shapes):
            raise ValueError(f"num_slots={num_slots!r} must be >= len(shapes)={len(shapes)}")
        self._num_slots = num_slots
        self._perception_bodies = perception_bodies
        unused = OperatorShape(name="unused", height=1.75, body_radius=0.22, head_radius=0.11)
        default = OperatorTrial(
            shapes=tuple(shapes) + (unused,) * (num_slots - len(shapes)),
            paths=tuple(paths) + (None,) * (num_slots - len(shapes)),
        )
        self._scene_graph = scene_graph
        self._filtered_against: GeometrySet | None = None
        self._source_id = scene_graph.RegisterSource("operators")
        self._frame_ids = []
        self._geometry_ids = []
        for i, shape in enumerate(default.shapes):
            frame_id = scene_graph.RegisterFrame(
                self._source_id, GeometryFrame(f"operator_{i}_{shape.name}")
            )
            self._frame_ids.append(frame_id)
            for part, geometry, X_FG in _parts(shape):
                instance = GeometryInstance(X_FG, geometry, f"operator_{i}_{part}")
                instance.set_proximity_properties(ProximityProperties())
                if perception_bodies is None:
                    instance.set_perception_properties(_perception_properties(i))
                # Illustration stays unset: the zone visualizer draws operators in zone colours.
                self._geometry_ids.append(
                    scene_graph.RegisterGeometry(self._source_id, frame_id, instance)
                )
            if perception_bodies is not None:
                for part, geometry, X_FG in perception_bodies(shape, i):
                    instance = GeometryInstance(X_FG, geometry, f"operator_{i}_seen_{part}")
                    instance.set_perception_properties(_perception_properties(i))
                    scene_graph.RegisterGeometry(self._source_id, frame_id, instance)
        self._trial_index = self.DeclareAbstractParameter(AbstractValue.Make(default))
        self._state_index = self.DeclareDiscreteState(_states_at(default, 0.0))
        self.DeclarePeriodicDiscreteUpdateEvent(update_period, 0.0, self._UpdatePositions)
        self.DeclareInitializationDiscreteUpdateEvent(self._UpdatePositions)
        self._pose_port = self.DeclareAbstractOutputPort(
            "geometry_pose",
            lambda: AbstractValue.Make(self._MakeFramePoses(np.zeros(STATE_SIZE * num_slots))),
            self._CalcFramePoses,
            prerequisites_of_calc={
                self.xd_ticket(),
                self.abstract_parameter_ticket(AbstractParameterIndex(self._trial_index)),
            },
        )
        # The state itself, copied by Drake (no Python callback).
        self._states_port = self.DeclareStateOutputPort("operator_states", self._state_index)

    @property
    def source_id(self):
        """The SceneGraph source id of the operators."""
        return self._source_id

    @property
    def geometry_ids(self) -> list:
        """All operator geometry ids (body and head of each slot, in order)."""
        return list(self._geometry_ids)

    def operator_geometry_ids(self, i: int) -> list:
        """The geometry ids (body, head) of slot i."""
        return self._geometry_ids[2 * i : 2 * i + 2]

    @property
    def num_operators(self) -> int:
        """The number of operator slots."""
        return self._num_slots

    def trial(self, context) -> OperatorTrial:
        """The trial held in this system's Context."""
        return context.get_abstract_parameter(self._trial_index).get_value()

    def set_operators(
        self,
        root_context,
        *,
        shapes: Sequence[OperatorShape],
        paths: Sequence[WalkingPath],
        perception_shape: Callable[[Shape], Shape | None] | None = None,
    ) -> None:
        """Sets who walks in a trial, in the diagram Context ``root_context``.

        Slots past len(shapes) stand unused. The SceneGraph geometry of every slot whose shape
        changes is resized in the same Context: the cylinder and sphere when the dimensions
        change, the ``perception_bodies`` when anything about the shape (its name included)
        changes, since they are made from the whole shape. A geometry registered later on a
        slot's frame (e.g. a low-poly perception stand-in named
        ``operator_<i>_<part>_low_poly``) is resized too, through ``perception_shape``. Call it
        before ``Simulator.Initialize``.

        Args:
            root_context: the root Context of the diagram holding this system and its
                SceneGraph.
            shapes: the operators' shapes.
            paths: their paths.
            perception_shape: maps a body or head shape to its perception stand-in (e.g.
                ``low_poly_shape``); None keeps the plain shape.

        Raises:
            ValueError: more operators than slots, or mismatched lengths.
        """
        if len(shapes) != len(paths):
            raise ValueError(f"len(shapes)={len(shapes)} != len(paths)={len(paths)}")
        if len(shapes) > self._num_slots:
            raise ValueError(
                f"{len(shapes)} operators do not fit the cell's {self._num_slots} operator slots"
            )
        context = self.GetMyMutableContextFromRoot(root_context)
        old = self.trial(context)
        unused = old.shapes[len(shapes) :]
        new = OperatorTrial(
            shapes=tuple(shapes) + tuple(unused),
            paths=tuple(paths) + (None,) * (self._num_slots - len(shapes)),
        )
        scene_graph_context = self._scene_graph.GetMyMutableContextFromRoot(root_context)
        inspector = self._scene_graph.model_inspector()
        for i, (was, shape) in enumerate(zip(old.shapes, new.shapes, strict=True)):
            # The held-out bodies may depend on the whole shape, its name included.
            seen_changes = self._perception_bodies is not None and was != shape
            if _geometry_of(was) == _geometry_of(shape) and not seen_changes:
                continue
            parts = {part: (geometry, X_FG) for part, geometry, X_FG in _parts(shape)}
            if seen_changes:
                parts.update(
                    (f"seen_{part}", (geometry, X_FG))
                    for part, geometry, X_FG in self._perception_bodies(shape, i)
                )
            for geometry_id in inspector.GetGeometries(self._frame_ids[i]):
                name = inspector.GetName(geometry_id)
                part = name.removeprefix(f"operator_{i}_").removesuffix("_low_poly")
                if part not in parts:
                    continue
                geometry, X_FG = parts[part]
                if name.endswith("_low_poly") and perception_shape is not None:
                    geometry = perception_shape(geometry) or geometry
                self._scene_graph.ChangeShape(
                    scene_graph_context, self._source_id, geometry_id, geometry, X_FG
                )
        if self._filtered_against is not None:
            # A changed shape is registered anew in the Context and loses its collision filters.
            self._scene_graph.collision_filter_manager(scene_graph_context).Apply(
                self._filter_declaration()
            )
        context.get_mutable_abstract_parameter(self._trial_index).set_value(new)

    def filter_collisions_with(self, scene_graph: SceneGraph, other: GeometrySet) -> None:
        """Excludes contact between the operators and `other` (and among operators).

        MultibodyPlant must never see contact with geometry it does not own; signed-distance
        queries between filtered pairs still answer.
        """
        self._filtered_against = other
        scene_graph.collision_filter_manager().Apply(self._filter_declaration())

    def _filter_declaration(self) -> CollisionFilterDeclaration:
        mine = GeometrySet(self._geometry_ids)
        return (
            CollisionFilterDeclaration()
            .ExcludeBetween(mine, self._filtered_against)
            .ExcludeWithin(mine)
        )

    def _UpdatePositions(self, context, discrete_state):
        discrete_state.set_value(
            self._state_index, _states_at(self.trial(context), context.get_time())
        )

    def _MakeFramePoses(self, states: np.ndarray) -> FramePoseVector:
        poses = FramePoseVector()
        for i, frame_id in enumerate(self._frame_ids):
            x, y = states[STATE_SIZE * i : STATE_SIZE * i + 2]
            poses.set_value(frame_id, RigidTransform([x, y, 0.0]))
        return poses

    def _CalcFramePoses(self, context, output):
        states = context.get_discrete_state(self._state_index).value()
        shapes = self.trial(context).shapes
        poses = output.get_mutable_value()
        # One transform re-used (constructing one costs ~10 us, setting its translation ~1).
        X_WF = RigidTransform()
        p_WF = np.zeros(3)
        for i, frame_id in enumerate(self._frame_ids):
            p_WF[:2] = states[STATE_SIZE * i : STATE_SIZE * i + 2]
            # A crouching operator's frame sinks (the whole body lowered: what an overhead view
            # sees of a crouch); 0.0 exactly while standing.
            p_WF[2] = frame_height(states[STATE_SIZE * i + 2], shapes[i].height)
            X_WF.set_translation(p_WF)
            poses.set_value(frame_id, X_WF)


def frame_height(height, shape_height):
    """The z of an operator's frame whose head top stands at ``height`` (its state's height),
    for his shape's (standing) ``shape_height``: 0.0 exactly when he stands, lower while he
    crouches. Floats give a float; arrays broadcast (the judge's (M, T) heights)."""
    if isinstance(height, float | int) and isinstance(shape_height, float | int):
        return float(height) - shape_height  # the pose port's per-call path: no numpy
    return np.subtract(height, shape_height)


def _lerp(t: float, times: list, values: list, j: int) -> float:
    """np.interp between knots j and j + 1 (as numpy computes it, non-finite slopes included)."""
    slope = (values[j + 1] - values[j]) / (times[j + 1] - times[j])
    value = slope * (t - times[j]) + values[j]
    if math.isnan(value):
        value = slope * (t - times[j + 1]) + values[j + 1]
        if math.isnan(value) and values[j] == values[j + 1]:
            value = values[j]
    return value


def _perception_properties(slot: int) -> PerceptionProperties:
    perception = PerceptionProperties()
    perception.AddProperty("label", "id", RenderLabel(FIRST_OPERATOR_LABEL + slot))
    perception.AddProperty("phong", "diffuse", Rgba(0.8, 0.6, 0.5, 1.0))
    return perception


def _geometry_of(shape: OperatorShape) -> tuple[float, float, float]:
    return (shape.height, shape.body_radius, shape.head_radius)


def _parts(shape: OperatorShape) -> list[tuple[str, Shape, RigidTransform]]:
    """(part name, shape, pose in the operator frame) of the body cylinder and the head."""
    body_length = shape.height - 2 * shape.head_radius
    return [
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


def _states_at(trial: OperatorTrial, t: float) -> np.ndarray:
    values = []  # floats, one array at the end (numpy's per-slot slice assignment costs more)
    for i, (shape, path) in enumerate(zip(trial.shapes, trial.paths, strict=True)):
        if path is None:
            x, y, present = PARKED_XY[0] + 10.0 * i, PARKED_XY[1], 0.0
        else:
            (x, y), present = path.position_xy(t), 1.0
        # Crouching lowers the head top (shape.height exactly while standing).
        height = shape.height if path is None else shape.height - path.drop(t)
        values += [x, y, height, present]
    return np.array(values, dtype=float)
