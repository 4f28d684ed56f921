"""Real-time factor of `barrierless simulate` on two_operators (start-up excluded).

Prints the simulated seconds per wall second of the full cell (station with operators, safety
controller with zones and supervisor, separation monitor, loggers; no Meshcat) and, as a
baseline run in the same process, of the station alone (UR3 + gripper plant and joint
controller, no operators) tracking the same routine at full speed from a bare trajectory
source: no perception, zone classifier, supervisor, judge or loggers. Their ratio is the cost
of the SSM layer. Target (issue "Cell foundation"): >= 10x real time on a 2-core machine.

    python benchmarks/bench_simulate.py [--duration 20] [--repeat 3]
"""

import argparse
import dataclasses
import statistics
import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from barrierless.diagrams.safety_controller import robot_model
from barrierless.diagrams.simulate import simulate
from barrierless.diagrams.station import make_station
from barrierless.scenario_loading import load_scenario
from barrierless.systems.nominal_path import plan_nominal_path
from barrierless.systems.trajectory_source import SpeedScaledTrajectorySource


def bare_station_rtf(scenario, duration: float) -> float:
    """The station without operators tracking the routine at full speed: no SSM layer."""
    empty = dataclasses.replace(scenario, operators=[], perception="ground_truth")
    robot = robot_model(empty)
    builder = DiagramBuilder()
    station = builder.AddSystem(make_station(empty))
    path = plan_nominal_path(
        q_waypoints=robot.q_waypoints,
        gripper_closed=robot.gripper_closed,
        dwell_s=empty.routine.dwell,
        velocity_limits=robot.arm_velocity_limits,
        acceleration_limits=np.asarray(empty.robot_limits.acceleration),
        stop_time_s=empty.ssm.stop_time,
        stop_deceleration_limits=np.asarray(empty.stops.deceleration),
        update_period_s=empty.rates.control_period,
    )
    trajectory = builder.AddSystem(
        SpeedScaledTrajectorySource(default_path=path, update_period_s=empty.rates.control_period)
    )
    full_speed = builder.AddSystem(ConstantVectorSource([1.0]))
    builder.Connect(full_speed.get_output_port(), trajectory.GetInputPort("speed_scale"))
    for source, sink in (
        ("position", "ur3.position_commanded"),
        ("velocity", "ur3.velocity_commanded"),
        ("gripper_opening", "gripper.opening_commanded"),
    ):
        builder.Connect(trajectory.GetOutputPort(source), station.GetInputPort(sink))
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    start = time.perf_counter()
    simulator.AdvanceTo(duration)
    return duration / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scenario", default="two_operators")
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument(
        "--scenario_text",
        default="{perception: ground_truth}",
        help="YAML overrides of the scenario (default: operators seen at their true positions; "
        'pass "" for the scenario as shipped, e.g. with the rendered camera chain)',
    )
    args = parser.parse_args()
    scenario = load_scenario(args.scenario, scenario_text=args.scenario_text)
    cell_rtf, base_rtf = [], []
    for _ in range(args.repeat):
        log = simulate(scenario=scenario, duration=args.duration)
        cell_rtf.append(log.simulated_s / log.wall_s)
        base_rtf.append(bare_station_rtf(scenario, args.duration))
    cell, base = statistics.median(cell_rtf), statistics.median(base_rtf)
    n = len(scenario.operators)
    print(f"scenario {args.scenario}, {args.duration:g} s simulated, median of {args.repeat}:")
    print(
        f"  full cell ({n} operators, SSM, separation monitor, logs): {cell:6.1f}x real time "
        f"(runs: {', '.join(f'{r:.1f}' for r in cell_rtf)})"
    )
    print(f"  baseline, station alone at full speed (no SSM layer):  {base:6.1f}x real time")
    print(f"  ratio full / baseline: {cell / base:.2f}")
    print(f"  target >= 10x: {'met' if cell >= 10 else 'NOT met'}")


if __name__ == "__main__":
    main()
