"""Detection metrics: one frame's detections matched to its labelled heads (pure numpy).

The one definition of detection matching, used by the head detector's validation metrics
(`barrierless.learning.training`) and by the evaluation of a recording
(:func:`barrierless.verification.zone_metrics.detection_metrics`). Per frame, at a score
threshold:

* A **positive** is a labelled head with ``visible_fraction >= min_visible_fraction`` (by default
  :data:`IN_VIEW_VISIBLE_FRACTION`: the head is in view) whose centre pixel lies inside the
  image (``0 <= u <= W - 1`` and ``0 <= v <= H - 1``), or the heads a caller marks positive.
* A **don't-care** head is any other head with ``visible_fraction > 0`` (barely visible, or
  centred outside the image): a detection within ``radius_px + 8`` px of its centre is neither
  a true nor a false positive, and missing it is not a miss.
* Detections are taken by decreasing score; each is matched to the nearest unmatched
  positive within ``max(8 px, 0.5 * radius_px)`` of its centre (a **true positive**),
  otherwise ignored if near a don't-care head, otherwise it is a **false positive**.
  Unmatched positives are **false negatives**.
* precision = TP / (TP + FP), recall = TP / (TP + FN), F1 their harmonic mean (1 when the
  denominator is 0), summed over all frames of the set.
"""

from __future__ import annotations

import dataclasses

import numpy as np

IN_VIEW_VISIBLE_FRACTION = 0.5
"""A head is *in view* when at least this share of its projected disc is visible in the label
image (what a person labelling the frames would mark: half a head or more). The one value for
"in view": the evaluation's zone table counts the frame-operator pairs of in-view operators, and
its detector metrics and the detector's validation entry ``visible_0.5`` count in-view heads as
positives. (The training targets use a looser threshold of their own, see
``barrierless.learning.dataset.LABEL_VISIBLE_FRACTION``.)"""
MATCH_MIN_PX = 8.0
"""Smallest match tolerance, full-resolution pixels."""
MATCH_RADIUS_FRACTION = 0.5
"""Match tolerance as a fraction of the head's image radius (the larger tolerance applies)."""


def positive_heads(
    heads: np.ndarray,
    image_shape: tuple[int, int],
    min_visible_fraction: float = IN_VIEW_VISIBLE_FRACTION,
) -> np.ndarray:
    """Which heads (M, 4) ``u, v, radius_px, visible_fraction`` are positives: at least
    ``min_visible_fraction`` visible and centred inside the (H, W) image."""
    h, w = image_shape
    u, v, vis = heads[:, 0], heads[:, 1], heads[:, 3]
    return (vis >= min_visible_fraction) & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)


@dataclasses.dataclass
class MatchResult:
    """Counts of one frame (or a sum of frames); see the module docstring."""

    tp: int = 0
    fp: int = 0
    fn: int = 0
    errors_px: list[float] = dataclasses.field(default_factory=list)

    def __iadd__(self, other: MatchResult) -> MatchResult:
        self.tp += other.tp
        self.fp += other.fp
        self.fn += other.fn
        self.errors_px.extend(other.errors_px)
        return self

    def as_dict(self) -> dict:
        """precision, recall, f1, counts, mean and max centre error of the true positives."""
        precision = self.tp / (self.tp + self.fp) if self.tp + self.fp else 1.0
        recall = self.tp / (self.tp + self.fn) if self.tp + self.fn else 1.0
        f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
        errors = np.asarray(self.errors_px)
        return {
            "precision": precision,
            "recall": recall,
            "f1": f1,
            "tp": self.tp,
            "fp": self.fp,
            "fn": self.fn,
            "mean_error_px": float(errors.mean()) if errors.size else float("nan"),
            "max_error_px": float(errors.max()) if errors.size else float("nan"),
        }


def match_detections(
    detections: np.ndarray,
    heads: np.ndarray,
    *,
    image_shape: tuple[int, int] | None = None,
    min_visible_fraction: float = IN_VIEW_VISIBLE_FRACTION,
    positive: np.ndarray | None = None,
) -> MatchResult:
    """Matches one frame's detections to its labelled heads (see the module docstring).

    Args:
        detections: (K, 3) ``u, v, score``.
        heads: (M, 4) ``u, v, radius_px, visible_fraction``.
        image_shape: (H, W) of the frame (for :func:`positive_heads`).
        min_visible_fraction: Visible fraction of a positive.
        positive: (M,) bool, the positives, given instead of ``image_shape`` and
            ``min_visible_fraction`` (e.g. a recording's in-view heads).

    Returns:
        TP, FP, FN and the centre errors of the true positives, pixels.
    """
    detections = np.asarray(detections, dtype=float).reshape(-1, 3)
    heads = np.asarray(heads, dtype=float).reshape(-1, 4)
    if positive is None:
        if image_shape is None:
            raise ValueError("match_detections needs image_shape or positive")
        positive = positive_heads(heads, image_shape, min_visible_fraction)
    positive = np.asarray(positive, dtype=bool).reshape(len(heads))
    dont_care = ~positive & (heads[:, 3] > 0)
    tolerance = np.maximum(MATCH_MIN_PX, MATCH_RADIUS_FRACTION * heads[:, 2])
    matched = np.zeros(len(heads), dtype=bool)
    result = MatchResult()
    for det in detections[np.argsort(-detections[:, 2], kind="stable")]:
        distance = np.hypot(heads[:, 0] - det[0], heads[:, 1] - det[1])
        candidates = positive & ~matched & (distance <= tolerance)
        if candidates.any():
            k = int(np.argmin(np.where(candidates, distance, np.inf)))
            matched[k] = True
            result.tp += 1
            result.errors_px.append(float(distance[k]))
        elif not (dont_care & (distance <= heads[:, 2] + MATCH_MIN_PX)).any():
            result.fp += 1
    result.fn = int((positive & ~matched).sum())
    return result


def score_detector(
    detect,
    depth_mm: np.ndarray,
    heads: list[np.ndarray],
    *,
    labels: np.ndarray | None = None,
    robot_labels=(),
    thresholds: tuple[float, ...] = (0.5,),
    visible_fractions: tuple[float, ...] = (0.3, IN_VIEW_VISIBLE_FRACTION),
) -> dict:
    """Precision and recall of a detector on labelled frames, per score threshold and per
    positive's visible fraction, and the detections that fall on the robot.

    Args:
        detect: ``detect(depth_mm_frame, score_threshold) -> (K, 3) u, v, score``.
        depth_mm: (N, H, W) uint16 frames.
        heads: Per frame, (M, 4) ``u, v, radius_px, visible_fraction``.
        labels: (N, H, W) label images, for the robot test (None: not counted).
        robot_labels: The render labels of the robot's bodies.
        thresholds: Score thresholds.
        visible_fractions: The least visible fraction of a positive, one entry each.

    Returns:
        ``{f"{threshold:g}": {f"visible_{fraction:g}": MatchResult.as_dict(), ...,
        "robot_detections": int}}``: a robot detection is one whose pixel shows the robot.
    """
    image_shape = tuple(depth_mm.shape[1:])
    robot = np.asarray(sorted(robot_labels), dtype=np.int64)
    lowest = min(thresholds)
    totals = {(t, f): MatchResult() for t in thresholds for f in visible_fractions}
    on_robot = dict.fromkeys(thresholds, 0)
    for i, frame in enumerate(depth_mm):
        detections = np.asarray(detect(frame, lowest), dtype=float).reshape(-1, 3)
        for t in thresholds:
            kept = detections[detections[:, 2] >= t]
            for f in visible_fractions:
                totals[t, f] += match_detections(
                    kept, heads[i], image_shape=image_shape, min_visible_fraction=f
                )
            if labels is not None and len(kept) and robot.size:
                u = np.clip(np.round(kept[:, 0]).astype(int), 0, image_shape[1] - 1)
                v = np.clip(np.round(kept[:, 1]).astype(int), 0, image_shape[0] - 1)
                on_robot[t] += int(np.isin(labels[i][v, u], robot).sum())
    return {
        f"{t:g}": {
            **{f"visible_{f:g}": totals[t, f].as_dict() for f in visible_fractions},
            "robot_detections": on_robot[t],
        }
        for t in thresholds
    }
