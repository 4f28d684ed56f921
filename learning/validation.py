"""The head detector's validation on both scene families (``barrierless train-detector``'s
report, and a check of any weights file).

* **training family**: the validation frames of the run (``generate_frames`` with the run's
  validation seed, ``data_seeds(seed)["val"]``): the same generator as the training frames, other
  frames. A figure from it says how well the net learned its own renderer's people.
* **held-out family**: frames of `barrierless.verification.heldout` (its own bodies, noise,
  clutter and sampler), never used for training, tuning or model selection. Its figure is the
  one that says how well the detector finds people it was not shown.

Both are scored by :func:`barrierless.verification.detection_metrics.score_detector` through
the shipped inference path (``HeadDetectorModel.detect``), with the label images to count the
detections that fall on the robot.
"""

from __future__ import annotations

import pathlib

from barrierless.learning.dataset import NOISE_VARIETY, data_seeds
from barrierless.learning.frames import generate_frames
from barrierless.models import GRIPPER_MODEL_NAME, UR3_MODEL_NAME, make_cell_plant
from barrierless.verification.detection_metrics import score_detector
from barrierless.verification.heldout.frames import generate_heldout_frames

HELDOUT_VALIDATION_SEED = 1_000_000
"""The held-out family's validation seed (its generator shares nothing with training's)."""
THRESHOLDS = (0.3, 0.5, 0.7)


def robot_labels() -> set[int]:
    """The render labels of the arm's and the gripper's bodies (their body indices)."""
    plant = make_cell_plant().plant
    labels = set()
    for name in (UR3_MODEL_NAME, GRIPPER_MODEL_NAME):
        labels |= {int(i) for i in plant.GetBodyIndices(plant.GetModelInstanceByName(name))}
    return labels


def validate_families(
    weights: str | pathlib.Path,
    *,
    seed: int,
    num_val: int,
    num_heldout: int,
    heldout_seed: int = HELDOUT_VALIDATION_SEED,
    num_threads: int | None = None,
    progress: bool = False,
) -> dict:
    """Scores a weights file on both families (see the module docstring).

    Args:
        weights: The weights file (or package URL).
        seed: The training run's seed (its validation frames are data seed ``seed * 1000 + 2``).
        num_val: Training-family validation frames.
        num_heldout: Held-out frames.
        heldout_seed: The held-out frames' seed.
        num_threads: torch threads for the detector (None: torch's).
        progress: Show progress bars.

    Returns:
        ``{"training": {...}, "heldout": {...}}``, each with its frames, seed and the
        :func:`score_detector` table per threshold.
    """
    from barrierless.systems.head_detector import HeadDetectorModel  # deferred: torch

    model = HeadDetectorModel.load(weights, num_threads=num_threads)
    robot = robot_labels()
    out = {}
    val_seed = data_seeds(seed)["val"]
    frames = generate_frames(
        num_frames=num_val,
        seed=val_seed,
        noise_variety=NOISE_VARIETY,
        keep_labels=True,
        progress=progress,
    )
    out["training"] = {
        "frames": num_val,
        "seed": val_seed,
        "generator": "barrierless.learning.frames.generate_frames",
        "by_threshold": score_detector(
            model.detect,
            frames.depth_mm,
            frames.heads,
            labels=frames.labels,
            robot_labels=robot,
            thresholds=THRESHOLDS,
        ),
    }
    del frames
    held = generate_heldout_frames(
        num_frames=num_heldout, seed=heldout_seed, keep_labels=True, progress=progress
    )
    out["heldout"] = {
        "frames": num_heldout,
        "seed": heldout_seed,
        "generator": "barrierless.verification.heldout.frames.generate_heldout_frames",
        "by_threshold": score_detector(
            model.detect,
            held.depth_mm,
            held.heads,
            labels=held.labels,
            robot_labels=robot,
            thresholds=THRESHOLDS,
        ),
    }
    return out


def families_table(families: dict, threshold: str = "0.5") -> str:
    """A markdown table of precision / recall per family at a threshold (in-view heads, >= 0.5
    visible, and the training positives, >= 0.3 visible) and the robot detections."""
    lines = [
        "| family | frames | precision (vis >= 0.5) | recall (vis >= 0.5) | precision (vis >= 0.3) "
        "| recall (vis >= 0.3) | detections on the robot |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in ("training", "heldout"):
        entry = families[name]
        row = entry["by_threshold"][threshold]
        strict, loose = row["visible_0.5"], row["visible_0.3"]
        lines.append(
            f"| {name} | {entry['frames']} | {100 * strict['precision']:.2f} % | "
            f"{100 * strict['recall']:.2f} % | {100 * loose['precision']:.2f} % | "
            f"{100 * loose['recall']:.2f} % | {row['robot_detections']} |"
        )
    return "\n".join(lines) + "\n"
