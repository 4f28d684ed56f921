"""Perception latency per 640x480 frame: detector, tracker, estimator, classifier.

Renders a short recording with 1, 2 and 5 operators in view of the default camera (the cell's
own camera model and depth noise), then runs the chain frame by frame on this CPU, as
`barrierless perceive` does, and prints the median and 95th-percentile milliseconds per stage
and in total, for the estimator's ellipsoid head model (today's) and, in the same run and on the
same frames, its sphere head model (the per-track estimator it replaced), the ellipsoid fit
from one start only (``extra_starts=0``, the fit before the further starts) and with every head
fitted again from them (``refit_misfit`` tiny: the most they can cost), with the ratio of the
5-person to the 1-person median total. All twelve chains run interleaved, frame by frame; the
detector runs once per frame and recording, its time counted in every chain's total. Target (issue "Perception"): median total <= 15 ms with up to 5 operators. The
paper's whole reaction time was 35.6 ms with one person and 53.5 ms with two.

    python benchmarks/bench_perception.py [--frames 150] [--threads 1]
"""

import argparse
import dataclasses
import time

import numpy as np
import torch

from barrierless.apps.perceive import STAGES, OfflineChain
from barrierless.scenario import Operator, PathPoint, scenario_ssm
from barrierless.scenario_loading import load_scenario
from barrierless.systems.head_ellipsoid import EllipsoidFitParams
from barrierless.verification.perception_eval import record_depth_frames

# The chains compared: the estimator's two head models, and the ellipsoid fit from one start.
VARIANTS = {
    "ellipsoid": ("ellipsoid", None),
    "sphere": ("sphere", None),
    "one-start": ("ellipsoid", EllipsoidFitParams(extra_starts=0)),
    # Every head fitted again from the further starts: the most they can cost.
    "refit-all": ("ellipsoid", EllipsoidFitParams(refit_misfit=1e-9)),
}

# Standing spots in view of the default camera, bodies clear of each other and of the table.
SPOTS = [(-0.45, -0.75), (0.45, -0.75), (-0.45, -1.30), (0.45, -1.30), (0.0, -1.75)]


def scenario_with(num_operators: int, frames: int):
    """`num_operators` people in view, each swaying 10 cm to and fro at 0.3 m/s."""
    base = load_scenario(None, scenario_text="{cameras: []}")  # the one-camera chain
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
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads of the detector (default 1, as the CLI)",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    header = " | ".join(f"{s:>11}" for s in (*STAGES, "total"))
    print(f"{'estimator':>9} | {'operators':>9} | {'tracked':>7} | {header}   (median / p95 ms)")
    counts = (1, 2, 5)
    recordings, chains = {}, {}
    for n in counts:
        scenario = scenario_with(n, args.frames)
        recordings[n] = record_depth_frames(scenario)
        for name, (head_model, params) in VARIANTS.items():
            chains[n, name] = OfflineChain(
                camera=scenario.camera,
                X_RC=recordings[n].X_WC,
                p_RBase_xy=recordings[n].p_WBase_xy,
                ssm=scenario_ssm(scenario),
                config=scenario.perception_config,
                head_model=head_model,
                ellipsoid_params=params,
            )
    # Interleaved: frame k of every recording through every chain before frame k + 1, so that
    # a change in the machine's other load hits all of them alike.
    times = {key: {s: [] for s in (*STAGES, "total")} for key in chains}
    tracked = {key: [] for key in chains}
    frames = min(len(r.depth_mm) for r in recordings.values())
    for k in range(frames):
        for n in counts:
            # The detector (the same code for both head models) runs once per frame and its
            # time counts in both chains' totals, so that its spread does not enter the
            # comparison of the estimators.
            depth = recordings[n].depth_mm[k]
            t0 = time.perf_counter()
            detections = chains[n, "ellipsoid"].detect(depth)
            detector_s = time.perf_counter() - t0
            # Which chain runs first after the detector rotates frame by frame.
            names = list(VARIANTS)
            for head_model in names[k % len(names) :] + names[: k % len(names)]:
                result = chains[n, head_model].process(depth, detections)
                seconds = dict(result.seconds, detector=detector_s)
                tracked[n, head_model].append(len(result.estimates))
                for s in STAGES:
                    times[n, head_model][s].append(1000 * seconds[s])
                times[n, head_model]["total"].append(1000 * sum(seconds.values()))
    totals = {}
    for n in counts:
        for head_model in VARIANTS:
            t = times[n, head_model]
            totals[head_model, n] = float(np.median(t["total"]))
            cells = [
                f"{np.median(t[s]):4.1f} / {np.percentile(t[s], 95):4.1f}"
                for s in (*STAGES, "total")
            ]
            print(
                f"{head_model:>9} | {n:>9} | {np.mean(tracked[n, head_model]):7.1f} | "
                + " | ".join(f"{c:>11}" for c in cells)
            )
    for head_model in VARIANTS:
        ratio = totals[head_model, 5] / totals[head_model, 1]
        print(f"{head_model}: median total with 5 people / with 1 = {ratio:.2f}")
    print(
        "ellipsoid 1-person total / sphere 1-person total = "
        f"{totals['ellipsoid', 1] / totals['sphere', 1]:.2f}"
    )
    for other in ("one-start", "refit-all"):
        print(
            f"ellipsoid 1-person total / {other} 1-person total = "
            f"{totals['ellipsoid', 1] / totals[other, 1]:.2f}"
        )
    for n in counts:
        stage = {m: float(np.median(times[n, m]["estimator"])) for m in VARIANTS}
        print(
            f"estimator stage, {n} people: "
            + ", ".join(f"{m} {t:.1f} ms" for m, t in stage.items())
        )
    print("target: 5 people <= 1.3 x 1 person; 1-person total no slower than the sphere's")
    print("target: median total <= 15 ms with up to 5 operators")


if __name__ == "__main__":
    main()
