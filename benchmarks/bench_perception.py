"""Perception latency per 640x480 frame: detector, tracker, estimator, classifier.

Renders a short recording with 1, 2 and 5 operators in view of the default camera (the cell's
own camera model and depth noise), then runs the chain frame by frame on this CPU, as
`barrierless perceive` does, and prints the median and 95th-percentile milliseconds per stage
and in total. Target (issue "Perception"): median total <= 15 ms with up to 5 operators. The
paper's whole reaction time was 35.6 ms with one person and 53.5 ms with two.

    python benchmarks/bench_perception.py [--frames 150]
"""

import argparse
import dataclasses

import numpy as np

from barrierless.apps.perceive import STAGES, OfflineChain
from barrierless.scenario import Operator, PathPoint, scenario_ssm
from barrierless.scenario_loading import load_scenario
from barrierless.verification.perception_eval import record_depth_frames

# Standing spots in view of the default camera, bodies clear of each other and of the table.
SPOTS = [(-0.45, -0.75), (0.45, -0.75), (-0.45, -1.30), (0.45, -1.30), (0.0, -1.75)]


def scenario_with(num_operators: int, frames: int):
    """`num_operators` people in view, each swaying 10 cm to and fro at 0.3 m/s."""
    base = load_scenario(None)
    operators = []
    for i, (x, y) in enumerate(SPOTS[:num_operators]):
        sway = [PathPoint(xy=[x + dx, y], speed=0.3) for dx in (0.0, 0.1) * 40]
        operators.append(
            Operator(name=f"op{i}", height=1.60 + 0.08 * i, body_radius=0.2, path=sway)
        )
    return dataclasses.replace(
        base,
        perception="rendered",
        operators=operators,
        duration=frames / base.camera.fps,
        random_seed=7,
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--frames", type=int, default=240)
    args = parser.parse_args()
    header = " | ".join(f"{s:>11}" for s in (*STAGES, "total"))
    print(f"{'operators':>9} | {'tracked':>7} | {header}   (median / p95 ms)")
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
        tracked = []
        for depth in frames.depth_mm:
            result = chain.process(depth)
            seconds = result.seconds
            tracked.append(len(result.estimates))
            for s in STAGES:
                times[s].append(1000 * seconds[s])
            times["total"].append(1000 * sum(seconds.values()))
        cells = [
            f"{np.median(times[s]):4.1f} / {np.percentile(times[s], 95):4.1f}"
            for s in (*STAGES, "total")
        ]
        print(f"{n:>9} | {np.mean(tracked):7.1f} | " + " | ".join(f"{c:>11}" for c in cells))
    print("target: median total <= 15 ms with up to 5 operators")


if __name__ == "__main__":
    main()
