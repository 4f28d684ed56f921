"""The one-camera chain's head detector, as a scenario's perception settings choose it.

Both users of the one-camera chain build it here: the safety controller's Diagram
(:mod:`barrierless.diagrams.safety_controller`) and ``barrierless perceive``'s frame-by-frame
chain (:class:`barrierless.apps.perceive.OfflineChain`), so the two cannot drift apart in the
kind, the weights or the thresholds of low-score continuation (``tracker.continue_score``).
"""

from __future__ import annotations

from barrierless.scenario import PerceptionConfig
from barrierless.systems.combined_head_detector import CombinedHeadDetector
from barrierless.systems.geometric_head_detector import GeometricHeadDetector
from barrierless.systems.leaf_system import WitnessFreeLeafSystem
from barrierless.systems.tracker import continuation_thresholds


def one_camera_detector(
    config: PerceptionConfig, *, K, X_WC
) -> tuple[WitnessFreeLeafSystem, float]:
    """The detector LeafSystem of ``config.detector.kind`` and the tracker's start score.

    With low-score continuation on (``0 < tracker.continue_score < detector.score_threshold``)
    the detector reports down to ``continue_score`` and the returned start score is
    ``score_threshold`` (the SORT tracker's ``start_score``: what may start or confirm a
    track); with it off the detector stops at ``score_threshold`` and the start score is 0.

    Args:
        config: the scenario's ``perception_config``.
        K: the camera's 3 x 3 intrinsics.
        X_WC: the camera's pose in the frame the geometric detector measures heights in.

    Returns:
        (detector, start_score). Every kind has ``detect(depth_mm) -> (K, 3) [u, v, score]``,
        the computation of its ``detections`` output.

    Raises:
        FileNotFoundError, ValueError: the CNN's weights file is missing or not one.
    """
    threshold, start_score = continuation_thresholds(
        config.detector.score_threshold, config.tracker
    )
    if config.detector.kind == "geometric":
        return GeometricHeadDetector(K=K, X_WC=X_WC, score_threshold=threshold), start_score
    # Imported here: the CNN brings torch (seconds to import), which the geometric detector and
    # a ground-truth controller never need.
    from barrierless.systems.head_detector import HeadDetector, HeadDetectorModel

    model = HeadDetectorModel.load(config.detector.weights)
    if config.detector.kind == "cnn_or_geometric":
        detector = CombinedHeadDetector(
            model=model, K=K, X_WC=X_WC, score_threshold=threshold, start_score=start_score
        )
        return detector, start_score
    return HeadDetector(model=model, score_threshold=threshold), start_score
