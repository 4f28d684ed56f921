"""One head per person: detections closer together than two heads can be are one person.

A detector that scores pixels (the CNN) can fire twice on one person: on the head and on a
shoulder, a raised hand or a hat's brim beside it. Two real heads cannot be that close:
their centres are at least one head breadth apart even when they touch, and the smallest adult
head breadth is 140 mm (ANSUR II, 5th percentile of women; README "Perception", the anthropometry
table). :func:`one_head_per_person` lifts every detection to the point the depth image shows
at its pixel (the top of whatever was detected), and of detections whose points lie closer
than ``min_separation_m`` horizontally keeps only the highest: a head stands above the
shoulders and hands around it. A detection without depth around its pixel cannot be placed and
is kept (the cautious side).

What it costs: two people cheek to cheek (head centres under 140 mm apart) are reported as one,
the taller; a hand held above one's own head within 140 mm of it is reported instead of the head.
Both stay within 140 mm of the person, and the second person reappears, after the tracker's
``min_hits`` frames, as soon as they part.

:class:`OneHeadPerPerson` is the LeafSystem between the detector and the tracker.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.sensors import ImageDepth16U

from barrierless.systems.leaf_system import WitnessFreeLeafSystem
from barrierless.systems.pinhole import check_intrinsics, deproject_pixels

# The smallest adult head breadth (ANSUR II, 5th percentile of women), m.
MIN_HEAD_BREADTH_M = 0.14


def detection_points(
    detections: np.ndarray,
    depth_mm: np.ndarray,
    K: np.ndarray,
    X_WC: RigidTransform | np.ndarray,
    *,
    window_px: int = 2,
) -> np.ndarray:
    """The world point each detection's pixel sees: the median valid depth of the
    (2 window_px + 1)^2 pixels around it, deprojected.

    Args:
        detections: (M, >= 2) rows starting with the pixel (u, v).
        depth_mm: (H, W) depth image, millimetres, 0 = no depth.
        K: (3, 3) intrinsics.
        X_WC: the depth camera's pose in the world (z up).
        window_px: half-size of the window around the pixel.

    Returns:
        (M, 3) world points; a row of nan where the window has no depth.
    """
    detections = np.asarray(detections, dtype=float)
    if detections.size == 0:
        return np.zeros((0, 3))
    detections = detections.reshape(len(detections), -1)
    depth_mm = np.asarray(depth_mm)
    if depth_mm.ndim != 2:
        raise ValueError(f"depth_mm must be a 2-D image; got shape {depth_mm.shape}")
    height, width = depth_mm.shape
    ranges = np.full(len(detections), np.nan)
    for i, (u, v) in enumerate(detections[:, :2]):
        if not (np.isfinite(u) and np.isfinite(v)):
            continue
        cu, cv = int(round(u)), int(round(v))
        window = depth_mm[
            max(cv - window_px, 0) : min(cv + window_px + 1, height),
            max(cu - window_px, 0) : min(cu + window_px + 1, width),
        ]
        valid = window[window > 0]
        if valid.size:
            ranges[i] = float(np.median(valid)) / 1000.0
    points = np.full((len(detections), 3), np.nan)
    placed = np.isfinite(ranges)
    if placed.any():
        points[placed] = deproject_pixels(K, X_WC, detections[placed, :2], ranges[placed])
    return points


def one_head_per_person(
    points_W: np.ndarray,
    *,
    min_separation_m: float = MIN_HEAD_BREADTH_M,
    low: np.ndarray | None = None,
) -> np.ndarray:
    """Which detections to keep: of points closer than ``min_separation_m`` horizontally, the
    highest (ties: the first); points with nan are always kept and suppress nothing. Points
    flagged in ``low`` (the tracker's continuation-only detections) come after all the others:
    one never suppresses a full detection, however high it lies.

    Args:
        points_W: (M, 3) world points (z up) of the detections.
        min_separation_m: the least horizontal distance between two heads, m (> 0).
        low: (M,) bool, or None (none is low).

    Returns:
        (M,) bool mask of the detections kept.
    """
    if not min_separation_m > 0:
        raise ValueError(f"min_separation_m={min_separation_m!r} must be > 0")
    points_W = np.asarray(points_W, dtype=float).reshape(-1, 3)
    keep = np.ones(len(points_W), dtype=bool)
    placed = np.flatnonzero(np.isfinite(points_W).all(axis=1))
    kept: list[int] = []
    rank = -points_W[placed, 2]
    if low is not None:
        rank = np.where(np.asarray(low, dtype=bool)[placed], rank + 1e9, rank)
    for i in placed[np.argsort(rank, kind="stable")]:
        if kept:
            gaps = np.hypot(*(points_W[kept, :2] - points_W[i, :2]).T)
            if gaps.min() < min_separation_m:
                keep[i] = False
                continue
        kept.append(int(i))
    return keep


def suppress_duplicate_heads(
    detections: np.ndarray,
    depth_mm: np.ndarray,
    K: np.ndarray,
    X_WC: RigidTransform | np.ndarray,
    *,
    min_separation_m: float = MIN_HEAD_BREADTH_M,
    start_score: float = 0.0,
) -> np.ndarray:
    """The detections of one frame with one head per person (order kept); those scoring
    under ``start_score`` (continuation-only, see :func:`one_head_per_person`) never
    suppress the others."""
    detections = np.asarray(detections, dtype=float).reshape(-1, 3)
    if len(detections) < 2:
        return detections
    points = detection_points(detections, depth_mm, K, X_WC)
    keep = one_head_per_person(
        points, min_separation_m=min_separation_m, low=detections[:, 2] < start_score
    )
    return detections[keep]


class OneHeadPerPerson(WitnessFreeLeafSystem):
    """Removes a detector's second detections on one person (:func:`suppress_duplicate_heads`).

    .. pydrake_system::
        name: OneHeadPerPerson
        input_ports:
        - detections
        - depth_image_16u
        output_ports:
        - detections

    Both ports carry what the detector's do: ``[u, v, score]`` rows, and the frame they came
    from. The output depends on the inputs alone and is cached.

    Args:
        K: (3, 3) depth camera intrinsics.
        X_WC: the depth camera's pose (z up, floor at z = 0).
        min_separation_m: the least horizontal distance between two heads, m.
        start_score: detections scoring under this are continuation-only and never
            suppress the others (0: none is).
    """

    def __init__(
        self,
        *,
        K: np.ndarray,
        X_WC: RigidTransform,
        min_separation_m: float = MIN_HEAD_BREADTH_M,
        start_score: float = 0.0,
    ):
        super().__init__()
        if not min_separation_m > 0:
            raise ValueError(f"min_separation_m={min_separation_m!r} must be > 0")
        self._start_score = float(start_score)
        self._K = check_intrinsics(K)
        self._X_WC = RigidTransform(X_WC)
        self._min_separation_m = float(min_separation_m)
        self._detections_port = self.DeclareAbstractInputPort(
            "detections", AbstractValue.Make(np.zeros((0, 3)))
        )
        self._image_port = self.DeclareAbstractInputPort(
            "depth_image_16u", AbstractValue.Make(ImageDepth16U())
        )
        self.DeclareAbstractOutputPort(
            "detections",
            lambda: AbstractValue.Make(np.zeros((0, 3))),
            self._CalcDetections,
            prerequisites_of_calc={self.all_input_ports_ticket()},
        )

    def _CalcDetections(self, context, output):
        detections = self._detections_port.Eval(context)
        if len(detections) < 2:
            output.set_value(np.asarray(detections, dtype=float).reshape(-1, 3))
            return
        depth = np.asarray(self._image_port.Eval(context).data)[:, :, 0]
        output.set_value(
            suppress_duplicate_heads(
                detections,
                depth,
                self._K,
                self._X_WC,
                min_separation_m=self._min_separation_m,
                start_score=self._start_score,
            )
        )
