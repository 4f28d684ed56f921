"""Detector weights on fresh randomized hard frames: found heads under both match definitions,
false detections, and what a detection's pixel offset does to the located head.

Renders ``--frames`` frames of the training distribution (``generate_frames``: moved and tilted
cameras, crouching and bending people, hats, boxes, groups, heads cut by the border, the robot)
from ``--seed``, a seed no weights were trained, validated or tested on (the training run's
seeds are SEED*1000+1 and +2, the hard-frames test's 20240615). For each weights file, with
the detector's default 0.5 score threshold and no later stage (as the hard-frames test):

- heads: the labelled heads whose centre is in the image and at least half visible; found
  within 8 px (the hard-frames test's definition) and within max(8 px, half the head's
  radius) (every validation figure's);
- located-head shift: ``locate_heads`` (the chain's ellipsoid fit) at the matched detection's
  pixel against at the labelled centre's, horizontal, for heads whose crown both read: how
  much the pixel offset matters to the position the safety function uses;
- false detections (none within the radius + 8 px of a labelled, partly visible head), with
  what the label image shows there (body, head, accessory, clutter, robot, floor), and how many
  are left after the chain's one-head-per-person stage (``suppress_duplicate_heads``).

    python benchmarks/hard_frames.py WEIGHTS [WEIGHTS ...] [--frames 120] [--seed 31337]
"""

import argparse

import numpy as np
from pydrake.math import RigidTransform

from barrierless.learning.frames import generate_frames
from barrierless.learning.people import (
    ACCESSORY_LABEL,
    CLUTTER_LABEL,
    FIRST_BODY_LABEL,
    FIRST_HEAD_LABEL,
)
from barrierless.systems.head_detector import HeadDetectorModel
from barrierless.systems.head_locator import locate_heads
from barrierless.systems.head_suppression import suppress_duplicate_heads

_HEAD_RADIUS_M = 0.11  # the scenario's perception_config.head_radius default


def _what(label: int) -> str:
    if label in (ACCESSORY_LABEL, CLUTTER_LABEL):
        return "accessory" if label == ACCESSORY_LABEL else "clutter"
    if FIRST_HEAD_LABEL <= label < ACCESSORY_LABEL:
        return "head"
    if FIRST_BODY_LABEL <= label < FIRST_HEAD_LABEL:
        return "body"
    return f"label {label}"


def evaluate(weights: str, frames) -> dict:
    model = HeadDetectorModel.load(weights, num_threads=1)
    height, width = frames.depth_mm.shape[1:]
    wanted = strict = loose = 0
    shifts: dict[str, list[float]] = {"within 8 px": [], "8 px to r/2": []}
    false = []
    for f, (depth, heads) in enumerate(zip(frames.depth_mm, frames.heads, strict=True)):
        X_WC = RigidTransform(frames.X_WC[f])
        detections = model.detect(depth, 0.5)
        inside = (
            (heads[:, 0] >= 0) & (heads[:, 0] < width) & (heads[:, 1] >= 0) & (heads[:, 1] < height)
        )
        for u, v, r, _ in heads[inside & (heads[:, 3] >= 0.5)]:
            wanted += 1
            if not len(detections):
                continue
            error = np.hypot(detections[:, 0] - u, detections[:, 1] - v)
            k = int(np.argmin(error))
            if error[k] > max(8.0, 0.5 * r):
                continue
            kind = "within 8 px" if error[k] <= 8.0 else "8 px to r/2"
            strict += kind == "within 8 px"
            loose += 1
            at_detection, at_label = (
                locate_heads(depth, frames.K, X_WC, d, camera=0, head_radius=_HEAD_RADIUS_M)[0]
                for d in (detections[k : k + 1], np.array([[u, v, 1.0]]))
            )
            if at_detection[3] and at_label[3]:
                shifts[kind].append(float(np.hypot(*(at_detection[:2] - at_label[:2]))))
        kept = suppress_duplicate_heads(detections, depth, frames.K, X_WC)
        for u, v, score in detections:
            near = np.hypot(heads[:, 0] - u, heads[:, 1] - v) <= heads[:, 2] + 8
            if not (near & (heads[:, 3] > 0)).any():
                label = int(frames.labels[f][int(round(v)), int(round(u))])
                staged = bool(len(kept)) and bool(np.any((kept[:, 0] == u) & (kept[:, 1] == v)))
                false.append(
                    (
                        f"frame {f} ({u:.0f}, {v:.0f}) score {score:.2f} on {_what(label)}, "
                        + ("kept by" if staged else "removed by")
                        + " the one-head-per-person stage",
                        staged,
                    )
                )
    return {"wanted": wanted, "strict": strict, "loose": loose, "shifts": shifts, "false": false}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("weights", nargs="+", help="detector weights files (.pt)")
    parser.add_argument("--frames", type=int, default=120, help="frames to render (default 120)")
    parser.add_argument("--seed", type=int, default=31337, help="their seed (default 31337)")
    args = parser.parse_args()
    if args.frames < 1:
        parser.error(f"--frames={args.frames} must be >= 1")
    frames = generate_frames(num_frames=args.frames, seed=args.seed, keep_labels=True)
    print(f"{args.frames} hard frames, seed {args.seed}")
    for weights in args.weights:
        r = evaluate(weights, frames)
        n = r["wanted"]
        print(
            f"{weights}: {n} heads; within 8 px {r['strict']} ({r['strict'] / n:.1%}), within "
            f"max(8 px, r/2) {r['loose']} ({r['loose'] / n:.1%}); false detections {len(r['false'])}"
            f" ({sum(kept for _, kept in r['false'])} after the one-head-per-person stage)"
        )
        for kind, values in r["shifts"].items():
            if values:
                p50, p95, top = np.percentile(values, [50, 95, 100]) * 100
                print(
                    f"  located-head shift, {kind}: {len(values)} heads, median {p50:.2f} cm, "
                    f"95 % {p95:.2f} cm, max {top:.2f} cm"
                )
        for line, _ in r["false"]:
            print("  false: " + line)


if __name__ == "__main__":
    main()
