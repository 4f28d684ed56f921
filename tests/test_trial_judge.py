"""The judge after the run: bounds, the exact distances it asks for, and the verdicts it gives."""

import dataclasses
import json

import numpy as np
import pytest
from pydrake.geometry import Box, Capsule, Cylinder, Ellipsoid, Sphere
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import BodyIndex, SpatialInertia
from test_trials import SHORT_SLOW, TALL_FAST  # both meet the outstretched arm

from barrierless.diagrams.cell import build_cell
from barrierless.diagrams.simulate import TrialRunner
from barrierless.diagrams.trial_judge import BOUND_SLACK_M, TrialJudge
from barrierless.scenario_loading import load_scenario
from barrierless.systems.batched_kinematics import BodyKinematics
from barrierless.systems.bounding import bounding_segment, inner_segment, segment_distances
from barrierless.systems.separation import SeparationBounds
from barrierless.verification import engine
from barrierless.verification.engine import (
    RunSpec,
    judged_after,
    logged_at_control_period,
    run_trial,
)
from barrierless.verification.judgement import (
    JUDGED_AFTER_SIGNALS,
    judge_trial,
    settle_separation,
)

KINEMATIC = "{perception: ground_truth, station: {arm: kinematic}, duration: 3.0}"


# Both meet the outstretched arm of worst_case_approach (contact while it moves).
WALKERS = [TALL_FAST, SHORT_SLOW]


def test_segment_distances_match_a_dense_search():
    rng = np.random.default_rng(0)
    ends = rng.normal(size=(400, 4, 3))
    ends[:100, 1] = ends[:100, 0]  # the first segment a point
    ends[100:200, 3] = ends[100:200, 2]  # the second a point
    ends[200:250, 1] = ends[200:250, 0] + 0.7 * (ends[200:250, 3] - ends[200:250, 2])  # parallel
    found = segment_distances(ends[:, 0], ends[:, 1], ends[:, 2], ends[:, 3])
    s = np.linspace(0.0, 1.0, 601)[:, None]
    for (p1, q1, p2, q2), d in zip(ends, found, strict=True):
        dense = np.linalg.norm((p1 + s * (q1 - p1))[:, None] - (p2 + s * (q2 - p2))[None], axis=2)
        assert dense.min() - 5e-4 <= d <= dense.min() + 1e-12


def _inside(shape, p) -> bool:
    """Whether the point p (in the shape's frame) lies in the shape (1e-12 m of slack)."""
    x, y, z = p
    if isinstance(shape, Sphere):
        return np.linalg.norm(p) <= shape.radius() + 1e-12
    if isinstance(shape, Capsule):
        h = shape.length() / 2
        return np.linalg.norm([x, y, z - np.clip(z, -h, h)]) <= shape.radius() + 1e-12
    if isinstance(shape, Cylinder):
        return np.hypot(x, y) <= shape.radius() + 1e-12 and abs(z) <= shape.length() / 2 + 1e-12
    if isinstance(shape, Box):
        half = np.array([shape.width(), shape.depth(), shape.height()]) / 2
        return bool(np.all(np.abs(p) <= half + 1e-12))
    a, b, c = shape.a(), shape.b(), shape.c()
    return (x / a) ** 2 + (y / b) ** 2 + (z / c) ** 2 <= 1 + 1e-12


@pytest.mark.parametrize(
    "shape",
    [
        Sphere(0.1),
        Capsule(0.04, 0.24),
        Cylinder(0.05, 0.12),  # long: axis shortened by the radius at either end
        Cylinder(0.064, 0.086),  # short: a sphere at the centre
        Box(0.065, 0.12, 0.091),
        Ellipsoid(0.05, 0.08, 0.12),
    ],
    ids=lambda shape: type(shape).__name__,
)
def test_the_inner_swept_sphere_lies_in_the_shape_and_the_bounding_one_holds_it(shape):
    rng = np.random.default_rng(1)
    X_FG = RigidTransform(RollPitchYaw(0.3, -0.5, 1.1), [0.1, -0.2, 0.3])
    X_GF = X_FG.inverse()
    a, b, r = inner_segment(shape, X_FG)
    A, B, R = bounding_segment(shape, X_FG)
    directions = rng.normal(size=(3000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    # Points of the inner swept sphere (its surface included) are in the shape.
    points = a + rng.uniform(size=(3000, 1)) * (b - a) + r * directions
    assert all(_inside(shape, X_GF.multiply(p)) for p in points)
    # Points of the shape are in the bounding swept sphere.
    extent = R + np.linalg.norm(B - A)
    samples = X_FG.translation() + rng.uniform(-extent, extent, size=(20000, 3))
    inside = [p for p in samples if _inside(shape, X_GF.multiply(p))]
    assert len(inside) > 100
    gaps = segment_distances(np.array(inside), np.array(inside), A, B)
    assert np.all(gaps <= R + 1e-12)


def _judged(separation, moving, S_p):
    """What judge_trial reads of a separation series."""
    margin = np.where(moving, separation - S_p, np.inf)
    return (
        separation.min(),
        int(np.argmin(separation)),
        separation[moving].min() if moving.any() else np.inf,
        margin.min(),
        (separation < S_p) & moving,
    )


@pytest.mark.parametrize("ties", [False, True], ids=["distinct", "ties"])
def test_settling_gives_the_exact_series_verdict_from_fewer_exact_values(ties):
    rng = np.random.default_rng(2 + ties)
    asked = 0
    for _ in range(200):
        T = int(rng.integers(5, 400))
        exact = 0.6 + np.cumsum(rng.normal(scale=0.02, size=T))
        if ties:
            exact = np.round(exact, 2)  # many samples share the least value
        lower = exact - rng.uniform(0.0, 0.05, size=T)
        upper = exact + rng.uniform(0.0, 0.05, size=T)
        moving = rng.uniform(size=T) < 0.7
        S_p = 0.6 + rng.normal(scale=0.1, size=T)
        queries = []

        def ask(k, exact=exact, queries=queries):
            queries.append(k)
            return float(exact[k])

        settled = settle_separation(SeparationBounds(lower, upper, ask), moving, S_p)
        got, want = _judged(settled, moving, S_p), _judged(exact, moving, S_p)
        assert got[:4] == want[:4]
        np.testing.assert_array_equal(got[4], want[4])
        assert len(set(queries)) == len(queries)  # nothing asked twice
        asked += len(queries) / T
    assert asked / 200 < 0.5


def test_settling_asks_every_sample_whose_bounds_say_nothing():
    T = 6
    queries = []
    bounds = SeparationBounds(
        np.full(T, -np.inf), np.full(T, np.inf), lambda k: queries.append(k) or 1.0 + k
    )
    settled = settle_separation(bounds, np.ones(T, bool), np.full(T, 0.5))
    np.testing.assert_array_equal(settled, 1.0 + np.arange(T))
    assert sorted(queries) == list(range(T))


def test_body_kinematics_match_the_plant_and_refuse_a_free_body():
    cell = build_cell(load_scenario("worst_case_approach", scenario_text=KINEMATIC))
    plant = cell.plant
    kinematics = BodyKinematics(plant)  # checks itself against the plant at random positions
    rng = np.random.default_rng(4)
    q = rng.uniform(-np.pi, np.pi, size=(5, plant.num_positions()))
    poses = kinematics.poses(q)
    context = plant.CreateDefaultContext()
    for row in range(len(q)):
        plant.SetPositions(context, q[row])
        for body_index, X in poses.items():
            body = plant.get_body(BodyIndex(body_index))
            X_WB = plant.EvalBodyPoseInWorld(context, body).GetAsMatrix4()
            np.testing.assert_allclose(X[row], X_WB, atol=1e-12)
    free = MultibodyPlant(0.0)
    free.AddRigidBody("loose", SpatialInertia.SolidSphereWithMass(1.0, 0.1))
    free.Finalize()
    with pytest.raises(ValueError, match="not supported"):
        BodyKinematics(free)


@pytest.mark.parametrize("slots", [2, 3], ids=["every slot walks", "one slot parked"])
def test_the_judge_gives_the_monitors_separation_bit_for_bit(slots):
    scenario = logged_at_control_period(
        load_scenario("worst_case_approach", scenario_text=KINEMATIC)
    )
    cell = build_cell(scenario, max_operators=slots)
    log = TrialRunner(cell).run(operators=WALKERS)
    assert log.separation.min() < 0.0  # contact: the judge must see it as the monitor did
    judge = TrialJudge(cell.scenario, num_slots=slots)
    bounds = judge.separation_bounds(log)
    exact = np.array([bounds.exact(k) for k in range(len(log.times))])
    np.testing.assert_array_equal(exact, log.separation)
    inner = slice(1, None)  # sample 0: the monitor has not run yet (inf)
    assert np.all(bounds.lower[inner] <= log.separation[inner])
    assert np.all(log.separation[inner] <= bounds.upper[inner])
    assert np.median(bounds.upper[inner] - bounds.lower[inner]) < 0.08
    assert bounds.unlogged == np.inf  # 3 s: the last sample holds the monitor's last update
    # A run that ends between two samples: the monitor's last update is in no sample.
    short = TrialRunner(cell).run(operators=WALKERS, duration=1.004)
    assert short.times[-1] < short.simulated_s
    unlogged = judge.separation_bounds(short).unlogged
    assert unlogged < short.separation.min()  # they are still closing in
    assert short.min_separation == unlogged
    # Judging needs the samples at the control period.
    fine = TrialRunner(
        build_cell(
            load_scenario("worst_case_approach", scenario_text=KINEMATIC), max_operators=slots
        )
    )
    with pytest.raises(ValueError, match="control period"):
        judge.separation_bounds(fine.run(operators=WALKERS, duration=0.5))


def _crouching(walker, crouch):
    """The walker, crouching by ``crouch`` of his height during a 2 s pause at his last
    waypoint."""
    end = dataclasses.replace(walker.path[-1], pause=2.0, crouch=crouch * walker.height)
    return dataclasses.replace(walker, path=[*walker.path[:-1], end])


def test_the_judge_follows_a_crouching_operator_bit_for_bit():
    """A crouch lowers the operator's frame (the head top and the whole body): the monitor's
    SceneGraph and the judge's bounds and exact values must see the same lowered operator."""
    scenario = logged_at_control_period(
        load_scenario("worst_case_approach", scenario_text=KINEMATIC)
    )
    cell = build_cell(scenario, max_operators=2)
    runner = TrialRunner(cell)
    standing = runner.run(operators=[_crouching(w, 0.0) for w in WALKERS])
    log = runner.run(operators=[_crouching(w, 0.5) for w in WALKERS])
    heights = log.operator_states[:, :2, 2]
    np.testing.assert_allclose(heights.min(axis=0), [1.95 / 2, 1.50 / 2])
    np.testing.assert_array_equal(standing.operator_states[:, :2, 2].min(axis=0), [1.95, 1.50])
    crouched = (heights < [1.95 - 0.3, 1.50 - 0.3]).any(axis=1)
    # The monitor saw them lower: the least distance changed while they were down.
    changed = np.abs(log.separation[1:] - standing.separation[1:])[crouched[:-1]]
    assert changed.max() > 0.05
    judge = TrialJudge(cell.scenario, num_slots=2)
    bounds = judge.separation_bounds(log)
    exact = np.array([bounds.exact(k) for k in range(len(log.times))])
    np.testing.assert_array_equal(exact, log.separation)
    inner = slice(1, None)
    assert np.all(bounds.lower[inner] <= log.separation[inner])
    assert np.all(log.separation[inner] <= bounds.upper[inner])
    assert np.median(bounds.upper[inner] - bounds.lower[inner]) < 0.08


def test_a_cell_judged_after_its_runs_gives_the_monitors_verdicts():
    text = (
        "{perception: ground_truth, station: {arm: kinematic}, "
        "verification: {operators_max: 2, dwell_range: [0.2, 0.5]}}"
    )
    spec = RunSpec.from_scenario(
        load_scenario("worst_case_approach", scenario_text=text), seed=11, duration=2.5
    )
    after = engine.worker_cell(spec.scenario_yaml, slots=1, judge="after")
    assert after.runner.cell.monitor is None and after.judge is not None
    assert sorted(after.runner.cell.loggers) == sorted(JUDGED_AFTER_SIGNALS)
    violated = 0
    for index in range(8):
        by_monitor = run_trial(spec, index, judge="monitor")["verdict"]
        by_judge = run_trial(spec, index, judge="after")
        assert json.dumps(by_judge["verdict"]) == json.dumps(by_monitor)
        violated += any(by_monitor["violations"].values())
        assert run_trial(spec, index)["verdict"] == by_judge["verdict"]  # auto: after
    assert violated >= 2  # the verdicts compared hold violations, not only clean trials
    engine.forget_cells()


def test_only_the_kinematic_arm_is_judged_after_its_runs():
    kinematic = load_scenario("worst_case_approach", scenario_text=KINEMATIC)
    dynamic = dataclasses.replace(
        kinematic, station=dataclasses.replace(kinematic.station, arm="dynamic")
    )
    kinematic_judged = logged_at_control_period(kinematic)
    assert judged_after(kinematic_judged) and not judged_after(kinematic_judged, "monitor")
    assert not judged_after(logged_at_control_period(dynamic))
    with pytest.raises(ValueError, match="kinematic arm"):
        judged_after(dynamic, "after")
    with pytest.raises(ValueError, match="must be one of"):
        judged_after(kinematic, "later")
    # The trial judge pairs samples as the monitor did only at the control period.
    assert kinematic.rates.log_period != kinematic.rates.control_period
    assert not judged_after(kinematic)
    with pytest.raises(ValueError, match="control period"):
        judged_after(kinematic, "after")
    assert judged_after(logged_at_control_period(kinematic))


def _scene_distance(shape_a, X_WA, shape_b, X_WB) -> float:
    """SceneGraph's signed distance of two shapes posed in the world."""
    from pydrake.geometry import GeometryInstance, ProximityProperties, SceneGraph
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    scene_graph = builder.AddSystem(SceneGraph())
    source = scene_graph.RegisterSource("shapes")
    ids = []
    for name, shape, X in (("a", shape_a, X_WA), ("b", shape_b, X_WB)):
        instance = GeometryInstance(X, shape, name)
        instance.set_proximity_properties(ProximityProperties())
        ids.append(scene_graph.RegisterAnchoredGeometry(source, instance))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    return query.ComputeSignedDistancePairClosestPoints(ids[0], ids[1]).distance


@pytest.mark.parametrize(
    "robot_shape",
    [Capsule(0.04, 0.24), Cylinder(0.05, 0.12), Box(0.065, 0.12, 0.091), Sphere(0.06)],
    ids=lambda shape: type(shape).__name__,
)
@pytest.mark.parametrize("other_shape", [Cylinder(0.22, 1.4), Sphere(0.11)], ids=["body", "head"])
def test_witness_points_bound_scene_graphs_distance_from_both_sides(robot_shape, other_shape):
    """What the trial judge's tight bounds rest on: for a robot shape at any pose and an
    operator's upright body or head, the witness-point bounds hold SceneGraph's distance."""
    from barrierless.systems.bounding import shape_kind, witness_bounds

    rng = np.random.default_rng(7)
    kind, dims = shape_kind(robot_shape)
    other_kind, other_dims = shape_kind(other_shape)
    gaps, errors = [], []
    for _ in range(60):
        X_WG = RigidTransform(
            RollPitchYaw(*rng.uniform(-np.pi, np.pi, 3)), rng.uniform(-0.6, 0.6, 3)
        )
        centre = np.array([0.0, 0.0, 0.7]) + rng.uniform(-0.4, 0.4, 3) * [0.0, 0.0, 1.0]
        X_WO = RigidTransform(centre)
        # A point of the other shape near the robot shape: its axis point at the shape's height.
        near = np.array(
            [
                [
                    0.0,
                    0.0,
                    np.clip(
                        X_WG.translation()[2], centre[2] - other_dims[1], centre[2] + other_dims[1]
                    ),
                ]
            ]
        )
        lower, upper = witness_bounds(
            (
                np.array([kind]),
                dims[None],
                X_WG.rotation().matrix()[None],
                X_WG.translation()[None],
            ),
            (np.array([other_kind]), other_dims[None], centre[None]),
            near,
        )
        exact = _scene_distance(robot_shape, X_WG, other_shape, X_WO)
        # SceneGraph's distance to a cylinder comes from an iterative (GJK) solve, here up to
        # 1.6e-5 m above the true one: the judge's bounds carry BOUND_SLACK_M (1 mm) each side.
        assert lower[0] - 1e-4 <= exact <= upper[0] + 1e-4, (lower, exact, upper)
        errors.append(max(lower[0] - exact, exact - upper[0], 0.0))
        if exact > 0.05:
            gaps.append(upper[0] - lower[0])
    assert gaps and np.median(gaps) < 0.02  # tight where the shapes stand apart
    assert max(errors) < BOUND_SLACK_M / 10


def test_the_bounds_hold_on_default_cell_trials_where_a_pairs_bounds_meet():
    """Trials of the default cell (seed 1, the 3,000-trial run's spec) in which the closest
    pair's lower and upper bounds coincide up to rounding: a pruning without the slack dropped
    that pair and raised the sample's lower bound 6.5 mm over the true distance, which changed
    10 of 3,000 verdicts (least separation by 1 mm, its time, a margin). Every sample's bounds
    must hold the monitor's value."""
    text = (
        "{perception: surrogate, station: {arm: kinematic}, perception_config: "
        "{surrogate: package://barrierless/perception_surrogate_heldout.json}}"
    )
    spec = RunSpec.from_scenario(load_scenario("two_operators", scenario_text=text), seed=1)
    routine = engine.worker_cell(spec.scenario_yaml, slots=1, judge="monitor")
    for index in (556, 1043):
        trial = engine.draw_trial(
            spec, index, routine_period=routine.routine_period, p_base_xy=routine.p_WBase[:2]
        )
        slots = len(trial.operators)
        monitored = engine.worker_cell(
            spec.scenario_yaml, slots=slots, every_signal=True, judge="monitor"
        )
        log = monitored.runner.run(
            operators=trial.operators, seed=trial.noise_seed, duration=spec.duration
        )
        judge = TrialJudge(monitored.runner.cell.scenario, num_slots=slots)
        bounds = judge.separation_bounds(log)
        inner = slice(1, None)
        assert np.all(bounds.lower[inner] <= log.separation[inner]), index
        assert np.all(log.separation[inner] <= bounds.upper[inner]), index
    engine.forget_cells()


def test_a_cell_without_a_monitor_refuses_to_log_a_separation():
    scenario = load_scenario("worst_case_approach", scenario_text=KINEMATIC)
    with pytest.raises(ValueError, match="'separation'.*choose from"):
        build_cell(scenario, separation_monitor=False, logged_signals=["separation"])
    cell = build_cell(scenario, separation_monitor=False)  # default: every signal it has
    assert cell.monitor is None and "separation" not in cell.loggers
    assert "plant_positions" in cell.loggers
    log = TrialRunner(cell).run(operators=WALKERS[:1], duration=0.5)
    assert log.separation is None and log.min_separation == np.inf
    with pytest.raises(ValueError, match="no separation and no bounds"):
        judge_trial(log, p_WBase=cell.p_WBase)
