"""Replacing the nominal path at run time: RoutinePlanner -> SpeedScaledTrajectorySource."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from test_trajectory_source import (
    A_MAX,
    GRIPPER_CLOSED,
    HOME,
    PERIOD_S,
    PICK,
    PICK_ABOVE,
    PLACE,
    PLACE_ABOVE,
    Q_WAYPOINTS,
    V_MAX,
    make_path,
)

from barrierless.systems.nominal_path import NominalPath
from barrierless.systems.routine_planner import RoutinePlanner
from barrierless.systems.trajectory_source import SpeedScaledTrajectorySource

PLACE_ABOVE_INDEX = 4
# A second pick spot that the routine never visits.
ALT_PICK_ABOVE = [0.2, -1.4, 1.5, -1.8, -1.57, 0.2]
ALT_PICK = [0.2, -1.2, 1.65, -2.1, -1.57, 0.2]
# A loop that starts above the place spot holding a part: place it, pick at the second spot.
ALT_LOOP = np.array(
    [PLACE_ABOVE, PLACE, PLACE_ABOVE, HOME, ALT_PICK_ABOVE, ALT_PICK, ALT_PICK_ABOVE, PLACE_ABOVE]
)
ALT_CLOSED = [True, False, False, False, False, True, True, True]
OUTPUTS = ("position", "velocity", "path_time", "path_speed", "path_switches", "rejected_paths")


class Harness:
    """RoutinePlanner -> SpeedScaledTrajectorySource, speed_scale fixed, logged every update.

    Sample k is read half a period after the update at t_k = k * period, i.e. after it.
    """

    def __init__(self, path: NominalPath, *, speed_scale: float = 1.0) -> None:
        builder = DiagramBuilder()
        self.planner = builder.AddSystem(RoutinePlanner(path=path))
        self.source = builder.AddSystem(
            SpeedScaledTrajectorySource(default_path=path, update_period_s=PERIOD_S)
        )
        builder.Connect(self.planner.GetOutputPort("path"), self.source.GetInputPort("path"))
        builder.ExportInput(self.source.GetInputPort("speed_scale"), "speed_scale")
        self.diagram = builder.Build()
        self.simulator = Simulator(self.diagram)
        self.context = self.simulator.get_mutable_context()
        self.planner_context = self.planner.GetMyMutableContextFromRoot(self.context)
        self.source_context = self.source.GetMyContextFromRoot(self.context)
        self.set_speed_scale(speed_scale)
        self.log: dict[str, list] = {name: [] for name in OUTPUTS}
        self.steps = 0

    def set_speed_scale(self, scale: float) -> None:
        self.diagram.get_input_port(0).FixValue(self.context, [scale])

    def set_path(self, path: NominalPath) -> None:
        self.planner.set_path(self.planner_context, path)

    def advance(self, duration_s: float) -> None:
        for _ in range(round(duration_s / PERIOD_S)):
            self.simulator.AdvanceTo((self.steps + 0.5) * PERIOD_S)
            self.steps += 1
            for name in OUTPUTS:
                value = self.source.GetOutputPort(name).Eval(self.source_context).copy()
                self.log[name].append(value if value.size > 1 else value[0])

    def logs(self) -> dict[str, np.ndarray]:
        return {name: np.array(values) for name, values in self.log.items()}


@pytest.fixture(scope="module")
def routine() -> NominalPath:
    return make_path()


@pytest.fixture(scope="module")
def alt_loop() -> NominalPath:
    return make_path(q_waypoints=ALT_LOOP, gripper_closed=ALT_CLOSED)


def assert_continuous_within_limits(log: dict[str, np.ndarray]) -> None:
    q, qd = log["position"], log["velocity"]
    assert np.all(np.abs(qd) <= V_MAX * (1 + 1e-9))
    assert np.all(np.abs(np.diff(q, axis=0)) <= V_MAX * PERIOD_S * (1 + 1e-9))
    assert np.all(np.abs(np.diff(qd, axis=0)) <= A_MAX * PERIOD_S * (1 + 1e-6))


def assert_follows(log: dict[str, np.ndarray], path: NominalPath, samples: np.ndarray) -> None:
    for k in samples:
        q_nom, qd_nom = path.position_velocity(log["path_time"][k])
        np.testing.assert_allclose(log["position"][k], q_nom, rtol=0, atol=1e-12)
        np.testing.assert_allclose(
            log["velocity"][k], qd_nom * log["path_speed"][k], rtol=0, atol=1e-12
        )


@pytest.mark.parametrize("speed_scale", [1.0, 0.6])
def test_replace_path_mid_run_at_rest_point_ahead(routine, alt_loop, speed_scale):
    switch_tau = routine.arrivals[PLACE_ABOVE_INDEX]
    harness = Harness(routine, speed_scale=speed_scale)
    harness.advance(1.0)
    assert harness.log["path_time"][-1] < switch_tau - 1.0  # the rest point is well ahead
    harness.set_path(alt_loop)
    harness.advance((switch_tau + alt_loop.arrivals[5] + 0.2) / speed_scale)
    log = harness.logs()
    assert_continuous_within_limits(log)
    switches, tau = log["path_switches"], log["path_time"]
    assert switches[-1] == 1 and log["rejected_paths"][-1] == 0
    first = np.flatnonzero(switches == 1)[0]
    # The old path ran up to the rest point; the new one goes on from its tau 0 at once.
    assert tau[first - 1] <= switch_tau < tau[first - 1] + PERIOD_S
    assert 0.0 <= tau[first] <= PERIOD_S
    assert_follows(log, routine, np.arange(first))
    assert_follows(log, alt_loop, np.arange(first, len(tau)))
    np.testing.assert_allclose(log["position"][first - 1 : first + 1], [PLACE_ABOVE] * 2, atol=1e-3)
    assert harness.source.get_active_path(harness.source_context) is alt_loop
    # Afterwards the arm goes where the routine never does: to the second pick spot.
    distance = np.linalg.norm(log["position"][first:] - np.array(ALT_PICK), axis=1)
    assert np.min(distance) < 1e-6
    assert np.min(np.linalg.norm(Q_WAYPOINTS - np.array(ALT_PICK), axis=1)) > 0.1


REFERENCE_S = 5.0


@pytest.fixture(scope="module")
def reference(routine) -> dict[str, np.ndarray]:
    """The routine run for REFERENCE_S with nothing on the path input but the routine."""
    harness = Harness(routine)
    harness.advance(REFERENCE_S)
    return harness.logs()


@pytest.mark.parametrize(
    "case",
    ["starts_elsewhere", "rest_point_behind", "gripper_would_jump", "other_update_period"],
)
def test_path_that_would_jump_is_rejected(routine, reference, case):
    if case == "starts_elsewhere":
        path = make_path(
            q_waypoints=[ALT_PICK_ABOVE, ALT_PICK, ALT_PICK_ABOVE],
            gripper_closed=[False, True, False],
        )
    elif case == "rest_point_behind":
        # PICK is a rest point, but the routine has passed it by t = 2.4 s (tau ~ 2.4).
        path = make_path(q_waypoints=[PICK, PICK_ABOVE, PICK], gripper_closed=[True] * 3)
    elif case == "gripper_would_jump":
        # Starts where the loop ends (HOME, a rest point ahead) but with the gripper closed:
        # the open twin is accepted (test_switch_at_loop_end).
        path = make_path(q_waypoints=[HOME, PICK_ABOVE, HOME], gripper_closed=[True] * 3)
    else:
        path = make_path(update_period_s=PERIOD_S / 2)
    harness = Harness(routine)
    harness.advance(2.4)
    harness.set_path(path)
    harness.advance(REFERENCE_S - 2.4)
    log = harness.logs()
    assert log["rejected_paths"][-1] == 1 and log["path_switches"][-1] == 0
    for name in ("position", "velocity", "path_time"):
        np.testing.assert_array_equal(log[name], reference[name])
    assert harness.source.get_active_path(harness.source_context) is routine
    # Judged once: the same path left on the input is not counted again.
    np.testing.assert_array_equal(np.unique(log["rejected_paths"]), [0, 1])


def test_switch_at_loop_end(routine):
    path = make_path(q_waypoints=[HOME, ALT_PICK_ABOVE, HOME], gripper_closed=[False] * 3)
    harness = Harness(routine)
    harness.advance(2.4)
    harness.set_path(path)
    harness.advance(routine.duration - 2.4 + 1.0)
    log = harness.logs()
    assert_continuous_within_limits(log)
    assert log["path_switches"][-1] == 1 and log["rejected_paths"][-1] == 0
    first = np.flatnonzero(log["path_switches"] == 1)[0]
    # At sigma = 1 the switch comes at the update where the old loop would have wrapped.
    assert log["path_time"][first - 1] < routine.duration <= log["path_time"][first - 1] + PERIOD_S
    assert_follows(log, routine, np.arange(first))
    assert_follows(log, path, np.arange(first, len(log["path_time"])))


def test_switch_while_stopped_between_rest_points(routine):
    harness = Harness(routine)
    harness.advance(0.5)
    harness.set_speed_scale(0.0)
    harness.advance(0.6)
    log = harness.logs()
    assert log["path_speed"][-1] == 0.0 and np.all(log["velocity"][-1] == 0.0)
    tau_stop = log["path_time"][-1]
    assert np.min(np.abs(routine.rest_times - tau_stop)) > 0.1  # mid-segment
    q_stop = log["position"][-1]
    detour = make_path(
        q_waypoints=[q_stop, ALT_PICK_ABOVE, HOME, q_stop], gripper_closed=[False] * 4
    )
    harness.set_path(detour)
    harness.advance(0.2)
    log = harness.logs()
    assert log["path_switches"][-1] == 1 and log["rejected_paths"][-1] == 0
    np.testing.assert_array_equal(log["path_time"][-1], 0.0)
    np.testing.assert_allclose(log["position"][-25:], [q_stop] * 25, rtol=0, atol=1e-12)
    first = len(log["path_time"]) - 25
    harness.set_speed_scale(1.0)
    harness.advance(1.5)
    log = harness.logs()
    assert_continuous_within_limits(log)
    assert_follows(log, detour, np.arange(first, len(log["path_time"])))
    assert log["path_time"][-1] > 1.0
    assert np.min(np.linalg.norm(log["position"] - np.array(ALT_PICK_ABOVE), axis=1)) < 0.05


def test_detour_that_ends_holds_then_hands_back(routine):
    switch_tau = routine.arrivals[PLACE_ABOVE_INDEX]
    detour = make_path(
        q_waypoints=[PLACE_ABOVE, PLACE, PLACE_ABOVE, ALT_PICK_ABOVE, HOME],
        gripper_closed=[True, False, False, False, False],
        loop=False,
    )
    harness = Harness(routine)
    harness.advance(1.0)
    harness.set_path(detour)
    harness.advance(switch_tau + detour.duration + 0.5)
    log = harness.logs()
    assert log["path_switches"][-1] == 1
    end = log["path_time"] == detour.duration
    assert np.count_nonzero(end) >= 0.5 / PERIOD_S - 2  # held at the end ...
    np.testing.assert_array_equal(log["position"][end], [HOME] * np.count_nonzero(end))
    np.testing.assert_array_equal(log["velocity"][end], 0.0)  # ... at rest, sigma still 1
    assert np.all(log["path_speed"][end] == 1.0)
    held = len(log["path_time"])
    harness.set_path(routine)  # the routine starts at HOME, open: it takes over at once
    harness.advance(1.0)
    log = harness.logs()
    assert log["path_switches"][-1] == 2 and log["rejected_paths"][-1] == 0
    assert_continuous_within_limits(log)
    assert_follows(log, routine, np.arange(held, len(log["path_time"])))
    np.testing.assert_allclose(log["path_time"][held:], PERIOD_S * np.arange(1, 126), atol=1e-9)


def test_path_set_before_initialize_is_adopted(routine, alt_loop):
    harness = Harness(routine)
    harness.set_path(alt_loop)
    harness.simulator.Initialize()
    # From Initialize on, before any update, the command is the adopted path's start.
    q, qd, opening = alt_loop.motion(0.0, speed=1.0)
    ports = {"position": q, "velocity": qd, "gripper_opening": [opening]}
    for name, value in ports.items():
        output = harness.source.GetOutputPort(name).Eval(harness.source_context)
        np.testing.assert_array_equal(output, value)
    harness.advance(0.5)
    log = harness.logs()
    assert harness.source.get_active_path(harness.source_context) is alt_loop
    assert log["path_switches"][-1] == 0 and log["rejected_paths"][-1] == 0
    assert_follows(log, alt_loop, np.arange(len(log["path_time"])))
    np.testing.assert_allclose(log["path_time"], PERIOD_S * np.arange(1, 63), atol=1e-9)


def test_same_path_again_cancels_scheduled_switch(routine, alt_loop):
    harness = Harness(routine)
    harness.advance(1.0)
    harness.set_path(alt_loop)
    harness.advance(0.1)
    state = harness.source.get_path_state(harness.source_context)
    assert state.pending is alt_loop
    assert state.switch_tau == pytest.approx(routine.arrivals[PLACE_ABOVE_INDEX], abs=1e-12)
    harness.set_path(routine)
    harness.advance(3.0)
    log = harness.logs()
    assert log["path_switches"][-1] == 0 and log["rejected_paths"][-1] == 0
    assert_follows(log, routine, np.arange(len(log["path_time"])))


def test_planner_checks_its_path(routine):
    planner = RoutinePlanner(path=routine)
    context = planner.CreateDefaultContext()
    assert planner.get_output_port().Eval(context) is routine
    with pytest.raises(ValueError, match="must be a NominalPath"):
        planner.set_path(context, GRIPPER_CLOSED)
