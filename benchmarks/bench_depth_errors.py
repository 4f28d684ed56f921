"""What a CNN's held-out gap comes from: the bodies, or the depth errors?

Renders the same held-out scenes (`generate_heldout_frames`, seed SEED: the held-out family's
bodies, clutter and sampler) three times, each through another depth error model:

- `held-out errors`: the held-out family's own (`verification/heldout/noise.py`), its evaluation;
- `cell's Kinect model`: the training family's fixed model (`systems/depth_noise.py`, defaults);
- `perfect depth`: no error at all (millimetre rounding, the 0.5-4.5 m range).

and scores each weights file given on them (score >= 0.5 and 0.3; in-view heads, at least half
visible; the evaluation's matching), with the detections that fall on the robot. Only the
error model changes between the rows, so the difference between them is what the depth
errors cost; the difference to the training family's figure is what the bodies cost.

This uses held-out frames for a diagnosis (what to vary in the training family), not to choose
weights or thresholds; the README says so where it reports the figures.

    .venv/bin/python benchmarks/bench_depth_errors.py [--frames 120] [--seed 777]
        [--weights models/head_detector.pt [more.pt ...]]
"""

import argparse

import numpy as np

from barrierless.learning.validation import robot_labels
from barrierless.scenario import DepthNoise
from barrierless.systems.depth_noise import apply_kinect_noise
from barrierless.systems.head_detector import HeadDetectorModel
from barrierless.verification.detection_metrics import score_detector
from barrierless.verification.heldout.frames import generate_heldout_frames
from barrierless.verification.heldout.noise import kinect_like


def cell_kinect_model(depth_m, focal_px, rng):
    return apply_kinect_noise(depth_m, noise=DepthNoise(), focal_px=focal_px, rng=rng)


def perfect_depth(depth_m, focal_px, rng):
    del focal_px, rng
    noise = DepthNoise()
    z = np.asarray(depth_m, dtype=np.float64)
    inside = np.isfinite(z) & (z >= noise.min_range) & (z <= noise.max_range)
    return np.rint(np.where(inside, z, 0.0) * 1000.0).astype(np.uint16)


ERROR_MODELS = {
    "held-out errors": kinect_like,
    "cell's Kinect model": cell_kinect_model,
    "perfect depth": perfect_depth,
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=120, help="held-out frames (default 120)")
    parser.add_argument("--seed", type=int, default=777, help="held-out frame seed (default 777)")
    parser.add_argument(
        "--weights", nargs="+", default=["models/head_detector.pt"], help="weights files"
    )
    args = parser.parse_args()
    models = {w: HeadDetectorModel.load(w, num_threads=1) for w in args.weights}
    robot = robot_labels()
    print(f"{args.frames} held-out frames, seed {args.seed}; in-view heads (visible >= 0.5)")
    print("| weights | depth errors | precision / recall at 0.5 | at 0.3 | on the robot (0.5) |")
    print("|---|---|---|---|---|")
    for name, errors in ERROR_MODELS.items():
        frames = generate_heldout_frames(
            num_frames=args.frames, seed=args.seed, keep_labels=True, depth_errors=errors
        )
        for weights, model in models.items():
            scores = score_detector(
                model.detect,
                frames.depth_mm,
                frames.heads,
                labels=frames.labels,
                robot_labels=robot,
                thresholds=(0.3, 0.5),
            )
            cells = []
            for threshold in ("0.5", "0.3"):
                s = scores[threshold]["visible_0.5"]
                cells.append(
                    f"{100 * s['precision']:.1f} % / {100 * s['recall']:.1f} % "
                    f"({s['tp']} of {s['tp'] + s['fn']})"
                )
            print(
                f"| {weights} | {name} | {cells[0]} | {cells[1]} | "
                f"{scores['0.5']['robot_detections']} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
