"""Trials per second on one built cell against a cell rebuilt for every trial.

Runs N trials of a 10 s ``worst_case_approach`` with ground-truth perception, each with its own
walker (start time, speed and height drawn from a seeded generator), twice in one process:

- rebuild-each: ``simulate()`` builds the cell (plant, inverse kinematics, toppra, geometry)
  for every trial, as a Monte-Carlo loop had to before the station split;
- build-once: one ``build_cell()``, then ``TrialRunner.run(operators=...)`` resets the Context
  for each trial (issue 7, "Trials without rebuilding").

Both loops run the same trials; the benchmark checks that they give the same least separation,
then prints trials per second for each and their ratio. Absolute figures depend on the machine;
the ratio is the result.

    python benchmarks/bench_trials.py [--trials 8] [--duration 10]
"""

import argparse
import dataclasses
import time

import numpy as np

from barrierless.diagrams.cell import build_cell
from barrierless.diagrams.simulate import TrialRunner, simulate
from barrierless.scenario import Operator, PathPoint
from barrierless.scenario_loading import load_scenario


def draw_walkers(count: int, seed: int) -> list[Operator]:
    """Walkers approaching the arm straight on, each with its own start time, speed, height."""
    rng = np.random.default_rng(seed)
    walkers = []
    for k in range(count):
        speed = float(rng.uniform(1.2, 2.0))
        walkers.append(
            Operator(
                name=f"walker_{k}",
                height=float(rng.uniform(1.5, 1.95)),
                body_radius=float(rng.uniform(0.18, 0.26)),
                start_time=float(rng.uniform(0.0, 3.0)),
                path=[
                    PathPoint(xy=[0.0, -2.6], speed=speed),
                    PathPoint(xy=[0.0, -0.6], speed=speed, pause=1.5),
                    PathPoint(xy=[0.0, -2.6]),
                ],
            )
        )
    return walkers


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--trials", type=int, default=8, help="trials per loop (default 8)")
    parser.add_argument("--duration", type=float, default=10.0, help="simulated s per trial")
    parser.add_argument("--seed", type=int, default=0, help="seed of the walkers")
    args = parser.parse_args()
    scenario = load_scenario(
        "worst_case_approach",
        scenario_text=f"{{perception: ground_truth, duration: {args.duration}}}",
    )
    walkers = draw_walkers(args.trials, args.seed)

    start = time.perf_counter()
    rebuilt = [
        simulate(scenario=dataclasses.replace(scenario, operators=[w])).min_separation
        for w in walkers
    ]
    rebuild_s = time.perf_counter() - start

    start = time.perf_counter()
    runner = TrialRunner(build_cell(scenario))
    build_s = time.perf_counter() - start
    reused = [runner.run(operators=[w]).min_separation for w in walkers]
    once_s = time.perf_counter() - start

    if not np.allclose(rebuilt, reused, atol=1e-9):
        raise SystemExit(f"the two loops disagree: {rebuilt} != {reused}")
    n = args.trials
    print(f"{n} trials of {args.duration:g} s worst_case_approach, ground-truth perception:")
    print(f"  rebuild-each: {n / rebuild_s:6.3f} trials/s ({rebuild_s / n:.2f} s a trial)")
    print(
        f"  build-once:   {n / once_s:6.3f} trials/s ({(once_s - build_s) / n:.2f} s a trial "
        f"after one {build_s:.2f} s build)"
    )
    print(f"  ratio build-once / rebuild-each: {rebuild_s / once_s:.2f}")
    print(f"  least separation over the trials: {min(reused):.3f} m (same in both loops)")


if __name__ == "__main__":
    main()
