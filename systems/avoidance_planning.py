"""The avoidance mode's geometry: seen operators as inflated obstacles, conflict checks, detours.

`ObstacleScene` is a scratch copy of the safety controller's own model of the cell (the
scenario's directives in a plant of its own, never simulated) with one vertical cylinder per
seen-operator slot and a second one per slot for where that operator is predicted to be; the
cylinders' radius is the seen radius plus the avoidance margin. It answers "does the robot
collide at q?" (robot vs obstacles, and robot vs the cell's table and floor) with SceneGraph's
``HasCollisions``: 70-80 us per configuration of `first_conflict` on this 2-core machine (six
slots, two people seen, one walking; 268-341 us in the same runs before the obstacles were
parked apart and posed in one write).

`first_conflict` checks configurations against the obstacles now and moved along the operators'
velocities; `plan_detour` finds a collision-free joint-space way from a rest configuration to a
goal: the straight line, else one via configuration from Drake's InverseKinematics (minimum
distance to every obstacle and to the cell), else seeded random via configurations around the
midpoint, else RRT-Connect with shortcutting. Retiming is the caller's (`plan_nominal_path`).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from pydrake.geometry import (
    Box,
    CollisionFilterDeclaration,
    GeometrySet,
    ProximityProperties,
    Sphere,
)
from pydrake.math import RigidTransform
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import BodyIndex, SpatialInertia
from pydrake.solvers import Solve
from pydrake.systems.framework import DiagramBuilder

from barrierless.guards import distance_to_rectangle
from barrierless.models import GRIPPER_MODEL_NAME, TCP_FRAME_NAME, UR3_MODEL_NAME, load_cell

# Cylinder length: from the seen head top down past the floor (as SeenOperatorGeometry's).
_LENGTH_M = 2.5
# The cell's table (models/cell.dmd.yaml): predictions stop where a body meets it.
_TABLE_MODEL_NAME = "table"
# Where an absent obstacle stands: far below the floor, each at a spot of its own. (Parked in
# one spot, their columns' bounding boxes all overlapped, and the broad phase handed every
# pair of them to the collision filter: 256 us of HasCollisions against 79 us apart.)
_PARKED_Z_M = -100.0
_PARKED_SPACING_M = 10.0
# Configurations along a segment are checked at least this close, per joint, rad.
CHECK_STEP_RAD = 0.05
# The IK via configuration keeps this far from every obstacle and the cell, m.
_IK_CLEARANCE_M = 0.02
# Random via configurations: spreads around the midpoint (rad) and tries per spread.
_SAMPLE_SPREADS_RAD = (0.3, 0.6, 1.0)
_SAMPLES_PER_SPREAD = 20
# RRT-Connect: joint-space box around start and goal, extension step (rad); shortcut tries.
_RRT_BOX_RAD = 1.0
_RRT_STEP_RAD = 0.2
_SHORTCUT_TRIES = 30


@dataclasses.dataclass(frozen=True)
class Obstacles:
    """The seen operators as the avoidance mode sees them (one row per slot).

    Attributes:
        xy: (n, 2) axis positions, world frame, m.
        velocity: (n, 2) horizontal velocities from successive seen states, m/s.
        height: (n,) seen heights (cylinder tops), m.
        present: (n,) which slots hold an operator.
    """

    xy: np.ndarray
    velocity: np.ndarray
    height: np.ndarray
    present: np.ndarray
    # (n,) how long each operator may walk on before his body meets the keep-out footprint
    # (the table), s; None: no limit (see `walk_time_to_keep_out`).
    walk_limit: np.ndarray | None = None

    def at(self, t: float) -> np.ndarray:
        """(n, 2) positions predicted ``t`` seconds ahead along the velocities, each stopping
        where his body meets the keep-out footprint (nobody walks through the table)."""
        if self.walk_limit is None:
            return self.xy + self.velocity * float(t)
        return self.xy + self.velocity * np.minimum(float(t), self.walk_limit)[:, None]


def walk_time_to_keep_out(
    xy: np.ndarray,
    velocity: np.ndarray,
    *,
    rect: tuple,
    body_radius: float,
    span_s: float,
    step_s: float = 0.01,
) -> np.ndarray:
    """(n,) time until each body (radius body_radius) walking straight on at its velocity
    would overlap the rectangle, s (step_s resolution, rounded down; inf beyond span_s). A body
    that overlaps it already, or stands still, may not walk on: 0 / inf."""
    times = np.arange(0.0, span_s + 0.5 * step_s, step_s)
    points = xy[:, None, :] + velocity[:, None, :] * times[None, :, None]
    inside = distance_to_rectangle(points, rect) < body_radius
    limit = np.full(len(xy), np.inf)
    for i in range(len(xy)):
        hits = np.flatnonzero(inside[i])
        if hits.size and np.any(velocity[i]):
            limit[i] = times[max(hits[0] - 1, 0)]
    return limit


@dataclasses.dataclass(frozen=True)
class Detour:
    """A collision-free way found by `plan_detour`.

    Attributes:
        q_waypoints: (K, 6) start, via configurations, goal (rad).
        method: "straight", "ik", "sampled" or "rrt_connect".
        checks: collision checks it took.
    """

    q_waypoints: np.ndarray
    method: str
    checks: int


class ObstacleScene:
    """A scratch copy of the controller's cell model with the seen operators as obstacles.

    Each obstacle is a free body of the scratch plant (so that Drake's minimum-distance
    constraint can map its geometry to a body) carrying a column of spheres of the obstacle
    radius, r / 2 apart, from the seen height down past the floor: its waist is 97 % of r,
    its top sphere reaches r above the head. (Cylinders on these bodies work too, but Drake's
    minimum-distance IK then took seconds instead of ~10 ms; geometry on no plant body, as
    SeenOperatorGeometry registers it, crashes that constraint.) Pairs among obstacles and between obstacles and
    the cell (floor, table) are filtered: robot vs obstacle and robot vs cell remain.
    """

    def __init__(self, *, directives_url: str, num_slots: int, radius: float):
        """Loads the cell and adds 2 * num_slots obstacles (slot i now, slot n + i predicted).

        Args:
            directives_url: the scenario's model directives.
            num_slots: seen-operator slots.
            radius: obstacle radius (seen radius + margin), m.
        """
        if not radius > 0:
            raise ValueError(f"radius={radius!r} must be > 0")
        if num_slots < 0:
            raise ValueError(f"num_slots={num_slots!r} must be >= 0")
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
        load_cell(plant, directives_url)
        self._n = int(num_slots)
        self._radius = float(radius)
        spacing = 0.5 * float(radius)
        self._bodies, obstacle_ids = [], []
        # Per obstacle body, its parked translation.
        self._parked = [(0.0, _PARKED_SPACING_M * i, _PARKED_Z_M) for i in range(2 * self._n)]
        instance = plant.AddModelInstance("avoidance_obstacles")
        for i in range(2 * self._n):
            body = plant.AddRigidBody(
                f"obstacle_{i}", instance, SpatialInertia.SolidSphereWithMass(1.0, float(radius))
            )
            for j in range(int(np.ceil(_LENGTH_M / spacing)) + 1):
                obstacle_ids.append(
                    plant.RegisterCollisionGeometry(
                        body,
                        RigidTransform([0.0, 0.0, -j * spacing]),
                        Sphere(float(radius)),
                        f"obstacle_{i}_{j}",
                        ProximityProperties(),
                    )
                )
            self._bodies.append(body)
        plant.Finalize()
        robot_ids = [
            g
            for model in (UR3_MODEL_NAME, GRIPPER_MODEL_NAME)
            for index in plant.GetBodyIndices(plant.GetModelInstanceByName(model))
            for g in plant.GetCollisionGeometriesForBody(plant.get_body(index))
        ]
        excluded = set(robot_ids) | set(obstacle_ids)
        cell_ids = [
            g
            for index in range(plant.num_bodies())
            for g in plant.GetCollisionGeometriesForBody(plant.get_body(BodyIndex(index)))
            if g not in excluded
        ]
        # Obstacles stand on the floor and beside the table: only robot pairs count.
        scene_graph.collision_filter_manager().Apply(
            CollisionFilterDeclaration()
            .ExcludeWithin(GeometrySet(obstacle_ids))
            .ExcludeBetween(GeometrySet(obstacle_ids), GeometrySet(cell_ids))
        )
        self._diagram = builder.Build()
        self._plant, self._scene_graph = plant, scene_graph
        self._context = self._diagram.CreateDefaultContext()
        self._plant_context = plant.GetMyMutableContextFromRoot(self._context)
        self._scene_context = scene_graph.GetMyContextFromRoot(self._context)
        arm = plant.GetModelInstanceByName(UR3_MODEL_NAME)
        self._arm = np.array(
            [
                plant.get_joint(j).position_start()
                for j in plant.GetJointIndices(arm)
                if plant.get_joint(j).num_positions() > 0
            ]
        )
        self._tcp = plant.GetFrameByName(
            TCP_FRAME_NAME, plant.GetModelInstanceByName(GRIPPER_MODEL_NAME)
        )
        self._lower = plant.GetPositionLowerLimits()[self._arm]
        self._upper = plant.GetPositionUpperLimits()[self._arm]
        # Per obstacle body, where its translation sits in the plant's positions (after the
        # free body's quaternion).
        self._translation_starts = [body.floating_positions_start() + 4 for body in self._bodies]
        self.set_obstacles(None, 0.0)

    @property
    def num_slots(self) -> int:
        return self._n

    def table_footprint(self) -> tuple | None:
        """(x_min, x_max, y_min, y_max) of the cell's table (its collision boxes, world
        frame) in this model, m; None if the cell has no model named ``table``."""
        if not self._plant.HasModelInstanceNamed(_TABLE_MODEL_NAME):
            return None
        inspector = self._scene_graph.model_inspector()
        query = self._scene_graph.get_query_output_port().Eval(self._scene_context)
        corners = []
        instance = self._plant.GetModelInstanceByName(_TABLE_MODEL_NAME)
        for index in self._plant.GetBodyIndices(instance):
            for g in self._plant.GetCollisionGeometriesForBody(self._plant.get_body(index)):
                shape = inspector.GetShape(g)
                if not isinstance(shape, Box):
                    continue
                X_WG = query.GetPoseInWorld(g)
                half = 0.5 * np.array([shape.width(), shape.depth(), shape.height()])
                for signs in np.array(np.meshgrid(*[[-1, 1]] * 3)).T.reshape(-1, 3):
                    corners.append((X_WG @ (signs * half))[:2])
        if not corners:
            return None
        corners = np.array(corners)
        return (
            *map(float, (corners[:, 0].min(), corners[:, 0].max())),
            *map(float, (corners[:, 1].min(), corners[:, 1].max())),
        )

    @property
    def radius(self) -> float:
        """The obstacles' radius (seen radius + margin), m."""
        return self._radius

    def set_obstacles(self, obstacles: Obstacles | None, t_predicted: float) -> None:
        """Poses the obstacles: slot i at its seen position, slot n + i at t_predicted ahead
        (parked 100 m under the floor, each at a spot of its own, when absent or not
        moving)."""
        q = self._plant.GetPositions(self._plant_context).copy()
        self._place(q, self._now(obstacles))
        self._place(q, self._predicted(obstacles, t_predicted))
        self._plant.SetPositions(self._plant_context, q)

    def _now(self, obstacles: Obstacles | None) -> dict[int, tuple]:
        """Obstacle body -> translation: slot i where it is seen, or parked."""
        placed = {}
        for i in range(self._n):
            placed[i] = self._parked[i]
            if obstacles is not None and obstacles.present[i]:
                placed[i] = (*obstacles.xy[i], float(obstacles.height[i]))
        return placed

    def _predicted(
        self, obstacles: Obstacles | None, t_predicted: float, slots=None
    ) -> dict[int, tuple]:
        """Obstacle body -> translation: slot n + i where slot i will be t_predicted ahead,
        or parked (absent, standing still, or t_predicted <= 0), for the given slots (default
        all)."""
        placed = {}
        ahead = None
        for i in range(self._n) if slots is None else slots:
            placed[self._n + i] = self._parked[self._n + i]
            if obstacles is None or not obstacles.present[i]:
                continue
            if np.any(obstacles.velocity[i]) and t_predicted > 0:
                if ahead is None:
                    ahead = obstacles.at(t_predicted)
                placed[self._n + i] = (*ahead[i], float(obstacles.height[i]))
        return placed

    def _place(self, q: np.ndarray, placed: dict[int, tuple]) -> None:
        """Writes the obstacle bodies' poses (upright, at the translations) into positions q
        (what SetFreeBodyPose writes: the identity quaternion, then the translation)."""
        for k, translation in placed.items():
            start = self._translation_starts[k]
            q[start - 4 : start] = (1.0, 0.0, 0.0, 0.0)
            q[start : start + 3] = translation

    def first_conflict(
        self, configurations: np.ndarray, times: np.ndarray, obstacles: Obstacles
    ) -> int | None:
        """Index of the first configuration that collides, or None (see the module's
        :func:`first_conflict`); leaves the obstacles posed for the last time checked."""
        q = self._plant.GetPositions(self._plant_context).copy()
        self._place(q, self._now(obstacles))
        self._place(q, self._predicted(None, 0.0))
        # Only a present, moving obstacle's prediction moves from one configuration to the next
        # (the others stay parked).
        moving = [
            i for i in range(self._n) if obstacles.present[i] and np.any(obstacles.velocity[i])
        ]
        query_port = self._scene_graph.get_query_output_port()
        for k, (q_arm, t) in enumerate(zip(configurations, times, strict=True)):
            if moving:
                self._place(q, self._predicted(obstacles, float(t), moving))
            q[self._arm] = q_arm
            self._plant.SetPositions(self._plant_context, q)
            if query_port.Eval(self._scene_context).HasCollisions():
                return k
        return None

    def full_q(self, q_arm: np.ndarray) -> np.ndarray:
        """The plant's positions with the arm at q_arm (obstacles where they were set)."""
        q = self._plant.GetPositions(self._plant_context).copy()
        q[self._arm] = q_arm
        return q

    def collides(self, q_arm: np.ndarray) -> bool:
        """True if the robot at q_arm (fingers open) meets an obstacle or the cell."""
        self._plant.SetPositions(self._plant_context, self.full_q(q_arm))
        query = self._scene_graph.get_query_output_port().Eval(self._scene_context)
        return bool(query.HasCollisions())

    def ik_via(self, q_seed: np.ndarray) -> np.ndarray | None:
        """A configuration near q_seed at least 2 cm from every obstacle and the cell, or None.

        Drake's InverseKinematics with a minimum-distance constraint over the unfiltered pairs
        (robot vs posed obstacles, robot vs table and floor) and the joint limits.
        """
        ik = InverseKinematics(self._plant, self._plant_context, with_joint_limits=True)
        q = ik.q()
        ik.AddMinimumDistanceLowerBoundConstraint(_IK_CLEARANCE_M, 0.1)
        prog = ik.get_mutable_prog()
        others = np.setdiff1d(np.arange(self._plant.num_positions()), self._arm)
        fixed = self._plant.GetPositions(self._plant_context)[others]  # obstacles, fingers
        if len(others):
            prog.AddBoundingBoxConstraint(fixed, fixed, q[others])
        prog.AddQuadraticErrorCost(np.eye(len(self._arm)), q_seed, q[self._arm])
        result = Solve(prog, self.full_q(q_seed))
        if not result.is_success():
            return None
        return np.asarray(result.GetSolution(q)[self._arm])

    def tcp_positions(self, q_arm: np.ndarray) -> np.ndarray:
        """(M, 3) world positions of the gripper's tcp at each of the (M, 6) configurations."""
        points = []
        for q in np.atleast_2d(np.asarray(q_arm, dtype=float)):
            self._plant.SetPositions(self._plant_context, self.full_q(q))
            points.append(self._tcp.CalcPoseInWorld(self._plant_context).translation())
        return np.array(points).reshape(-1, 3)

    def within_limits(self, q_arm: np.ndarray) -> bool:
        return bool(np.all(q_arm >= self._lower) and np.all(q_arm <= self._upper))


def segment_samples(q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
    """Configurations on the straight joint-space segment, CHECK_STEP_RAD apart (both ends)."""
    steps = max(1, int(np.ceil(np.max(np.abs(q_to - q_from)) / CHECK_STEP_RAD)))
    return q_from + np.linspace(0.0, 1.0, steps + 1)[:, None] * (q_to - q_from)


def first_conflict(
    scene: ObstacleScene,
    configurations: np.ndarray,
    times: np.ndarray,
    obstacles: Obstacles,
) -> int | None:
    """Index of the first configuration that collides, or None.

    Configuration k is checked against the obstacles where they are now and where they will be
    ``times[k]`` seconds ahead along their velocities (and against the cell).
    """
    return scene.first_conflict(configurations, times, obstacles)


def blocked_end(
    scene: ObstacleScene,
    q_start: np.ndarray,
    q_goal: np.ndarray,
    obstacles: Obstacles,
    arrival_s: float,
) -> str | None:
    """Why no detour can exist, if an end is blocked: "goal" (the waypoint meets an obstacle
    now or at the arrival time) or "start" (the arm stands inside an inflated obstacle); None
    if both ends are free."""
    for t in (0.0, arrival_s):
        if first_conflict(scene, q_goal[None], np.array([t]), obstacles) is not None:
            return "goal"
    if first_conflict(scene, q_start[None], np.zeros(1), obstacles) is not None:
        return "start"
    return None


def _free_way(scene, points, obstacles, seconds_per_rad, counter) -> bool:
    """True if the polyline through ``points`` is collision-free, each sample at its time."""
    elapsed = 0.0
    for a, b in zip(points[:-1], points[1:], strict=True):
        samples = segment_samples(a, b)
        step_s = float(np.max(np.abs(b - a))) * seconds_per_rad / max(len(samples) - 1, 1)
        times = elapsed + step_s * np.arange(len(samples))
        counter[0] += len(samples)
        if first_conflict(scene, samples, times, obstacles) is not None:
            return False
        elapsed = float(times[-1])
    return True


def plan_detour(
    scene: ObstacleScene,
    *,
    q_start: np.ndarray,
    q_goal: np.ndarray,
    obstacles: Obstacles,
    seconds_per_rad: float,
    budget_s: float,
    seed: int,
) -> Detour | None:
    """A collision-free way from q_start to q_goal, or None (an end blocked, see
    `blocked_end`, or no way found within the budget).

    Tries the straight line, then one via configuration from IK (minimum distance, seeded at
    the midpoint and staying close to it), then seeded random via configurations around the
    midpoint at growing spreads, then RRT-Connect in a joint-space box around start and goal
    (edges checked against the obstacles now and where they will be on arrival), shortcut. Each sample is checked against the
    obstacles now and at the time the arm would reach it (``seconds_per_rad`` per rad of the
    largest joint displacement), so a walking operator is met where he will be.

    Args:
        scene: the obstacle scene.
        q_start: the rest configuration (6,), rad.
        q_goal: the routine waypoint to rejoin (6,), rad.
        obstacles: the seen operators with their velocities.
        seconds_per_rad: the time estimate of the motion, s per rad.
        budget_s: wall-clock time after which the search gives up, s.
        seed: seeds the random via configurations.

    Returns:
        The detour, or None.
    """
    deadline = time.perf_counter() + float(budget_s)
    counter = [0]
    q_start, q_goal = np.asarray(q_start, float), np.asarray(q_goal, float)
    arrival_s = float(np.max(np.abs(q_goal - q_start))) * seconds_per_rad
    if blocked_end(scene, q_start, q_goal, obstacles, arrival_s) is not None:
        return None
    if _free_way(scene, [q_start, q_goal], obstacles, seconds_per_rad, counter):
        return Detour(np.stack([q_start, q_goal]), "straight", counter[0])
    middle = 0.5 * (q_start + q_goal)
    if time.perf_counter() > deadline:
        return None
    scene.set_obstacles(obstacles, 0.5 * arrival_s)
    via = scene.ik_via(middle)
    if via is not None and _free_way(
        scene, [q_start, via, q_goal], obstacles, seconds_per_rad, counter
    ):
        return Detour(np.stack([q_start, via, q_goal]), "ik", counter[0])
    rng = np.random.default_rng(seed)
    for spread in _SAMPLE_SPREADS_RAD:
        for _ in range(_SAMPLES_PER_SPREAD):
            if time.perf_counter() > deadline:
                return None
            via = middle + rng.normal(0.0, spread, size=middle.shape)
            if not scene.within_limits(via):
                continue
            if _free_way(scene, [q_start, via, q_goal], obstacles, seconds_per_rad, counter):
                return Detour(np.stack([q_start, via, q_goal]), "sampled", counter[0])
    scene.set_obstacles(obstacles, arrival_s)  # the obstacles now and where they will be
    points = _rrt_connect(scene, q_start, q_goal, rng, deadline, counter)
    if points is None:
        return None
    points = _shortcut(scene, points, rng, counter)
    if not _free_way(scene, points, obstacles, seconds_per_rad, counter):
        return None
    return Detour(np.stack(points), "rrt_connect", counter[0])


def _edge_free(scene: ObstacleScene, a: np.ndarray, b: np.ndarray, counter) -> bool:
    """The segment a-b misses the obstacles as they are posed now in the scene."""
    for q in segment_samples(a, b)[1:]:
        counter[0] += 1
        if scene.collides(q):
            return False
    return True


def _rrt_connect(scene, q_start, q_goal, rng, deadline, counter):
    """RRT-Connect (Kuffner & LaValle 2000) in joint space, in a box around start and goal.

    Returns the polyline start .. goal, or None when the deadline passes.
    """
    low = np.maximum(np.minimum(q_start, q_goal) - _RRT_BOX_RAD, scene._lower)
    high = np.minimum(np.maximum(q_start, q_goal) + _RRT_BOX_RAD, scene._upper)
    trees = [[q_start], [q_goal]]
    parents = [[-1], [-1]]

    def extend(k, target):
        nodes = trees[k]
        i = int(np.argmin([np.max(np.abs(n - target)) for n in nodes]))
        step = target - nodes[i]
        length = np.max(np.abs(step))
        new = target if length <= _RRT_STEP_RAD else nodes[i] + step * (_RRT_STEP_RAD / length)
        if not _edge_free(scene, nodes[i], new, counter):
            return None
        nodes.append(new)
        parents[k].append(i)
        return new

    def branch(k, i):
        out = []
        while i >= 0:
            out.append(trees[k][i])
            i = parents[k][i]
        return out

    k = 0
    while time.perf_counter() < deadline:
        new = extend(k, rng.uniform(low, high))
        if new is not None:
            # Connect: the other tree grows toward the new node until it reaches it or is stopped.
            while True:
                reached = extend(1 - k, new)
                if reached is None:
                    break
                if np.max(np.abs(reached - new)) == 0.0:
                    a = branch(k, len(trees[k]) - 1)
                    b = branch(1 - k, len(trees[1 - k]) - 1)
                    start_side, goal_side = (a, b) if k == 0 else (b, a)
                    return start_side[::-1] + goal_side[1:]
        k = 1 - k
    return None


def _shortcut(scene, points, rng, counter):
    """Drops the vertices between pairs that see each other (random pairs, then greedy)."""
    points = list(points)
    for _ in range(_SHORTCUT_TRIES):
        if len(points) <= 2:
            break
        i, j = sorted(rng.choice(len(points), size=2, replace=False))
        if j - i > 1 and _edge_free(scene, points[i], points[j], counter):
            points = points[: i + 1] + points[j:]
    return points
