"""Perception latency per 640x480 frame: detector, tracker, estimator, classifier.

Renders a short recording with 1, 2 and 5 operators walking under the default camera (the
cell's own camera model and depth noise), then runs the chain frame by frame on this CPU, as
`barrierless perceive` does, and prints the median and 95th-percentile milliseconds per stage
and in total. Target (issue "Perception"): median total <= 15 ms with up to 5 operators. The
paper's whole reaction time was 35.6 ms with one person and 53.5 ms with two.

    python benchmarks/bench_perception.py [--frames 150]
"""

import argparse
import dataclasses

import numpy as np

from barrierless.perceive import STAGES, OfflineChain
from barrierless.scenario import scenario_ssm
from barrierless.verification.perception_eval import make_evaluation_scenario, record_depth_frames


def scenario_with(num_operators: int, frames: int):
    """An evaluation recording with exactly `num_operators` walkers (drawn, then trimmed or
    repeated with other seeds)."""
    operators, seed = [], 1000 + num_operators
    while len(operators) < num_operators:
        operators += make_evaluation_scenario(seed=seed, frames=frames).operators
        seed += 1
    base = make_evaluation_scenario(seed=1000, frames=frames)
    renamed = [
        dataclasses.replace(op, name=f"op{i}") for i, op in enumerate(operators[:num_operators])
    ]
    return dataclasses.replace(base, operators=renamed)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--frames", type=int, default=150)
    args = parser.parse_args()
    print(
        f"{'operators':>9} | "
        + " | ".join(f"{s:>10}" for s in (*STAGES, "total"))
        + "   (median / p95 ms)"
    )
    for n in (1, 2, 5):
        scenario = scenario_with(n, args.frames)
        frames = record_depth_frames(scenario)
        chain = OfflineChain(
            camera=scenario.camera,
            X_RC=frames.X_WC,
            p_RBase_xy=frames.p_WBase_xy,
            ssm=scenario_ssm(scenario),
            config=scenario.perception_config,
        )
        times = {s: [] for s in (*STAGES, "total")}
        for depth in frames.depth_mm:
            seconds = chain.process(depth).seconds
            for s in STAGES:
                times[s].append(1000 * seconds[s])
            times["total"].append(1000 * sum(seconds.values()))
        cells = [
            f"{np.median(times[s]):4.1f} / {np.percentile(times[s], 95):4.1f}"
            for s in (*STAGES, "total")
        ]
        print(f"{n:>9} | " + " | ".join(f"{c:>10}" for c in cells))
    print("target: median total <= 15 ms with up to 5 operators")


if __name__ == "__main__":
    main()
