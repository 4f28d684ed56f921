"""The CNN head detector beside the geometric baseline, on the same frames, and what OR / AND of
the two would give.

Simulates `evaluate zones` recordings (`make_evaluation_scenario`, seeds SEED.. SEED+N-1: 1-3
operators walking through all zones, the closed-loop cell with the shipped CNN in the loop) and
keeps, for every camera frame, the truth (`PerceptionProbe`), the CNN's detections and the depth
frame; the geometric detector (`detect_heads_geometric`) then runs on the same depth frames.
Prints per detector: precision, recall, false positives (and how many of them would fall in the
red zone, i.e. could cause a needless protective stop, read at a 1.70 m standing height); the
median milliseconds per frame of both, run interleaved on the same frames (the CNN on one torch
thread, as the commands run it); and the diversity of the two: in-view heads seen by both, by the CNN
only, by the geometric detector only, by neither; then the OR (a geometric detection more than
the match tolerance from every CNN detection is added) and the AND (a CNN detection kept only
with a geometric one near it).

Both detectors' outputs go through the chain's one-head-per-person stage
(`systems/head_suppression.py`; the CNN's in the loop, the baseline's here). `--family heldout`
draws the operators as the held-out family's mesh bodies (`evaluate zones --family heldout`),
`--family both` runs the training family and then the held-out one, each with its own table.

    .venv/bin/python benchmarks/bench_detectors.py [--seed 100] [--recordings 2] [--frames 300]
        [--family training|heldout|both]
"""

import argparse
import time

import numpy as np
import torch

from barrierless.diagrams.simulate import simulate
from barrierless.scenario import scenario_ssm
from barrierless.systems.combined_head_detector import union_of_detections
from barrierless.systems.geometric_head_detector import detect_heads_geometric
from barrierless.systems.head_detector import HeadDetectorModel
from barrierless.systems.head_geometry import ray_point_at_height
from barrierless.systems.head_suppression import suppress_duplicate_heads
from barrierless.verification.detection_metrics import MATCH_MIN_PX, match_detections
from barrierless.verification.evaluation_scenarios import make_evaluation_scenario
from barrierless.verification.perception_eval import (
    add_depth_grabber,
    add_perception_probe,
    scene_family,
)


def record(scenario, family: str):
    """(records, depth frames, K, X_WC, p_WBase_xy) of one closed-loop run."""
    holder = {}

    def add(builder, cell):
        holder.update(
            probe=add_perception_probe(builder, cell, scenario),
            grabber=add_depth_grabber(builder, cell, scenario),
            cell=cell,
        )

    simulate(scenario=scenario, prebuild_callback=add, **scene_family(family))
    n = min(len(holder["probe"].records), len(holder["grabber"].frames))
    cell = holder["cell"]
    return (
        holder["probe"].records[:n],
        holder["grabber"].frames[:n],
        cell.perception.K,
        cell.perception.X_WC,
        cell.p_WBase[:2],
    )


def heads_of(record):
    return np.column_stack(
        [
            np.asarray(record.true_uv, dtype=float).reshape(-1, 2),
            np.asarray(record.radius_px, dtype=float).reshape(-1),
            np.asarray(record.visible_fraction, dtype=float).reshape(-1),
        ]
    )


def seen(detections, heads, in_view):
    """(M,) whether each in-view head has a detection matched to it."""
    out = np.zeros(len(heads), bool)
    for i in np.flatnonzero(in_view):
        only = np.zeros(len(heads), bool)
        only[i] = True
        out[i] = match_detections(detections, heads, positive=only).tp == 1
    return out


def merge_and(cnn, geometric, tolerance_px):
    """The CNN's detections with a geometric one within tolerance_px."""
    if len(geometric) == 0:
        return np.zeros((0, 3))
    near = [
        np.min(np.hypot(geometric[:, 0] - c[0], geometric[:, 1] - c[1])) <= tolerance_px
        for c in cnn
    ]
    return cnn[np.asarray(near, bool)] if len(cnn) else cnn


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--recordings", type=int, default=2)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--family", choices=("training", "heldout", "both"), default="training")
    args = parser.parse_args()
    torch.set_num_threads(1)  # as the commands run it
    for family in ("training", "heldout") if args.family == "both" else (args.family,):
        run_family(args, family)


def run_family(args, family: str) -> None:
    names = ("cnn", "geometric", "or", "and")
    counts = {n: {"tp": 0, "fp": 0, "fn": 0, "fp_red": 0} for n in names}
    diversity = {"both": 0, "cnn only": 0, "geometric only": 0, "neither": 0}
    times = {"geometric": [], "cnn": []}
    model = None
    frames_total = 0
    for seed in range(args.seed, args.seed + args.recordings):
        scenario = make_evaluation_scenario(seed=seed, frames=args.frames)
        S_a = scenario_ssm(scenario).S_a_m
        records, depths, K, X_WC, p_WBase_xy = record(scenario, family)
        separation = scenario.perception_config.detector.min_head_separation
        if model is None:
            model = HeadDetectorModel.load(scenario.perception_config.detector.weights)
        frames_total += len(records)
        # A detection's tolerance: the smallest match tolerance at the typical head size.
        tolerance = max(MATCH_MIN_PX, 0.5 * K[0, 0] * 0.11 / 1.8)
        for rec, depth in zip(records, depths, strict=True):
            t0 = time.perf_counter()
            geometric = detect_heads_geometric(depth, K, X_WC)
            if separation > 0:
                geometric = suppress_duplicate_heads(
                    geometric, depth, K, X_WC, min_separation_m=separation
                )
            times["geometric"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            model.detect(depth, scenario.perception_config.detector.score_threshold)
            times["cnn"].append(time.perf_counter() - t0)
            cnn = np.asarray(rec.detections).reshape(-1, 3)
            sets = {
                "cnn": cnn,
                "geometric": geometric,
                "or": union_of_detections(cnn, geometric, tolerance),
                "and": merge_and(cnn, geometric, tolerance),
            }
            heads = heads_of(rec)
            in_view = np.asarray(rec.in_view, bool)
            for name, detections in sets.items():
                match = match_detections(detections, heads, positive=in_view)
                c = counts[name]
                c["tp"] += match.tp
                c["fn"] += match.fn
                c["fp"] += match.fp
                if match.fp:
                    # Which detections are false: those matched to no in-view head.
                    for d in detections:
                        one = match_detections(d[None], heads, positive=in_view)
                        if one.fp:
                            p = ray_point_at_height(K, X_WC, d[0], d[1], 1.70 - 0.11)
                            if p is not None and np.hypot(*(p[:2] - p_WBase_xy)) <= S_a:
                                c["fp_red"] += 1
            by_cnn, by_geo = seen(cnn, heads, in_view), seen(geometric, heads, in_view)
            for i in np.flatnonzero(in_view):
                key = {
                    (True, True): "both",
                    (True, False): "cnn only",
                    (False, True): "geometric only",
                    (False, False): "neither",
                }[bool(by_cnn[i]), bool(by_geo[i])]
                diversity[key] += 1
    print(
        f"{family} family, seeds {args.seed}..{args.seed + args.recordings - 1}, "
        f"{frames_total} frames, "
        f"{sum(diversity.values())} in-view heads"
    )
    print("| detector | precision | recall | false positives | of them in the red zone |")
    print("|---|---|---|---|---|")
    for name in names:
        c = counts[name]
        precision = c["tp"] / max(c["tp"] + c["fp"], 1)
        recall = c["tp"] / max(c["tp"] + c["fn"], 1)
        print(
            f"| {name} | {100 * precision:.2f} % | {100 * recall:.2f} % | {c['fp']} | "
            f"{c['fp_red']} |"
        )
    print("in-view heads seen by: " + ", ".join(f"{k} {v}" for k, v in diversity.items()))
    print(
        f"median ms per frame, interleaved on the same frames: geometric "
        f"{1000 * np.median(times['geometric']):.2f}, CNN (1 torch thread) "
        f"{1000 * np.median(times['cnn']):.2f}"
    )


if __name__ == "__main__":
    main()
