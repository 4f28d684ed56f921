"""The avoidance replanner's bookkeeping: refused paths, the trial's routine, predictions."""

import dataclasses

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from barrierless.diagrams.cell import build_cell
from barrierless.diagrams.simulate import TrialRunner
from barrierless.scenario_loading import load_scenario
from barrierless.systems.avoidance_planning import walk_time_to_keep_out
from barrierless.systems.avoidance_replanner import (
    BLOCKED,
    OFFERED,
    REJECTED,
    RUN,
    routine_waypoints,
)
from barrierless.systems.nominal_path import plan_nominal_path

BESIDE_XY = [0.75, 0.0]  # beside the table at +x (tests/test_avoidance.py): detours exist
AT_PLACE_XY = [0.45, 0.2]  # standing at the place: the place waypoints are blocked
NOBODY = [0.0, 0.0, 0.0, 0.0]
SCENARIO = (
    "{mode: avoidance, perception: ground_truth, duration: 8, "
    "avoidance_mode: {red: 1.0, yellow: 1.0}, "
    "operators: [{name: still, path: [{xy: %s}]}]}"
)


@pytest.fixture(scope="module")
def cell():
    return build_cell(load_scenario(None, scenario_text=SCENARIO % BESIDE_XY))


class Bench:
    """The replanner alone, its inputs fixed by hand, stepped one control period at a time."""

    def __init__(self, cell, tau: float):
        self.replanner = cell.controller.GetSubsystemByName("avoidance_replanner")
        self.simulator = Simulator(self.replanner)
        self.context = self.simulator.get_mutable_context()
        self.routine = self.replanner.get_state(self.context).routine.path
        self.period = cell.scenario.rates.control_period
        self.set(
            seen_states=NOBODY,
            path_time=[tau],
            path_speed=[1.0],
            path_switches=[0.0],
            rejected_paths=[0.0],
            position_commanded=self.routine.position_velocity(tau)[0],
        )
        self.step(3)

    def set(self, **inputs):
        for name, value in inputs.items():
            self.replanner.GetInputPort(name).FixValue(self.context, np.asarray(value, float))

    def step(self, cycles: int = 1):
        self.simulator.AdvanceTo(self.context.get_time() + cycles * self.period)

    @property
    def state(self):
        return self.replanner.get_state(self.context)

    @property
    def stop(self) -> float:
        return float(self.replanner.GetOutputPort("stop_request").Eval(self.context)[0])


def test_a_refused_path_stops_the_arm_and_is_replanned_from_rest(cell):
    tau = 1.0
    bench = Bench(cell, tau)
    assert bench.state.phase == RUN and bench.stop == 0.0
    bench.set(rejected_paths=[1.0])  # the source refused what was offered
    bench.step()
    x = bench.state
    assert (x.phase, x.rejections, x.last_failure) == (REJECTED, 1, "rejected")
    assert bench.stop == 1.0 and x.queue == ()
    bench.step(10)  # still decelerating: held, nothing planned yet
    assert bench.state.phase == REJECTED and bench.stop == 1.0
    q_rest = bench.routine.position_velocity(tau)[0]
    bench.set(path_speed=[0.0])  # at rest at tau
    bench.step()
    x = bench.state
    assert x.phase == OFFERED and bench.stop == 1.0
    offered = bench.replanner.GetOutputPort("path").Eval(bench.context)
    assert offered.uid != bench.routine.uid and not offered.loop
    np.testing.assert_allclose(offered.start, q_rest, rtol=0, atol=1e-9)  # taken at once
    assert x.queue  # the rest of the routine and the loop follow
    bench.set(path_switches=[1.0])  # the source took it
    bench.step()
    assert bench.state.phase == RUN and bench.stop == 0.0
    counts = bench.replanner.GetOutputPort("counts").Eval(bench.context)
    assert counts[4] == 1  # rejections


def test_a_refused_path_with_the_goal_blocked_holds_the_stop_with_its_reason(cell):
    bench = Bench(cell, 0.0)
    # Running the rest of the routine from above the place, with nothing queued after it (as
    # after a detour whose successor was refused), stopped on its way down to the place.
    tail, labels = bench.state.routine.tails[4]
    first = int(np.flatnonzero(np.diff(tail.arrivals) > 0.05)[0])
    tau = 0.5 * (tail.arrivals[first] + tail.arrivals[first + 1])
    q_rest = tail.position_velocity(tau)[0]
    bench.set(path_time=[tau], position_commanded=q_rest)
    x = dataclasses.replace(bench.state, active=tail, offered=tail, active_labels=labels)
    bench.context.get_mutable_abstract_state(0).set_value(x)
    bench.set(rejected_paths=[1.0], path_speed=[0.0], seen_states=[*AT_PLACE_XY, 1.75, 1.0])
    bench.step(20)
    x = bench.state
    assert x.phase == BLOCKED and x.last_failure in ("goal", "start") and x.rejections == 1
    assert bench.stop == 1.0
    bench.set(seen_states=NOBODY)  # he leaves: planned again, from rest
    bench.step(2)
    assert bench.state.phase == OFFERED and bench.stop == 1.0


def test_the_trials_routine_reaches_the_replanner_and_the_source(cell):
    scenario = cell.scenario
    q, closed = cell.robot.q_waypoints, cell.robot.gripper_closed
    other = plan_nominal_path(
        q_waypoints=q,
        gripper_closed=closed,
        dwell_s=2.0 * scenario.routine.dwell + 0.1,
        velocity_limits=cell.robot.arm_velocity_limits,
        acceleration_limits=np.asarray(scenario.robot_limits.acceleration),
        stop_time_s=scenario.ssm.stop_time,
        stop_deceleration_limits=np.asarray(scenario.stops.deceleration),
        update_period_s=scenario.rates.control_period,
    )
    waypoints, states = routine_waypoints(other)
    np.testing.assert_allclose(waypoints, q, rtol=0, atol=1e-9)
    assert states == list(closed)
    runner = TrialRunner(cell)
    context = runner.simulator.get_mutable_context()
    replanner = cell.controller.GetSubsystemByName("avoidance_replanner")
    assert replanner.get_state(replanner.GetMyContextFromRoot(context)).routine.path.uid != (
        other.uid
    )
    cell.set_trial(context, path=other)
    x = replanner.get_state(replanner.GetMyContextFromRoot(context))
    assert x.routine.path is other and x.offered is other and x.active is other
    # The still operator beside the table forces a detour; it rejoins the trial's routine.
    runner.simulator.Initialize()
    runner.simulator.AdvanceTo(scenario.duration)
    trajectory = cell.trajectory
    record = trajectory.get_path_state(trajectory.GetMyContextFromRoot(context))
    x = replanner.get_state(replanner.GetMyContextFromRoot(context))
    assert x.detours == 1 and record.rejected == 0
    assert record.active.uid == other.uid  # back on the trial's loop, not the built one
    # A new trial without a path goes back to the built routine.
    cell.set_trial(context)
    x = replanner.get_state(replanner.GetMyContextFromRoot(context))
    assert x.routine.path.uid != other.uid


def test_a_prediction_stops_where_the_body_meets_the_table():
    table = (-0.6, 0.6, -0.4, 0.4)
    xy = np.array([[0.3, -1.4], [0.3, -1.4], [2.0, 2.0]])
    velocity = np.array([[0.0, 1.0], [1.0, 0.0], [0.0, 0.0]])
    limit = walk_time_to_keep_out(xy, velocity, rect=table, body_radius=0.25, span_s=5.0)
    # Walking at 1 m/s toward the table's -y edge from 1.0 m out: 0.75 m until the body
    # touches; walking along it, or standing, never.
    assert limit[0] == pytest.approx(0.75, abs=0.011)
    assert np.isinf(limit[1]) and np.isinf(limit[2])


def test_a_person_who_stands_still_is_predicted_to_stand_still(cell):
    # Exactly the same seen state for longer than the velocity window (ground truth of a
    # person standing) means no motion, even if he walked before.
    bench = Bench(cell, 1.0)
    frame = 1.0 / 30.0
    for k in range(30):  # walking toward the table at 1 m/s, then standing
        y = -2.0 + min(k * frame, 1.0)
        bench.set(seen_states=[0.3, y, 1.75, 1.0])
        bench.simulator.AdvanceTo((k + 1) * frame)
    assert bench.state.velocity[0, 1] > 0.5
    for k in range(30, 45):  # standing at y = -1.0 for 0.5 s
        bench.set(seen_states=[0.3, -1.0, 1.75, 1.0])
        bench.simulator.AdvanceTo((k + 1) * frame)
    np.testing.assert_array_equal(bench.state.velocity, 0.0)


def test_a_walker_stopping_at_the_tables_edge_is_no_conflict():
    # Bob's approach in two_operators: toward the pick at 1.1 m/s, stopping at the table's
    # edge. Predicted straight on he would stand in the table, over the pick.
    text = (
        "{mode: avoidance, perception: ground_truth, duration: 6, operators: [{name: bob, "
        "height: 1.85, body_radius: 0.24, path: [{xy: [0.3, -2.6], speed: 1.1}, "
        "{xy: [0.3, -0.68], pause: 3.0}]}]}"
    )
    runner = TrialRunner(build_cell(load_scenario(None, scenario_text=text)))
    log = runner.run()
    replanner = runner.cell.controller.GetSubsystemByName("avoidance_replanner")
    x = replanner.get_state(replanner.GetMyContextFromRoot(runner.simulator.get_context()))
    assert np.min(np.hypot(*(log.operator_states[:, 0, :2] - [0.3, -0.68]).T)) < 1e-6
    assert (x.conflicts, x.failures, log.stop_count) == (0, 0, 0)
