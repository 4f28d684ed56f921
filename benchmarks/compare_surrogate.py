"""Surrogate against rendered perception on the same trials: min separation side by side.

Draws N walkers (seeded) that approach the table's edge straight from the side the default
camera sees, each with its own bearing, speed, height and start time, and runs every one twice
on the default cell: once with the rendered chain (camera, CNN, SORT, estimator) and once with
the perception surrogate, the same depth-noise / surrogate seed per trial. Prints both
min-separation distributions, the per-trial differences, the stop counts and a two-sample
Kolmogorov-Smirnov test. The rendered runs dominate the time (about 1.5x slower than real time
on this 2-core machine).

    python benchmarks/compare_surrogate.py [--trials 16] [--duration 8] [--seed 0]
        [--scenario covered_cell --bearings -180 180]

With ``--scenario covered_cell`` (five cameras) both runs use the fused chain: rendered, the
cameras, batched CNN, locator and world tracker; surrogate, the fused surrogate's heads and
the same world tracker.
"""

import argparse
import dataclasses
import json
import math
import time

import numpy as np
from scipy.stats import ks_2samp

from barrierless.diagrams.cell import build_cell
from barrierless.diagrams.simulate import TrialRunner
from barrierless.scenario import Operator, PathPoint
from barrierless.scenario_loading import load_scenario


def draw_walkers(count: int, seed: int, bearings_deg=(-150.0, -30.0)) -> list[Operator]:
    """Walkers from 2.6 m out, bearings uniform over ``bearings_deg`` (default -150..-30 deg,
    the default camera's side), to the table's edge."""
    rng = np.random.default_rng(seed)
    walkers = []
    for k in range(count):
        bearing = math.radians(rng.uniform(*bearings_deg))
        direction = np.array([math.cos(bearing), math.sin(bearing)])
        speed = float(rng.uniform(1.2, 1.8))
        start, end = 2.6 * direction, 0.72 * direction
        walkers.append(
            Operator(
                name=f"walker_{k}",
                height=float(rng.uniform(1.5, 1.95)),
                body_radius=float(rng.uniform(0.18, 0.26)),
                start_time=float(rng.uniform(0.0, 2.0)),
                path=[
                    PathPoint(xy=start.tolist(), speed=speed),
                    PathPoint(xy=end.tolist(), speed=speed, pause=1.5),
                    PathPoint(xy=start.tolist()),
                ],
            )
        )
    return walkers


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--trials", type=int, default=16)
    parser.add_argument("--duration", type=float, default=8.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    parser.add_argument(
        "--scenario", default=None, help="the cell (default: the built-in default cell)"
    )
    parser.add_argument(
        "--bearings",
        type=float,
        nargs=2,
        default=(-150.0, -30.0),
        metavar=("LOW", "HIGH"),
        help="walkers' bearings, deg (default -150 -30: the default camera's side)",
    )
    args = parser.parse_args()
    walkers = draw_walkers(args.trials, args.seed, tuple(args.bearings))
    results = {}
    for perception in ("surrogate", "rendered"):
        scenario = load_scenario(
            args.scenario, scenario_text=f"{{perception: {perception}, duration: {args.duration}}}"
        )
        scenario = dataclasses.replace(scenario, operators=walkers[:1])
        runner = TrialRunner(build_cell(scenario))
        start = time.perf_counter()
        logs = [runner.run(operators=[w], seed=1000 + k) for k, w in enumerate(walkers)]
        results[perception] = {
            "min_separation_m": [log.min_separation for log in logs],
            "stops": [log.stop_count for log in logs],
            "wall_s": time.perf_counter() - start,
        }
    s, r = (np.array(results[p]["min_separation_m"]) for p in ("surrogate", "rendered"))
    test = ks_2samp(s, r)
    print(
        f"{args.trials} trials of {args.duration:g} s, {args.scenario or 'default cell'}, "
        f"walkers from bearings {args.bearings[0]:g}..{args.bearings[1]:g} deg:"
    )
    print("  trial  rendered  surrogate  diff (m)  stops r/s")
    for k in range(args.trials):
        print(
            f"  {k:5d}  {r[k]:8.3f}  {s[k]:9.3f}  {s[k] - r[k]:+8.3f}  "
            f"{results['rendered']['stops'][k]}/{results['surrogate']['stops'][k]}"
        )
    for name, values in (("rendered", r), ("surrogate", s)):
        q = np.quantile(values, [0.0, 0.25, 0.5, 0.75, 1.0])
        print(f"  {name:9s} min / q25 / median / q75 / max: " + " / ".join(f"{x:.3f}" for x in q))
    print(f"  largest per-trial difference: {np.abs(s - r).max():.3f} m")
    print(f"  two-sample KS: statistic {test.statistic:.3f}, p = {test.pvalue:.3f}")
    print(
        f"  wall time: rendered {results['rendered']['wall_s']:.1f} s, surrogate "
        f"{results['surrogate']['wall_s']:.1f} s "
        f"({results['rendered']['wall_s'] / results['surrogate']['wall_s']:.1f}x)"
    )
    if args.json:
        results["ks"] = {"statistic": float(test.statistic), "pvalue": float(test.pvalue)}
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
