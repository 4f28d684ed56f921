"""The SeparationMonitor's broad-phase search equals the pair-by-pair reference, exactly."""

import numpy as np
import pytest
from pydrake.geometry import (
    Box,
    Capsule,
    Cylinder,
    Ellipsoid,
    FramePoseVector,
    GeometryFrame,
    GeometryInstance,
    ProximityProperties,
    SceneGraph,
    Sphere,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import DiagramBuilder

from barrierless.diagrams.cell import build_cell
from barrierless.diagrams.simulate import TrialRunner
from barrierless.scenario import Operator, PathPoint
from barrierless.scenario_loading import load_scenario
from barrierless.systems.bounding import bounding_segment, point_segment_distances
from barrierless.systems.separation import SeparationMonitor, brute_force_separation


def _random_pose(rng, spread):
    return RigidTransform(
        RollPitchYaw(rng.uniform(-np.pi, np.pi, 3)), rng.uniform(-1, 1, 3) * spread
    )


def _random_shape(rng):
    kind = rng.integers(5)
    size = rng.uniform(0.02, 0.3, 3)
    return [
        Sphere(size[0]),
        Cylinder(size[0], 2 * size[1]),
        Capsule(size[0], 2 * size[1]),
        Box(*(2 * size)),
        Ellipsoid(*size),
    ][kind]


class _Scene:
    """A SceneGraph with a 'robot' and 'operator' source of random primitives on random frames,
    their frame poses fixed on the pose ports, and a SeparationMonitor on the query port."""

    def __init__(self, rng, *, robot_frames=5, operators=3):
        builder = DiagramBuilder()
        self.scene_graph = builder.AddSystem(SceneGraph())
        self.sources, self.frames = {}, {}
        robot_ids, operator_ids = [], []
        for name, count in (("robot", robot_frames), ("operator", operators)):
            source = self.scene_graph.RegisterSource(name)
            self.sources[name], self.frames[name] = source, []
            for f in range(count):
                frame = self.scene_graph.RegisterFrame(source, GeometryFrame(f"{name}_{f}"))
                self.frames[name].append(frame)
                ids = []
                for g in range(1 + rng.integers(3)):
                    instance = GeometryInstance(
                        _random_pose(rng, 0.2), _random_shape(rng), f"{name}_{f}_{g}"
                    )
                    instance.set_proximity_properties(ProximityProperties())
                    ids.append(self.scene_graph.RegisterGeometry(source, frame, instance))
                (robot_ids.extend if name == "robot" else operator_ids.append)(ids)
        self.monitor = builder.AddSystem(
            SeparationMonitor(
                operator_geometry_ids=operator_ids,
                robot_geometry_ids=robot_ids,
                update_period=0.008,
            )
        )
        builder.Connect(self.scene_graph.get_query_output_port(), self.monitor.get_input_port())
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self.sg_context = self.scene_graph.GetMyContextFromRoot(self.context)
        self.monitor_context = self.monitor.GetMyContextFromRoot(self.context)

    def pose(self, name, poses):
        vector = FramePoseVector()
        for frame, X in zip(self.frames[name], poses, strict=True):
            vector.set_value(frame, X)
        self.scene_graph.get_source_pose_port(self.sources[name]).FixValue(self.sg_context, vector)

    def query(self):
        return self.monitor.get_input_port().Eval(self.monitor_context)


def test_broad_phase_equals_the_pair_loop_on_random_poses():
    rng = np.random.default_rng(7)
    queries = pairs = 0
    for scene_index in range(4):
        scene = _Scene(rng)
        for step in range(150):
            # From far apart to interpenetrating: the spread shrinks over the steps.
            spread = 2.0 * (1.0 - step / 150) + 0.05
            if step % 10 == 5:
                # Shapes changed in the Context (as a trial resizes operators) are followed.
                name = ("robot", "operator")[step % 20 // 10]
                frame = scene.frames[name][rng.integers(len(scene.frames[name]))]
                geometry = scene.scene_graph.model_inspector().GetGeometries(frame)[0]
                bigger = Capsule(rng.uniform(0.2, 0.5), rng.uniform(0.5, 1.5))
                scene.scene_graph.ChangeShape(
                    scene.sg_context, scene.sources[name], geometry, bigger
                )
            scene.pose("robot", [_random_pose(rng, 0.6) for _ in scene.frames["robot"]])
            scene.pose("operator", [_random_pose(rng, spread) for _ in scene.frames["operator"]])
            query = scene.query()
            found = scene.monitor.search(query)
            assert (found.distance, found.operator) == brute_force_separation(
                query, scene.monitor.pairs
            ), (scene_index, step)
            queries += found.exact_queries
            pairs += scene.monitor.num_pairs
    assert queries < pairs / 3  # it does prune


def test_broad_phase_equals_the_pair_loop_with_one_operator():
    # The monitor searches from one operator on (no pair loop below some pair count).
    rng = np.random.default_rng(5)
    for _ in range(3):
        scene = _Scene(rng, robot_frames=6, operators=1)
        for step in range(100):
            scene.pose("robot", [_random_pose(rng, 0.6) for _ in scene.frames["robot"]])
            scene.pose("operator", [_random_pose(rng, 1.5 * (1.0 - step / 100) + 0.05)])
            query = scene.query()
            assert scene.monitor.current_separation(query) == brute_force_separation(
                query, scene.monitor.pairs
            ), step


def test_a_tie_goes_to_the_first_operator_as_in_the_pair_loop():
    rng = np.random.default_rng(3)
    scene = _Scene(rng, robot_frames=2, operators=2)
    # Two operator slots with the same geometry at the same pose: equal distances.
    for frame in scene.frames["operator"]:
        for geometry in scene.scene_graph.model_inspector().GetGeometries(frame):
            scene.scene_graph.ChangeShape(
                scene.sg_context, scene.sources["operator"], geometry, Sphere(0.1), RigidTransform()
            )
    same = RigidTransform([0.3, 0.1, 0.0])
    for _ in range(20):
        scene.pose("robot", [_random_pose(rng, 0.3) for _ in scene.frames["robot"]])
        scene.pose("operator", [same, same])
        query = scene.query()
        found = scene.monitor.search(query)
        assert (found.distance, found.operator) == scene.monitor.reference_separation(query)
        assert found.operator == 0


def test_bounds_contain_their_shapes():
    rng = np.random.default_rng(11)
    for _ in range(200):
        shape, X_FG = _random_shape(rng), _random_pose(rng, 0.5)
        a, b, radius = bounding_segment(shape, X_FG)
        # Points on the shape's surface (its own support points along random directions).
        directions = rng.normal(size=(50, 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        surface = X_FG.multiply(_support_points(shape, directions).T).T
        distance = point_segment_distances(surface, a[None], b[None])[0]
        assert np.all(distance <= radius + 1e-12)
    assert bounding_segment(Box(0.2, 0.4, 0.6), RigidTransform()) is not None


def _support_points(shape, directions):
    if isinstance(shape, Sphere):
        return shape.radius() * directions
    if isinstance(shape, Ellipsoid):
        axes = np.array([shape.a(), shape.b(), shape.c()])
        return axes * directions
    if isinstance(shape, Box):
        half = np.array([shape.width(), shape.depth(), shape.height()]) / 2
        return half * np.sign(directions)
    r, half = shape.radius(), shape.length() / 2
    rim = r * directions[:, :2] / np.linalg.norm(directions[:, :2], axis=1, keepdims=True)
    z = half * np.sign(directions[:, 2:])
    if isinstance(shape, Capsule):
        return np.hstack([np.zeros((len(z), 2)), z]) + r * directions
    return np.hstack([rim, z])


@pytest.mark.parametrize("arm", ["kinematic", "dynamic"])
def test_cell_separation_equals_the_pair_loop_at_every_step(arm):
    """Walkers reach the arm (contact included) and a third slot stands parked; then a trial
    with other shapes (the bounds follow the resized geometry)."""
    scenario = load_scenario(
        "worst_case_approach", scenario_text=f"{{duration: 3.0, station: {{arm: {arm}}}}}"
    )
    cell = build_cell(scenario, max_operators=3)
    runner = TrialRunner(cell)
    simulator = runner.simulator
    context = simulator.get_mutable_context()
    monitor_context = cell.monitor.GetMyContextFromRoot(context)
    least = np.inf
    for height, radius in ((1.50, 0.18), (1.95, 0.26)):
        walkers = [
            Operator(
                name=f"w{k}",
                height=height,
                body_radius=radius,
                start_time=0.0,
                path=[PathPoint(xy=[x, -2.0], speed=2.0), PathPoint(xy=[x, -0.45], pause=2.0)],
            )
            for k, x in enumerate((0.0, 0.35))
        ]
        cell.set_trial(context, operators=walkers, seed=0)
        simulator.Initialize()
        for step in range(1, 250):
            simulator.AdvanceTo(step * 0.008 + 0.004)
            query = cell.monitor.get_input_port().Eval(monitor_context)
            # The bounds stored at Initialize, as the monitor's update uses them.
            found = cell.monitor.search(query, monitor_context)
            assert (found.distance, found.operator) == cell.monitor.reference_separation(query)
            assert found.exact_queries <= cell.monitor.num_pairs * 2 // 3  # parked: no query
            assert cell.monitor.current_separation(query, monitor_context) == (
                found.distance,
                found.operator,
            )
            least = min(least, found.distance)
    assert least < 0.0  # the walkers did reach the arm
