"""The CNN OR the geometric baseline: a head either detector finds is a head.

On the held-out scene family the two detectors miss different heads (README "Perception",
`benchmarks/bench_detectors.py`), so their union misses fewer; it also adds the baseline's
false positives (raised arms, carried boxes, a robot link seen end-on). Scenario
``perception_config.detector.kind: cnn_or_geometric``; not the default.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.sensors import ImageDepth16U

from barrierless.systems.geometric_head_detector import GeometricHeadDetector
from barrierless.systems.leaf_system import WitnessFreeLeafSystem


def union_of_detections(first: np.ndarray, second: np.ndarray, tolerance_px: float) -> np.ndarray:
    """``first``'s detections, then those of ``second`` farther than ``tolerance_px`` from
    every one of ``first``'s.

    Args:
        first, second: (K, 3) ``[u, v, score]`` rows.
        tolerance_px: two detections closer than this are the same head, px (> 0).

    Returns:
        (K', 3) rows.
    """
    if not tolerance_px > 0:
        raise ValueError(f"tolerance_px={tolerance_px!r} must be > 0")
    first = np.asarray(first, dtype=float).reshape(-1, 3)
    second = np.asarray(second, dtype=float).reshape(-1, 3)
    if len(first) == 0 or len(second) == 0:
        return np.vstack([first, second])
    gaps = np.hypot(
        second[:, None, 0] - first[None, :, 0], second[:, None, 1] - first[None, :, 1]
    ).min(axis=1)
    return np.vstack([first, second[gaps > tolerance_px]])


def union_full_first(
    first: np.ndarray, second: np.ndarray, tolerance_px: float, start_score: float
) -> np.ndarray:
    """:func:`union_of_detections` of the rows scoring at least ``start_score`` (the full
    detections of the SORT tracker's low-score continuation), then those scoring lower, either
    detector's, each only farther than ``tolerance_px`` from every row before it: a low score of
    ``first`` never hides a full one of ``second`` on the same head. ``start_score`` 0: the
    plain union."""
    if start_score <= 0:
        return union_of_detections(first, second, tolerance_px)
    first = np.asarray(first, dtype=float).reshape(-1, 3)
    second = np.asarray(second, dtype=float).reshape(-1, 3)
    high_1, high_2 = first[:, 2] >= start_score, second[:, 2] >= start_score
    full = union_of_detections(first[high_1], second[high_2], tolerance_px)
    low = union_of_detections(first[~high_1], second[~high_2], tolerance_px)
    return union_of_detections(full, low, tolerance_px)


class CombinedHeadDetector(WitnessFreeLeafSystem):
    """Detects heads with the CNN and with the geometric baseline and reports both
    (:func:`union_of_detections`; the CNN's first).

    .. pydrake_system::
        name: CombinedHeadDetector
        input_ports:
        - depth_image_16u
        output_ports:
        - detections

    The ports are the other detectors' (``[u, v, score]`` rows); the output depends on the
    image alone and is cached.

    Args:
        model: the loaded CNN (a HeadDetectorModel).
        K: (3, 3) depth camera intrinsics.
        X_WC: the depth camera's pose (z up, floor at z = 0).
        score_threshold: each detector's threshold, in [0, 1].
        tolerance_px: a baseline detection closer than this to a CNN one is the same head
            (16 px: half the radius of a 0.11 m head 1.8 m from a 525 px camera; one head per
            person, after the detector, merges what lies farther apart on one head).
        start_score: with the SORT tracker's low-score continuation (``score_threshold`` is
            then its ``continue_score``), the detector's own threshold: the union of both
            detectors' detections at or above it comes first, and a lower one of either is
            added only farther than ``tolerance_px`` from all of those (a CNN score of 0.3
            never hides the baseline's 0.9 on the same head). 0: no such split.
    """

    def __init__(
        self,
        *,
        model,
        K: np.ndarray,
        X_WC: RigidTransform,
        score_threshold: float,
        tolerance_px: float = 16.0,
        start_score: float = 0.0,
    ):
        super().__init__()
        if not tolerance_px > 0:
            raise ValueError(f"tolerance_px={tolerance_px!r} must be > 0")
        self._model = model
        self._geometric = GeometricHeadDetector(K=K, X_WC=X_WC, score_threshold=score_threshold)
        self._score_threshold = float(score_threshold)
        self._tolerance_px = float(tolerance_px)
        self._start_score = float(start_score)
        self._image_port = self.DeclareAbstractInputPort(
            "depth_image_16u", AbstractValue.Make(ImageDepth16U())
        )
        self.DeclareAbstractOutputPort(
            "detections",
            lambda: AbstractValue.Make(np.zeros((0, 3))),
            self._CalcDetections,
            prerequisites_of_calc={self.input_port_ticket(self._image_port.get_index())},
        )

    def detect(self, depth_mm: np.ndarray) -> np.ndarray:
        """The union of both detectors' detections of one frame (see ``start_score``)."""
        return union_full_first(
            self._model.detect(depth_mm, self._score_threshold),
            self._geometric.detect(depth_mm),
            self._tolerance_px,
            self._start_score,
        )

    def _CalcDetections(self, context, output):
        depth = np.asarray(self._image_port.Eval(context).data)[:, :, 0]
        if depth.size == 0:
            output.set_value(np.zeros((0, 3)))
            return
        output.set_value(self.detect(depth))
