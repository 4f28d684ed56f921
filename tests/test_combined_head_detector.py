"""The CNN OR the geometric baseline (systems/combined_head_detector.py): the union rule, the
LeafSystem with a stand-in CNN, and the cell closed loop with kind cnn_or_geometric."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.sensors import ImageDepth16U

from barrierless.scenario import DepthNoise
from barrierless.systems.combined_head_detector import (
    CombinedHeadDetector,
    union_full_first,
    union_of_detections,
)
from barrierless.systems.depth_noise import apply_kinect_noise
from barrierless.systems.pinhole import project_points

K = np.array([[525.0, 0.0, 319.5], [0.0, 525.0, 239.5], [0.0, 0.0, 1.0]])
X_WC = RigidTransform(RollPitchYaw(np.pi, 0.0, 0.0), [0.0, 0.0, 3.45])  # straight down


def test_the_union_adds_only_what_the_first_did_not_find():
    cnn = np.array([[100.0, 100.0, 0.9], [300.0, 200.0, 0.7]])
    geometric = np.array([[104.0, 98.0, 0.6], [500.0, 400.0, 0.8], [300.0, 230.0, 0.5]])
    union = union_of_detections(cnn, geometric, tolerance_px=16.0)
    np.testing.assert_array_equal(union, np.vstack([cnn, geometric[[1, 2]]]))
    np.testing.assert_array_equal(union_of_detections(np.zeros((0, 3)), geometric, 16.0), geometric)
    np.testing.assert_array_equal(union_of_detections(cnn, np.zeros((0, 3)), 16.0), cnn)
    with pytest.raises(ValueError, match="tolerance_px=0"):
        union_of_detections(cnn, geometric, 0)


def test_with_continuation_a_low_score_never_hides_a_full_one():
    cnn = np.array([[100.0, 100.0, 0.3], [300.0, 200.0, 0.7], [500.0, 50.0, 0.28]])
    geometric = np.array([[105.0, 100.0, 0.9], [302.0, 201.0, 0.4], [40.0, 40.0, 0.3]])
    union = union_full_first(cnn, geometric, 16.0, start_score=0.5)
    # Full ones first (the CNN's 0.7, the baseline's 0.9), then the low ones far from them.
    np.testing.assert_array_equal(
        union, np.vstack([cnn[[1]], geometric[[0]], cnn[[2]], geometric[[2]]])
    )
    # Without the split the CNN's 0.3 would have hidden the baseline's 0.9 on the same head.
    plain = union_of_detections(cnn, geometric, 16.0)
    assert not np.any(plain[:, 2] == 0.9)
    np.testing.assert_array_equal(union_full_first(cnn, geometric, 16.0, 0.0), plain)


class _BlindCnn:
    """A stand-in for the CNN that always reports one fixed detection."""

    def __init__(self, rows):
        self.rows = np.asarray(rows, dtype=float)
        self.thresholds = []

    def detect(self, depth_mm, score_threshold):
        self.thresholds.append(score_threshold)
        return self.rows


def _floating_head(xy, crown, radius=0.1) -> np.ndarray:
    """Depth of a sphere (a head standing clear of its surroundings) over the floor."""
    v, u = np.mgrid[0:480, 0:640].astype(float)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    rays_W = rays @ X_WC.rotation().matrix().T
    o = X_WC.translation() - np.array([xy[0], xy[1], crown - radius])
    b = 2.0 * rays_W @ o
    a = np.einsum("...i,...i->...", rays_W, rays_W)
    disc = b * b - 4 * a * (o @ o - radius**2)
    t = (-b - np.sqrt(np.where(disc >= 0, disc, 0.0))) / (2 * a)
    depth = np.where(disc >= 0, t, 3.45)
    return apply_kinect_noise(
        depth, noise=DepthNoise(), focal_px=K[0, 0], rng=np.random.default_rng(4)
    )


def test_the_system_reports_the_cnns_heads_and_the_baselines_other_ones():
    depth = _floating_head((0.3, -0.2), 1.75)
    (head_uv,) = project_points(K, X_WC, [[0.3, -0.2, 1.75 - 0.115]])
    elsewhere = [[100.0, 400.0, 0.8]]
    cnn = _BlindCnn(elsewhere)
    system = CombinedHeadDetector(model=cnn, K=K, X_WC=X_WC, score_threshold=0.5)
    context = system.CreateDefaultContext()
    image = ImageDepth16U(640, 480)
    image.mutable_data[:, :, 0] = depth
    system.GetInputPort("depth_image_16u").FixValue(context, image)
    out = system.GetOutputPort("detections").Eval(context)
    assert len(out) == 2 and cnn.thresholds == [0.5]
    np.testing.assert_array_equal(out[0], elsewhere[0])
    assert np.hypot(*(out[1, :2] - head_uv)) < 4.0, (out, head_uv)
    # The CNN finding the same head: reported once, the CNN's.
    cnn.rows = np.array([[head_uv[0] + 3.0, head_uv[1], 0.9]])
    context = system.CreateDefaultContext()
    system.GetInputPort("depth_image_16u").FixValue(context, image)
    np.testing.assert_array_equal(system.GetOutputPort("detections").Eval(context), cnn.rows)


def test_the_cell_with_both_detectors_sees_every_head(three_people_records):
    from barrierless.verification.zone_metrics import detection_metrics

    records = three_people_records("cnn_or_geometric")
    assert len(records) >= 14
    d = detection_metrics(records)
    assert d["false_negatives"] == 0 and d["false_positives"] == 0, d
