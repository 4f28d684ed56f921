"""The hardware seam: station and safety controller ports, and the controller against a stand-in."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Integrator, LogVectorOutput, PassThrough
from pydrake.systems.sensors import ImageDepth16U

from barrierless.diagrams.cell import build_cell, connect_station_and_controller
from barrierless.diagrams.safety_controller import (
    GROUND_TRUTH_INPUT,
    make_safety_controller,
    robot_model,
)
from barrierless.diagrams.station import (
    SIMULATION_ONLY_OUTPUTS,
    STATION_INPUTS,
    STATION_OUTPUTS,
    camera_port_name,
    is_simulation_only,
    label_port_name,
    make_station,
)
from barrierless.scenario import scene_cameras
from barrierless.scenario_loading import load_scenario

RENDERED = "{perception: rendered, cameras: []}"
GROUND_TRUTH = "{perception: ground_truth}"


def _input_names(system):
    return {system.get_input_port(i).get_name() for i in range(system.num_input_ports())}


def _output_names(system):
    return {system.get_output_port(i).get_name() for i in range(system.num_output_ports())}


def test_station_offers_the_hardware_ports():
    scenario = load_scenario("one_operator", scenario_text=RENDERED)
    station = make_station(scenario)
    camera = scenario.camera.name
    assert _input_names(station) == set(STATION_INPUTS)
    assert _output_names(station) == set(STATION_OUTPUTS) | set(SIMULATION_ONLY_OUTPUTS) | {
        camera_port_name(camera),
        label_port_name(camera),
    }
    assert station.GetOutputPort(camera_port_name(camera)).get_name().startswith("camera_")
    assert is_simulation_only(label_port_name(camera))
    assert not is_simulation_only(camera_port_name(camera))
    # Without rendered perception the station has no camera.
    plain = make_station(load_scenario("one_operator", scenario_text=GROUND_TRUTH))
    assert _output_names(plain) == set(STATION_OUTPUTS) | set(SIMULATION_ONLY_OUTPUTS)


def test_hardware_station_refuses_until_a_driver_exists():
    with pytest.raises(NotImplementedError, match="not available yet"):
        make_station(load_scenario("one_operator"), hardware=True)


@pytest.mark.parametrize("perception", ["rendered", "ground_truth"])
def test_safety_controller_reads_no_simulation_only_output(perception):
    scenario = load_scenario("one_operator", scenario_text=f"{{perception: {perception}}}")
    controller = make_safety_controller(scenario)
    inputs = _input_names(controller)
    assert not any(is_simulation_only(name) for name in inputs)
    assert set(STATION_INPUTS) <= _output_names(controller)
    if perception == "rendered":
        # Every camera (the default cell's five), and the measured joints for the robot
        # self-filter (a real arm's output).
        cameras = {camera_port_name(c.config.name) for c in scene_cameras(scenario)}
        assert len(cameras) == 5 and inputs == cameras | {"ur3.position_measured"}
        assert "ur3.position_measured" in STATION_OUTPUTS
    else:
        # The ground-truth stand-in for perception is an input of its own name.
        assert inputs == {GROUND_TRUTH_INPUT}


def test_cell_is_station_controller_and_judge():
    cell = build_cell(load_scenario("two_operators", scenario_text=GROUND_TRUTH))
    top = {s.get_name() for s in cell.diagram.GetSystems()}
    assert {"station", "safety_controller", "separation_monitor"} <= top
    assert {"plant", "scene_graph", "operators", "controller"} <= {
        s.get_name() for s in cell.station.GetSystems()
    }
    assert {"trajectory", "zone_classifier", "mode_supervisor", "operator_sampler"} <= {
        s.get_name() for s in cell.controller.GetSystems()
    }
    # The one loop: every station input is driven by the safety controller.
    context = cell.diagram.CreateDefaultContext()
    station_context = cell.station.GetMyContextFromRoot(context)
    for name in STATION_INPUTS:
        assert cell.station.GetInputPort(name).HasValue(station_context)


class _DepthReplay(LeafSystem):
    """Plays recorded depth frames: frames[k] from times[k] on (a stand-in camera)."""

    def __init__(self, times, frames):
        super().__init__()
        self._times = np.asarray(times)
        self._frames = frames
        height, width = frames[0].shape
        self.DeclareAbstractOutputPort(
            "depth_image_16u",
            lambda: AbstractValue.Make(ImageDepth16U(width, height)),
            self._Calc,
        )

    def _Calc(self, context, output):
        k = max(0, int(np.searchsorted(self._times, context.get_time(), side="right")) - 1)
        output.get_mutable_value().mutable_data[:, :, 0] = self._frames[k]


def _record_frames(scenario, times):
    """Depth frames of the simulated station at `times`, the arm held at its start pose."""
    station = make_station(scenario)
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    q0 = robot_model(scenario).q_waypoints[0]
    station.GetInputPort("ur3.position_commanded").FixValue(context, q0)
    station.GetInputPort("ur3.velocity_commanded").FixValue(context, np.zeros(6))
    station.GetInputPort("gripper.opening_commanded").FixValue(context, [0.085])
    port = station.GetOutputPort(camera_port_name(scenario.camera.name))
    frames = []
    for t in times:
        simulator.AdvanceTo(t)
        frames.append(np.array(port.Eval(context).data[:, :, 0]))
    return frames


def test_unchanged_safety_controller_runs_against_a_stand_in_station():
    # A person stands at the table's edge (0.72 m from the base: red) in the camera's view.
    person = "{perception: rendered, cameras: [], operators: [{name: p, height: 1.75, path: [{xy: [0.25, -0.68]}]}]}"
    scenario = load_scenario("one_operator", scenario_text=person)
    period = 1.0 / scenario.camera.fps
    empty = _record_frames(
        load_scenario(
            "one_operator", scenario_text="{perception: rendered, cameras: [], operators: []}"
        ),
        [2 * period],
    )[0]
    seen = _record_frames(scenario, [2 * period, 3 * period, 4 * period])

    # The stand-in: the same port names as the station, from plain Drake systems.
    builder = DiagramBuilder()
    stand_in_builder = DiagramBuilder()
    replay_times = [0.0] + [1.0 + k * period for k in range(len(seen))] + [2.0]
    replay = stand_in_builder.AddSystem(_DepthReplay(replay_times, [empty, *seen, empty]))
    arm = stand_in_builder.AddNamedSystem("arm", Integrator(6))
    velocity = stand_in_builder.AddNamedSystem("velocity", PassThrough(6))
    gripper = stand_in_builder.AddNamedSystem("gripper", PassThrough(1))
    stand_in_builder.ExportInput(velocity.get_input_port(), "ur3.velocity_commanded")
    stand_in_builder.Connect(velocity.get_output_port(), arm.get_input_port())
    stand_in_builder.ExportInput(gripper.get_input_port(), "gripper.opening_commanded")
    position_command = stand_in_builder.AddNamedSystem("position_command", PassThrough(6))
    stand_in_builder.ExportInput(position_command.get_input_port(), "ur3.position_commanded")
    stand_in_builder.ExportOutput(arm.get_output_port(), "ur3.position_measured")
    stand_in_builder.ExportOutput(velocity.get_output_port(), "ur3.velocity_estimated")
    stand_in_builder.ExportOutput(gripper.get_output_port(), "gripper.opening_measured")
    stand_in_builder.ExportOutput(replay.get_output_port(), camera_port_name(scenario.camera.name))
    stand_in = builder.AddSystem(stand_in_builder.Build())
    controller = builder.AddSystem(make_safety_controller(scenario))
    connect_station_and_controller(builder, stand_in, controller)
    period_log = scenario.rates.log_period
    stop_log = LogVectorOutput(controller.GetOutputPort("ssm.protective_stop"), builder, period_log)
    speed_log = LogVectorOutput(
        controller.GetOutputPort("trajectory.path_speed"), builder, period_log
    )
    velocity_log = LogVectorOutput(
        controller.GetOutputPort("ur3.velocity_commanded"), builder, period_log
    )
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    arm_context = arm.GetMyMutableContextFromRoot(context)
    arm.set_integral_value(arm_context, robot_model(scenario).q_waypoints[0])
    simulator.AdvanceTo(3.0)

    t = stop_log.FindLog(context).sample_times()
    stop = stop_log.FindLog(context).data()[0]
    sigma = speed_log.FindLog(context).data()[0]
    qdot = np.abs(velocity_log.FindLog(context).data()).max(axis=0)
    # Empty cell: full speed, no stop.
    before = t < 1.0
    assert not stop[before].any()
    assert sigma[(t > 0.5) & before].min() == pytest.approx(1.0)
    assert qdot[(t > 0.5) & before].max() > 0.1
    # The replayed person in red: a protective stop, standstill within the stop time.
    assert stop[(t > 1.0) & (t < 1.0 + len(seen) * period + 0.1)].any()
    first_stop = t[np.argmax(stop > 0.5)]
    settled = (t > first_stop + scenario.ssm.stop_time) & (t < 2.0)
    assert settled.any() and qdot[settled].max() < 1e-6
    # The tracker keeps a track it no longer sees for a few frames, then lets go: the arm
    # resumes once the replay shows the empty cell again.
    assert not stop[t > 2.5].any()
    assert sigma[t > 2.9].min() > 0.9
