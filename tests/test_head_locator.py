"""World heads of several cameras: every head fitted on every camera, or on its best one only."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from test_head_ellipsoid import _camera, lagging_heads, render_ellipsoids

from barrierless.scenario import DepthNoise
from barrierless.systems.depth_noise import apply_kinect_noise
from barrierless.systems.head_ellipsoid import EllipsoidFitParams, fit_head_ellipsoids
from barrierless.systems.head_locator import (
    HeadLocator,
    best_views,
    locate_heads,
    locate_heads_of_cameras,
)
from barrierless.systems.pinhole import project_points

K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])
# Two straight-down cameras 1.2 m apart along y.
CAMERAS = [
    (K, RigidTransform(RollPitchYaw(np.pi, 0, 0), [0.0, -0.6, 3.45])),
    (K, RigidTransform(RollPitchYaw(np.pi, 0, 0), [0.0, 0.6, 3.45])),
]
AXES = np.array([0.075, 0.1, 0.115])
# (x, y, crown): one head under both cameras (nearer camera 0's axis), one under each alone.
HEADS = [(0.3, -0.1, 1.80), (0.2, -1.0, 1.65), (-0.3, 1.0, 1.75)]


def _scene(seed=3):
    rng = np.random.default_rng(seed)
    heads = [(np.array([x, y, crown - AXES[2]]), AXES, 0.4) for x, y, crown in HEADS]
    frames, detections = [], []
    for K_c, X_WC in CAMERAS:
        depth_m = render_ellipsoids(K_c, X_WC, heads)
        frames.append(
            apply_kinect_noise(
                depth_m, noise=DepthNoise(border_px=[0, 0, 0, 0]), focal_px=525.0, rng=rng
            )
        )
        uv = project_points(K_c, X_WC, np.array([h[0] for h in heads]))
        inside = (uv[:, 0] > 20) & (uv[:, 0] < 620) & (uv[:, 1] > 20) & (uv[:, 1] < 460)
        detections.append(np.column_stack([uv[inside] + 0.5, np.full(inside.sum(), 0.9)]))
    return frames, detections


def test_the_scene_has_one_head_under_both_cameras_and_one_under_each():
    _, detections = _scene()
    assert [len(d) for d in detections] == [2, 2]


def test_best_camera_fits_each_head_once_on_the_camera_nearest_overhead():
    frames, detections = _scene()
    chosen, group_of = best_views(frames, CAMERAS, detections, merge_radius=0.2)
    # Three heads, each fitted once: the shared one on camera 0 (0.58 m off its axis against
    # 0.76 m off camera 1's), the others on the one camera that sees them.
    assert sum(int(c.sum()) for c in chosen) == 3
    assert len({int(g) for gs in group_of for g in gs}) == 3
    every = locate_heads_of_cameras(frames, CAMERAS, detections, head_radius=0.11)
    best = locate_heads_of_cameras(frames, CAMERAS, detections, head_radius=0.11, fit="best_camera")
    assert best.shape == every.shape and np.all(best[:, 3] == 1.0)
    np.testing.assert_array_equal(best[:, 4:], every[:, 4:])  # camera, pixel, score kept
    truth = np.array([h[:2] for h in HEADS])
    for rows in (every, best):
        nearest = np.min(np.linalg.norm(rows[:, None, :2] - truth[None], axis=2), axis=1)
        assert nearest.max() < 0.01, nearest
    # The shared head's two rows carry camera 0's fit, identical to every_camera's camera-0 row.
    under_both = [r for r in range(len(best)) if np.linalg.norm(best[r, :2] - truth[0]) < 0.05]
    assert len(under_both) == 2 and set(best[under_both, 4]) == {0.0, 1.0}
    camera_0 = [r for r in under_both if best[r, 4] == 0][0]
    np.testing.assert_allclose(best[under_both, :3], np.tile(every[camera_0, :3], (2, 1)))
    # The heads seen by one camera only are fitted as before.
    alone = [r for r in range(len(best)) if r not in under_both]
    np.testing.assert_allclose(best[alone], every[alone], atol=1e-9)


def _shared_head_on_camera_0(detections):
    """Camera 0's detection row of the head both cameras see, and its pixel (u, v)."""
    pixel = project_points(*CAMERAS[0], np.array([[*HEADS[0][:2], HEADS[0][2] - 0.115]]))[0]
    row = int(np.argmin(np.hypot(*(detections[0][:, :2] - pixel).T)))
    return row, np.round(detections[0][row, :2]).astype(int)


def _best_and_every_with_camera_0_chosen(frames, detections, row):
    """best_camera's and every_camera's heads, after checking that camera 0's view of the
    shared head is the chosen one; and camera 1's row of that head among them."""
    chosen, group_of = best_views(frames, CAMERAS, detections, merge_radius=0.2)
    other = int(np.flatnonzero(group_of[1] == group_of[0][row])[0])
    assert chosen[0][row] and not chosen[1][other]
    best = locate_heads_of_cameras(frames, CAMERAS, detections, head_radius=0.11, fit="best_camera")
    every = locate_heads_of_cameras(frames, CAMERAS, detections, head_radius=0.11)
    return best, every, len(detections[0]) + other


def test_a_chosen_view_without_a_crown_falls_back_to_the_other_camera():
    frames, detections = _scene()
    # Camera 0 loses the shared head's depth but for the one pixel of its detection: the
    # detection still has a point (so both cameras' detections are one head, camera 0 chosen),
    # but too little depth for a start, so camera 1's own fit is used.
    row, (u, v) = _shared_head_on_camera_0(detections)
    holed = frames[0].copy()
    kept = holed[v, u]
    holed[v - 40 : v + 40, u - 40 : u + 40] = 0
    holed[v, u] = kept
    best, every, other = _best_and_every_with_camera_0_chosen([holed, frames[1]], detections, row)
    # Camera 0's row of that head is not measured (ray at the nominal height), camera 1's is
    # its own fit, as every_camera gives them: the world tracker fuses them to camera 1's fit.
    assert best[row, 3] == 0.0
    np.testing.assert_allclose(best, every, atol=1e-9)
    assert np.linalg.norm(best[other, :2] - HEADS[0][:2]) < 0.01


def test_a_chosen_view_that_fits_no_head_falls_back_to_the_other_camera():
    frames, detections = _scene()
    # Camera 0 sees the shared head as a flat top (a hat's board, say): its crown is read, its
    # fit refused; camera 1's own fit decides whether the head is head-shaped.
    row, (u, v) = _shared_head_on_camera_0(detections)
    flat = frames[0].copy()
    flat[v - 45 : v + 45, u - 45 : u + 45] = round((3.45 - HEADS[0][2]) * 1000)
    best, every, other = _best_and_every_with_camera_0_chosen([flat, frames[1]], detections, row)
    assert best[row, 3] == 1.0 and best[row, 8] == 0.0  # crown read, no head shape
    assert best[other, 8] == 1.0  # camera 1 fitted it
    np.testing.assert_allclose(best, every, atol=1e-9)


def test_a_camera_without_detections_changes_nothing():
    frames, detections = _scene()
    # A third camera (the first one's pose) that detects nothing this instant.
    cameras = [*CAMERAS, CAMERAS[0]]
    best = locate_heads_of_cameras(
        frames + [frames[0]],
        cameras,
        detections + [np.zeros((0, 3))],
        head_radius=0.11,
        fit="best_camera",
    )
    alone = locate_heads_of_cameras(
        frames, CAMERAS, detections, head_radius=0.11, fit="best_camera"
    )
    np.testing.assert_array_equal(best, alone)


def test_bad_fit_settings_are_refused_quoting_the_value():
    frames, detections = _scene()
    with pytest.raises(ValueError, match="fit='best'"):
        locate_heads_of_cameras(frames, CAMERAS, detections, head_radius=0.11, fit="best")
    with pytest.raises(ValueError, match="merge_radius=0.0"):
        HeadLocator(cameras=CAMERAS, head_radius=0.11, fit="best_camera", merge_radius=0.0)
    with pytest.raises(ValueError, match="fit='all'"):
        HeadLocator(cameras=CAMERAS, head_radius=0.11, fit="all")


def test_a_flat_box_top_at_head_height_is_measured_but_not_head_shaped():
    """A carried box (a 0.3 m square top at 1.45 m) fires the detector in the held-out family:
    its crown is read, but no upright head ellipsoid fits it; the heads beside it fit."""
    frames, detections = _scene()
    K_0, X_WC = CAMERAS[0]
    depth_m = render_ellipsoids(
        K_0, X_WC, [(np.array([x, y, crown - AXES[2]]), AXES, 0.4) for x, y, crown in HEADS]
    )
    corners = project_points(K_0, X_WC, np.array([[-0.6, -0.75, 1.45], [-0.3, -0.45, 1.45]]))
    (u0, v0), (u1, v1) = np.sort(np.round(corners).astype(int), axis=0)
    depth_m[v0:v1, u0:u1] = 3.45 - 1.45
    frame = apply_kinect_noise(
        depth_m,
        noise=DepthNoise(border_px=[0, 0, 0, 0]),
        focal_px=525.0,
        rng=np.random.default_rng(5),
    )
    box = project_points(K_0, X_WC, np.array([[-0.45, -0.6, 1.45 - AXES[2]]]))
    rows = np.vstack([detections[0], np.column_stack([box, [0.9]])])
    heads = locate_heads_of_cameras(
        [frame, frames[1]], CAMERAS, [rows, detections[1]], head_radius=0.11
    )
    on_box = np.linalg.norm(heads[:, :2] - [-0.45, -0.6], axis=1) < 0.1
    assert on_box.sum() == 1
    assert heads[on_box, 3] == 1.0 and abs(heads[on_box, 2][0] - 1.45) < 0.02  # the crown read
    assert heads[on_box, 8] == 0.0  # ... off no head
    np.testing.assert_array_equal(heads[~on_box, 8], 1.0)


def test_the_fused_head_shape_counts_fits_from_the_detector_pixel_only():
    """The fused chain keeps one start (FUSED_FIT_PARAMS): the further starts turn refused fits
    into accepted ones, and its head-shape rule, which keeps false heads from becoming tracks,
    counts accepted fits (README, "More starts, judged on fresh seeds")."""
    K_c, X_WC = _camera()
    differs = 0
    for _, depth_mm, uv in lagging_heads():  # one of them refused from one start
        pixel = np.array([[*uv, 0.9]])
        shaped = locate_heads(depth_mm, K_c, X_WC, pixel, camera=0, head_radius=0.11)[0, 8]
        one, more = (
            fit_head_ellipsoids(depth_mm, K_c, X_WC, pixel[:, :2], params=params).fitted[0]
            for params in (EllipsoidFitParams(extra_starts=0), EllipsoidFitParams())
        )
        assert bool(shaped) == bool(one)
        differs += one != more
    assert differs >= 1
