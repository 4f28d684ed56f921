"""Real-time factor of `barrierless simulate` on two_operators (start-up excluded).

Prints the simulated seconds per wall second of the full cell (operators, zones, supervisor,
separation monitor, loggers; no Meshcat) and, as a baseline run in the same process, of the bare
UR3 + gripper plant tracking the same routine with the SSM layer removed, and their ratio.
Target (issue "Cell foundation"): >= 10x real time on a 2-core machine.

    python benchmarks/bench_simulate.py [--duration 20] [--repeat 3]
"""

import argparse
import statistics
import time

from pydrake.systems.analysis import Simulator

from barrierless.diagrams.cell import build_cell
from barrierless.diagrams.simulate import simulate
from barrierless.scenario_loading import load_scenario


def bare_plant_rtf(scenario, duration: float) -> float:
    """The same cell with no operators (a one-operator-free SSM layer), as the baseline."""
    import dataclasses

    empty = dataclasses.replace(scenario, operators=[])
    cell = build_cell(empty)
    simulator = Simulator(cell.diagram)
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
        base_rtf.append(bare_plant_rtf(scenario, args.duration))
    cell, base = statistics.median(cell_rtf), statistics.median(base_rtf)
    print(f"scenario {args.scenario}, {args.duration:g} s simulated, median of {args.repeat}:")
    print(
        f"  full cell (2 operators, SSM, separation monitor, logs): {cell:6.1f}x real time "
        f"(runs: {', '.join(f'{r:.1f}' for r in cell_rtf)})"
    )
    print(f"  baseline, same cell without operators:                 {base:6.1f}x real time")
    print(f"  ratio full / baseline: {cell / base:.2f}")
    print(f"  target >= 10x: {'met' if cell >= 10 else 'NOT met'}")


if __name__ == "__main__":
    main()
