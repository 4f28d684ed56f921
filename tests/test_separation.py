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

    def __init__(self, rng, *, robot_frames=5, operators=3, slots_reversed=False):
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
                # Reversed: slot 0 holds the geometry registered last (highest ids).
                operator_geometry_ids=operator_ids[::-1] if slots_reversed else operator_ids,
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


@pytest.mark.parametrize("scene_phase", [False, True], ids=["python", "scene_graph"])
def test_a_tie_goes_to_the_first_operator_as_in_the_pair_loop(scene_phase):
    """By the Python broad phase and by SceneGraph's (open_scene_broad_phase). The slots are
    given in reverse registration order, so that SceneGraph's own order of the tied pairs is
    not the reference's: the tie rule, not the query's order, must pick slot 0."""
    rng = np.random.default_rng(3)
    scene = _Scene(rng, robot_frames=2, operators=2, slots_reversed=True)
    # Two operator slots with the same geometry at the same pose: equal distances.
    for frame in scene.frames["operator"]:
        for geometry in scene.scene_graph.model_inspector().GetGeometries(frame):
            scene.scene_graph.ChangeShape(
                scene.sg_context, scene.sources["operator"], geometry, Sphere(0.1), RigidTransform()
            )
    if scene_phase:
        assert _open_scene(scene, rng)
    same = RigidTransform([0.3, 0.1, 0.0])
    for _ in range(20):
        scene.pose("robot", [_random_pose(rng, 0.3) for _ in scene.frames["robot"]])
        scene.pose("operator", [same, same])
        query = scene.query()
        found = scene.monitor.search(query, scene.monitor_context)
        assert (found.distance, found.operator) == scene.monitor.reference_separation(query)
        assert found.operator == 0
        # SceneGraph answers in one call; the Python broad phase queries both tied pairs.
        assert found.exact_queries == 1 if scene_phase else found.exact_queries >= 2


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
        # The kinematic arm's cell searches with SceneGraph's broad phase (its plant does not
        # step again); the dynamic arm's never.
        assert cell.open_judge_broad_phase(context) == (arm == "kinematic")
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


def _open_scene(scene, rng):
    """The _Scene's monitor on SceneGraph's broad phase (nothing in it computes contact),
    posed at random first (the check of the clearance reads the poses)."""
    scene.pose("robot", [_random_pose(rng, 0.6) for _ in scene.frames["robot"]])
    scene.pose("operator", [_random_pose(rng, 1.0) for _ in scene.frames["operator"]])
    return scene.monitor.open_scene_broad_phase(scene.context, scene.scene_graph, clearance=-np.inf)


def test_scene_broad_phase_equals_the_pair_loop_on_random_poses():
    """SceneGraph's broad phase (the monitor's pairs alone unfiltered) gives the pair loop's
    distance and operator, from far apart to interpenetrating, ties included."""
    rng = np.random.default_rng(17)
    for scene_index in range(3):
        scene = _Scene(rng)
        assert _open_scene(scene, rng)
        candidates = scene.query().inspector().GetCollisionCandidates()
        assert len(candidates) == scene.monitor.num_pairs
        last = np.inf
        for step in range(150):
            spread = 2.0 * (1.0 - step / 150) + 0.05
            scene.pose("robot", [_random_pose(rng, 0.6) for _ in scene.frames["robot"]])
            scene.pose("operator", [_random_pose(rng, spread) for _ in scene.frames["operator"]])
            query = scene.query()
            # The update's hint (the last least distance) may be far off: random poses jump.
            scene.monitor_context.get_mutable_discrete_state().get_mutable_vector().SetAtIndex(
                0, last
            )
            found = scene.monitor.search(query, scene.monitor_context)
            assert (found.distance, found.operator) == brute_force_separation(
                query, scene.monitor.pairs
            ), (scene_index, step)
            assert found.exact_queries == 1
            last = found.distance if step % 7 else 5.0 * rng.random()


def test_scene_broad_phase_is_not_opened_within_the_clearance():
    rng = np.random.default_rng(5)
    scene = _Scene(rng, robot_frames=3, operators=2)
    scene.pose("robot", [_random_pose(rng, 0.3) for _ in scene.frames["robot"]])
    scene.pose("operator", [_random_pose(rng, 0.3) for _ in scene.frames["operator"]])
    least = scene.monitor.search(scene.query()).distance
    assert not scene.monitor.open_scene_broad_phase(
        scene.context, scene.scene_graph, clearance=least
    )
    # Nothing changed: every pair is still a candidate, the Python broad phase searches.
    assert scene.monitor.search(scene.query(), scene.monitor_context).exact_queries >= 1
    assert len(scene.query().inspector().GetCollisionCandidates()) > scene.monitor.num_pairs


def test_the_cells_judge_clearance_exceeds_one_control_step_of_the_arm():
    """JUDGE_CLEARANCE_M covers how far any robot point can move in one control period at the
    joint speed limits (the kinematic plant's one step at t = 0 sees the arm one command on)."""
    from barrierless.diagrams.cell import JUDGE_CLEARANCE_M

    scenario = load_scenario(
        "worst_case_approach", scenario_text="{duration: 1.0, station: {arm: kinematic}}"
    )
    cell = build_cell(scenario)
    runner = TrialRunner(cell)
    context = runner.simulator.get_mutable_context()
    cell.set_trial(context, seed=0)
    runner.simulator.Initialize()
    query = cell.monitor.get_input_port().Eval(cell.monitor.GetMyContextFromRoot(context))
    inspector = query.inspector()
    reach = 0.0
    for _, _, robot_id in cell.monitor.pairs:
        X_WG = query.GetPoseInWorld(robot_id)
        a, b, radius = bounding_segment(inspector.GetShape(robot_id), X_WG)
        for end in (a, b):
            reach = max(reach, np.linalg.norm(end - cell.p_WBase) + radius)
    assert 0.5 < reach < 1.0
    # Every joint axis passes through the robot: a point lies within twice the reach of it.
    step = scenario.rates.control_period * np.sum(cell.arm_velocity_limits) * 2.0 * reach
    assert step < JUDGE_CLEARANCE_M - 0.1  # the fingers move millimetres a step


@pytest.mark.parametrize("start_y", [-2.0, -0.7])
def test_the_kinematic_cell_judges_by_scene_graph_unless_someone_starts_close(start_y):
    """A trial of the kinematic cell (TrialRunner.run) opens SceneGraph's broad phase when the
    walker starts far away and keeps the Python broad phase when it starts within the
    clearance; either way the log's separation is the Python broad phase's, bit for bit, the
    walker reaching the arm (contact: the plant, past its one step, computes nothing). The
    next trial's reset restores the model's collision filters."""
    scenario = load_scenario(
        "worst_case_approach", scenario_text="{duration: 2.5, station: {arm: kinematic}}"
    )
    cell = build_cell(scenario, max_operators=2)
    runner = TrialRunner(cell)
    context = runner.simulator.get_mutable_context()
    walkers = [
        Operator(
            name="w0",
            height=1.8,
            body_radius=0.22,
            start_time=0.0,
            path=[PathPoint(xy=[0.0, start_y], speed=1.6), PathPoint(xy=[0.0, -0.45], pause=2.0)],
        )
    ]
    opened = []
    original = cell.open_judge_broad_phase

    def spy(root_context):
        opened.append(original(root_context))
        return opened[-1]

    cell.open_judge_broad_phase = spy
    log = runner.run(operators=walkers, seed=0)
    cell.open_judge_broad_phase = lambda root_context: False
    python_phase = runner.run(operators=walkers, seed=0)
    assert opened == [start_y < -1.0]
    assert log.min_separation < 0.0
    np.testing.assert_array_equal(log.separation, python_phase.separation)
    # Reset for a new trial: the operator-robot pairs are filtered again.
    cell.set_trial(context, operators=walkers, seed=0)
    query = cell.monitor.get_input_port().Eval(cell.monitor.GetMyContextFromRoot(context))
    candidates = {frozenset(pair) for pair in query.inspector().GetCollisionCandidates()}
    assert not {frozenset((o, r)) for _, o, r in cell.monitor.pairs} & candidates
