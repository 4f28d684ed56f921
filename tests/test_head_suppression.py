"""One head per person (systems/head_suppression.py): hand-placed points, synthetic depth
frames whose geometry is known, and the LeafSystem."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.sensors import ImageDepth16U

from barrierless.systems.head_suppression import (
    MIN_HEAD_BREADTH_M,
    OneHeadPerPerson,
    detection_points,
    one_head_per_person,
    suppress_duplicate_heads,
)
from barrierless.systems.pinhole import project_points

K = np.array([[525.0, 0.0, 319.5], [0.0, 525.0, 239.5], [0.0, 0.0, 1.0]])
# Straight down from 3.45 m: camera z along world -z.
X_WC = RigidTransform(RollPitchYaw(np.pi, 0.0, 0.0), [0.0, 0.0, 3.45])


def _frame(bumps) -> np.ndarray:
    """Floor at z = 0 with flat discs at the given (x, y, top height, radius) in the world."""
    v, u = np.mgrid[0:480, 0:640].astype(float)
    depth = np.full((480, 640), 3450.0)
    for x, y, top, radius in bumps:
        ((cu, cv),) = project_points(K, X_WC, [[x, y, top]])
        r_px = 525.0 * radius / (3.45 - top)
        inside = (u - cu) ** 2 + (v - cv) ** 2 <= r_px**2
        depth[inside] = np.minimum(depth[inside], (3.45 - top) * 1000.0)
    return np.round(depth).astype(np.uint16)


def _detections(points, scores=None) -> np.ndarray:
    uv = project_points(K, X_WC, np.asarray(points, dtype=float))
    scores = np.linspace(0.9, 0.6, len(uv)) if scores is None else np.asarray(scores)
    return np.column_stack([uv, scores])


def test_the_highest_of_close_points_is_kept():
    points = np.array(
        [
            [0.00, 0.00, 1.50],  # a shoulder ...
            [0.08, 0.00, 1.75],  # ... 8 cm from its head, 25 cm lower
            [0.50, 0.00, 1.60],  # another person, 0.42 m from that head
            [0.50, 0.13, 1.62],  # a second detection 13 cm from him, higher: his head
            [np.nan, np.nan, np.nan],  # no depth: kept, suppresses nothing
        ]
    )
    assert one_head_per_person(points).tolist() == [False, True, False, True, True]
    # Exactly at the separation is two heads.
    pair = np.array([[0.0, 0.0, 1.7], [MIN_HEAD_BREADTH_M, 0.0, 1.6]])
    assert one_head_per_person(pair).tolist() == [True, True]
    assert one_head_per_person(pair, min_separation_m=0.15).tolist() == [True, False]
    assert one_head_per_person(np.zeros((0, 3))).shape == (0,)


def test_a_low_score_detection_never_suppresses_a_full_one():
    # A hand 6 cm from a head and 10 cm above it, scored under the detector's threshold (a
    # continuation-only detection): the head stays, the hand goes.
    points = np.array([[0.06, 0.0, 1.85], [0.0, 0.0, 1.75]])
    assert one_head_per_person(points).tolist() == [True, False]
    assert one_head_per_person(points, low=np.array([True, False])).tolist() == [False, True]
    # Two low ones: the higher stays, as between full ones.
    assert one_head_per_person(points, low=np.array([True, True])).tolist() == [True, False]
    detections = _detections(points, scores=[0.3, 0.9])
    depth = _frame([(0.06, 0.0, 1.85, 0.05), (0.0, 0.0, 1.75, 0.05)])
    kept = suppress_duplicate_heads(detections, depth, K, X_WC, start_score=0.5)
    np.testing.assert_array_equal(kept, detections[1:])


def test_detection_points_read_the_depth_at_the_pixel():
    depth = _frame([(0.3, -0.2, 1.80, 0.08)])
    detections = _detections([[0.3, -0.2, 1.80], [1.0, 0.5, 0.0]])
    points = detection_points(detections, depth, K, X_WC)
    np.testing.assert_allclose(points, [[0.3, -0.2, 1.80], [1.0, 0.5, 0.0]], atol=2e-3)
    depth[:] = 0
    assert np.isnan(detection_points(detections, depth, K, X_WC)).all()


def test_a_shoulder_detection_beside_a_head_is_removed_and_two_people_are_not():
    head, shoulder = (0.40, 0.10, 1.78, 0.08), (0.40, 0.20, 1.52, 0.06)
    neighbour = (0.40, 0.10 + 0.42, 1.60, 0.08)  # the smallest bideltoid breadth away
    depth = _frame([shoulder, head, neighbour])
    detections = _detections([shoulder[:3], head[:3], neighbour[:3]], scores=[0.9, 0.8, 0.7])
    kept = suppress_duplicate_heads(detections, depth, K, X_WC)
    np.testing.assert_array_equal(kept, detections[[1, 2]])


def test_the_leaf_system_filters_its_frame():
    head, hand = (-0.2, 0.0, 1.70, 0.08), (-0.2, -0.1, 1.45, 0.05)
    depth = _frame([head, hand])
    detections = _detections([hand[:3], head[:3]])
    system = OneHeadPerPerson(K=K, X_WC=X_WC)
    context = system.CreateDefaultContext()
    image = ImageDepth16U(640, 480)
    image.mutable_data[:, :, 0] = depth
    system.GetInputPort("depth_image_16u").FixValue(context, image)
    system.GetInputPort("detections").FixValue(context, detections)
    out = system.GetOutputPort("detections").Eval(context)
    np.testing.assert_array_equal(out, detections[[1]])
    with pytest.raises(ValueError, match="min_separation_m=0"):
        OneHeadPerPerson(K=K, X_WC=X_WC, min_separation_m=0)
