"""The avoidance mode: conflict checks, detours and their splices, no detour -> stop, a whole run."""

import json

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from barrierless.apps import cli
from barrierless.diagrams.cell import build_cell
from barrierless.diagrams.safety_controller import robot_model
from barrierless.diagrams.simulate import TrialRunner
from barrierless.scenario import ScenarioError
from barrierless.scenario_loading import load_scenario
from barrierless.systems.avoidance_planning import (
    Obstacles,
    ObstacleScene,
    first_conflict,
    plan_detour,
    segment_samples,
)
from barrierless.systems.avoidance_replanner import OFFERED, RUN
from barrierless.systems.supervisor import ModeSupervisor
from barrierless.zone_names import Zone

RADIUS = 0.35  # seen radius 0.25 + margin 0.1
# Beside the table at +x: between above-pick and above-place the arm's straight move passes it.
BESIDE_XY = [0.75, 0.0]
STILL = (
    "{mode: avoidance, perception: ground_truth, duration: 8, "
    "avoidance_mode: {red: 1.0, yellow: 1.0}, "
    "operators: [{name: still, path: [{xy: %s}]}]}"
)


@pytest.fixture(scope="module")
def model():
    return robot_model(load_scenario(None))


@pytest.fixture(scope="module")
def scene():
    return ObstacleScene(
        directives_url=load_scenario(None).directives_file, num_slots=1, radius=RADIUS
    )


def _obstacles(xy, velocity=(0.0, 0.0), present=True):
    return Obstacles(
        xy=np.array([xy], float),
        velocity=np.array([velocity], float),
        height=np.array([1.75]),
        present=np.array([present]),
    )


def test_conflict_check_sees_an_obstacle_now_and_where_it_walks_to(scene, model):
    # The straight move from above pick to above place swings past x = 0.75 m.
    q = segment_samples(model.q_waypoints[3], model.q_waypoints[4])
    times = np.zeros(len(q))
    assert first_conflict(scene, q, times, _obstacles([2.0, 0.0])) is None
    assert first_conflict(scene, q, times, _obstacles(BESIDE_XY, present=False)) is None
    beside = first_conflict(scene, q, times, _obstacles(BESIDE_XY))
    assert beside is not None and 0 < beside < len(q) - 1  # both ends clear, the middle not
    # Walking from 2 m toward the table at 1.25 m/s: no conflict now, the same one 1 s ahead.
    walker = _obstacles([2.0, 0.0], velocity=(-1.25, 0.0))
    assert first_conflict(scene, q, times, walker) is None
    assert first_conflict(scene, q, np.ones(len(q)), walker) == beside


def test_the_conflict_check_is_the_pose_then_query_loop(model):
    """`first_conflict` poses every configuration's obstacles and arm in one write; its answer
    is that of the loop it replaced (set_obstacles at the configuration's time, then
    collides), for people present or absent, standing or walking, with or without the table's
    walk limit, and it leaves the scene posed as that loop does."""
    directives = load_scenario(None).directives_file
    fast = ObstacleScene(directives_url=directives, num_slots=3, radius=RADIUS)
    reference = ObstacleScene(directives_url=directives, num_slots=3, radius=RADIUS)
    rng = np.random.default_rng(11)
    q = segment_samples(model.q_waypoints[3], model.q_waypoints[4])
    answers = set()
    for _ in range(30):
        angle, radius = rng.uniform(0, 2 * np.pi, 3), rng.uniform(0.5, 1.6, 3)
        obstacles = Obstacles(
            xy=np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=1),
            velocity=np.where(rng.random((3, 1)) < 0.5, rng.normal(0.0, 1.0, (3, 2)), 0.0),
            height=rng.uniform(1.0, 1.95, 3),
            present=rng.random(3) < 0.7,
            walk_limit=None if rng.random() < 0.5 else rng.uniform(0.0, 0.5, 3),
        )
        times = np.sort(rng.uniform(0.0, 0.6, len(q)))
        times[0] = 0.0
        expected = None
        for k, (q_k, t) in enumerate(zip(q, times, strict=True)):
            reference.set_obstacles(obstacles, float(t))
            if reference.collides(q_k):
                expected = k
                break
        assert first_conflict(fast, q, times, obstacles) == expected
        answers.add(expected is None)
        for a, b in zip(fast._bodies, reference._bodies, strict=True):
            p_a = fast._plant.GetFreeBodyPose(fast._plant_context, a).translation()
            p_b = reference._plant.GetFreeBodyPose(reference._plant_context, b).translation()
            assert p_a[2] < -50 and p_b[2] < -50 or np.array_equal(p_a, p_b)
    assert answers == {True, False}  # both kinds of answer were checked


def test_a_detour_is_collision_free_and_continuous_at_both_splices():
    scenario = load_scenario(None, scenario_text=STILL % BESIDE_XY)
    cell = build_cell(scenario)
    replanner = cell.controller.GetSubsystemByName("avoidance_replanner")
    context = replanner.CreateDefaultContext()
    x = replanner.get_state(context)
    routine = x.active
    tau = 2.6  # between above pick (waypoint 3) and above place (4), the arm at rest here
    q_rest = routine.position_velocity(tau)[0]
    seen = np.array([*BESIDE_XY, 1.75, 1.0])
    obstacles = replanner.obstacles(seen, None)
    assert replanner.conflict_ahead(routine, tau, obstacles)
    new = replanner._replan(x, tau, q_rest, obstacles, seen)
    assert new.phase == OFFERED and new.detours == 1
    detour = new.offered
    (tail, _), (back, _) = new.queue
    assert back is routine
    model = robot_model(scenario)
    scene = ObstacleScene(directives_url=scenario.directives_file, num_slots=1, radius=RADIUS)
    scene.set_obstacles(obstacles, 0.0)
    assert scene.collides(q_rest) is False
    assert scene.collides(routine.position_velocity(3.0)[0])  # the routine would hit him
    for s in np.arange(0.0, detour.duration, 0.004):
        assert not scene.collides(detour.position_velocity(s)[0]), s
    # Splices: where the arm rests -> detour -> the routine's rest from above place -> loop.
    splices = [
        ((q_rest, np.zeros(6)), detour.position_velocity(0.0)),
        (detour.position_velocity(detour.duration), tail.position_velocity(0.0)),
        (tail.position_velocity(tail.duration), routine.position_velocity(0.0)),
    ]
    for (q_a, v_a), (q_b, v_b) in splices:
        np.testing.assert_allclose(q_a, q_b, atol=1e-9)
        np.testing.assert_array_equal(v_a, 0.0)
        np.testing.assert_array_equal(v_b, 0.0)
    np.testing.assert_allclose(detour.q_end, model.q_waypoints[4], atol=1e-9)
    assert detour.gripper_opening(0.0) == routine.gripper_opening(tau)


def test_the_run_detours_once_and_the_source_takes_every_path():
    scenario = load_scenario(None, scenario_text=STILL % BESIDE_XY)
    runner = TrialRunner(build_cell(scenario))
    log = runner.run()
    context = runner.simulator.get_context()
    replanner = runner.cell.controller.GetSubsystemByName("avoidance_replanner")
    trajectory = runner.cell.controller.GetSubsystemByName("trajectory")
    x = replanner.get_state(replanner.GetMyContextFromRoot(context))
    record = trajectory.get_path_state(trajectory.GetMyContextFromRoot(context))
    assert (x.conflicts, x.detours, x.failures) == (1, 1, 0)
    assert record.switches == 3 and record.rejected == 0  # detour, rest of routine, loop
    assert log.stop_count == 1
    # The commanded motion never jumps and never meets the (still) operator's obstacle.
    step = np.max(np.abs(np.diff(log.arm_q_commanded, axis=0)), axis=0)
    assert np.all(step <= log.arm_velocity_limits * 2 * scenario.rates.control_period + 1e-9)
    scene = ObstacleScene(directives_url=scenario.directives_file, num_slots=1, radius=RADIUS)
    scene.set_obstacles(replanner.obstacles(np.array([*BESIDE_XY, 1.75, 1.0]), None), 0.0)
    assert not any(scene.collides(q) for q in log.arm_q_commanded[::2])
    assert log.min_separation > 0.1


def test_no_detour_when_the_goal_is_blocked_or_out_of_time(scene, model):
    q_from, q_to = model.q_waypoints[3], model.q_waypoints[4]
    common = dict(q_start=q_from, q_goal=q_to, seconds_per_rad=0.5, seed=0)
    # Standing at the place: the goal itself is blocked.
    place_blocked = _obstacles([0.45, 0.2])
    assert plan_detour(scene, obstacles=place_blocked, budget_s=1.0, **common) is None
    # Beside the table a detour exists, but not within no time at all.
    assert plan_detour(scene, obstacles=_obstacles(BESIDE_XY), budget_s=1.0, **common)
    assert plan_detour(scene, obstacles=_obstacles(BESIDE_XY), budget_s=0.0, **common) is None


def test_a_blocked_target_keeps_the_arm_stopped_until_the_way_is_clear():
    # He stands beside the place for 5 s, then walks away.
    text = (
        "{mode: avoidance, perception: ground_truth, duration: 10, "
        "avoidance_mode: {red: 1.0, yellow: 1.0}, operators: [{name: blocker, "
        "path: [{xy: [0.6, 0.35], pause: 5.0, speed: 1.0}, {xy: [2.5, 2.0]}]}]}"
    )
    scenario = load_scenario(None, scenario_text=text)
    runner = TrialRunner(build_cell(scenario))
    log = runner.run()
    replanner = runner.cell.controller.GetSubsystemByName("avoidance_replanner")
    x = replanner.get_state(replanner.GetMyContextFromRoot(runner.simulator.get_context()))
    assert x.failures >= 1 and x.detours == 0 and x.phase == RUN
    assert x.last_failure in ("goal", "start")  # an end blocked, not a failed search
    stopped = log.protective_stop > 0.5
    first = np.argmax(stopped)
    release = first + np.argmax(~stopped[first:])
    assert 0 < first < release
    # Stopped: standstill after the stop time, until he has left (after t = 5 s).
    settled = log.times > log.times[first] + scenario.ssm.stop_time
    hold = settled & (np.arange(len(log.times)) < release)
    assert hold.any() and np.all(log.path_speed[hold] == 0.0)
    assert log.times[release] > 5.0
    assert log.path_speed[-1] > 0  # and resumes


def test_avoidance_mode_runs_end_to_end_from_the_command_line(tmp_path):
    out = tmp_path / "run"
    argv = [
        "simulate",
        "--scenario",
        "two_operators",
        "--scenario_text",
        "{perception: ground_truth}",
        "--mode",
        "avoidance",
        "--duration",
        "8",
        "--no-replay",
        "--quiet",
        "--out",
        str(out),
    ]
    assert cli.main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "avoidance"
    assert summary["contact_while_moving"] is False
    assert summary["cycles_per_minute"] > 0


@pytest.mark.parametrize(
    "field, value",
    [("margin", -0.1), ("horizon", 0.0), ("planning_budget", float("nan")), ("red", 1.5)],
)
def test_bad_avoidance_fields_are_named_with_their_value(field, value):
    text = f"{{mode: avoidance, avoidance_mode: {{{field}: {value}}}}}"
    with pytest.raises(ScenarioError, match=f"avoidance_mode.{field}="):
        load_scenario(None, scenario_text=text.replace("nan", ".nan"))


def test_the_supervisor_stops_on_the_replanners_request_and_slows_in_red():
    supervisor = ModeSupervisor(
        update_period=0.008,
        green_scale=1.0,
        yellow_scale=0.5,
        red_scale=0.1,
        stop_in_red=False,
        use_stop_request=True,
    )
    simulator = Simulator(supervisor)
    context = simulator.get_mutable_context()
    supervisor.GetInputPort("closest").FixValue(context, [0.5, float(Zone.RED), 0.0])
    scale = supervisor.GetOutputPort("speed_scale")
    for k, (request, expected) in enumerate([(0.0, 0.1), (1.0, 0.0), (np.nan, 0.0), (0.0, 0.1)]):
        supervisor.GetInputPort("stop_request").FixValue(context, [request])
        simulator.AdvanceTo((k + 0.5) * 0.008)
        assert scale.Eval(context)[0] == pytest.approx(expected), (k, request)
    assert supervisor.GetOutputPort("stop_count").Eval(context)[0] == 1


def test_operator_velocity_is_measured_over_the_window_and_keeps_the_noise_down():
    frame = 1.0 / 30.0

    def velocity_error(text):
        """RMS error of the replanner's velocity over a walk seen with 1 cm of noise."""
        scenario = load_scenario(None, scenario_text=text)
        replanner = build_cell(scenario).controller.GetSubsystemByName("avoidance_replanner")
        simulator = Simulator(replanner)
        context = simulator.get_mutable_context()
        for name, value in (
            ("path_time", [0.0]),
            ("path_speed", [1.0]),
            ("path_switches", [0.0]),
            ("rejected_paths", [0.0]),
        ):
            replanner.GetInputPort(name).FixValue(context, value)
        replanner.GetInputPort("position_commanded").FixValue(context, np.zeros(6))
        rng = np.random.default_rng(0)
        errors = []
        for k in range(60):  # 2 s walking at -1.25 m/s along x
            x = 3.0 - 1.25 * k * frame + rng.normal(0.0, 0.01)
            replanner.GetInputPort("seen_states").FixValue(context, [x, 0.0, 1.75, 1.0])
            simulator.AdvanceTo((k + 1) * frame)
            v = replanner.get_state(context).velocity
            if k >= 15:
                assert abs(v[0, 1]) < 1e-12
                errors.append(v[0, 0] + 1.25)
        return float(np.sqrt(np.mean(np.square(errors))))

    windowed = velocity_error(STILL % BESIDE_XY)  # the default 0.2 s
    one_frame = velocity_error(
        (STILL % BESIDE_XY).replace("{red: 1.0,", "{velocity_window: 0.03, red: 1.0,")
    )
    assert windowed < 0.15
    assert one_frame > 3 * windowed  # frame to frame, the same noise gives far more
