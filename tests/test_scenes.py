"""Randomized overhead frames for the head detector: determinism and ground truth."""

import dataclasses

import numpy as np
import pytest

from barrierless.learning.frames import FrameSet, generate_frames, load_npz
from barrierless.learning.people import (
    ACCESSORY_LABEL,
    ANTHROPOMETRY_MM,
    FIRST_BODY_LABEL,
    FIRST_HEAD_LABEL,
    NUM_ANTHROPOMETRIC_HEADS,
    TRAINING_MARGIN,
    anthropometric_range_m,
    head_semi_axes,
)
from barrierless.learning.scenes import STANDING_HEIGHT, SceneGenerator
from barrierless.models import make_cell_plant
from barrierless.scenario import DepthNoise, default_camera
from barrierless.systems.pinhole import deproject_pixels

WIDTH, HEIGHT = 640, 480


@pytest.fixture(scope="module")
def frames() -> FrameSet:
    return generate_frames(num_frames=6, seed=0, keep_labels=True)


def test_same_seed_same_frames(frames):
    again = generate_frames(num_frames=6, seed=0)
    np.testing.assert_array_equal(frames.depth_mm, again.depth_mm)
    assert len(again.heads) == 6
    for first, second in zip(frames.heads, again.heads, strict=True):
        np.testing.assert_array_equal(first, second)
    np.testing.assert_array_equal(frames.X_WC, again.X_WC)
    assert again.labels is None
    # A frame depends on (seed, index) only.
    prefix = generate_frames(num_frames=2, seed=0)
    np.testing.assert_array_equal(prefix.depth_mm, frames.depth_mm[:2])
    other = generate_frames(num_frames=2, seed=1)
    assert not np.array_equal(other.depth_mm, frames.depth_mm[:2])


def test_shapes_and_types(frames):
    assert len(frames) == 6
    assert frames.depth_mm.shape == (6, HEIGHT, WIDTH) and frames.depth_mm.dtype == np.uint16
    assert frames.labels.shape == (6, HEIGHT, WIDTH) and frames.labels.dtype == np.int16
    assert frames.X_WC.shape == (6, 4, 4) and frames.K.shape == (3, 3)
    for heads, labels in zip(frames.heads, frames.head_labels, strict=True):
        assert heads.ndim == 2 and heads.shape[1] == 4 and len(labels) == len(heads)
        assert np.all((heads[:, 3] >= 0) & (heads[:, 3] <= 1)) and np.all(heads[:, 2] > 10)
    # The camera is the cell's, jittered or moved; the border band has no depth.
    assert not frames.depth_mm[:, :, :8].any() and not frames.depth_mm[:, :4].any()
    heights = frames.X_WC[:, 2, 3]
    assert np.all((heights > 2.9) & (heights < 3.9))


def test_heads_lie_on_their_labels(frames):
    checked = 0
    for labels, heads, head_labels in zip(
        frames.labels, frames.heads, frames.head_labels, strict=True
    ):
        present = set(np.unique(labels[(labels >= FIRST_HEAD_LABEL) & (labels < 300)]))
        assert present <= set(head_labels.tolist())
        for (u, v, radius_px, visible), label in zip(heads, head_labels, strict=True):
            count = int(np.sum(labels == label))
            assert (count > 0) == (visible > 0)
            inside = radius_px < u < WIDTH - radius_px and radius_px < v < HEIGHT - radius_px
            if visible > 0.95 and inside:
                assert labels[int(round(v)), int(round(u))] == label
                # The visible head (a hard hat's brim widens it by up to 45 %) matches radius_px.
                assert 0.85 < np.sqrt(count / np.pi) / radius_px < 1.5
                checked += 1
    assert checked >= 3


def is_person(labels: np.ndarray) -> np.ndarray:
    """Body, head, hat, arm and carried-box pixels (floor crates are not people)."""
    return (labels >= FIRST_BODY_LABEL) & (labels <= ACCESSORY_LABEL)


def test_empty_frames_have_no_people(frames):
    empty = [i for i, heads in enumerate(frames.heads) if len(heads) == 0]
    assert empty, "seed 0 should include an empty frame among its first 6; pick another seed"
    for i in empty:
        assert frames.head_labels[i].shape == (0,)
        assert not is_person(frames.labels[i]).any()
    busy = [i for i, heads in enumerate(frames.heads) if np.any(heads[:, 3] > 0)]
    assert busy and all(is_person(frames.labels[i]).any() for i in busy)


def test_pose_and_intrinsics_match_the_images():
    """Noise-free table-top pixels deproject onto the table top (z = 0.75 m)."""
    frame_set = generate_frames(
        num_frames=4, seed=2, noise=DepthNoise(enabled=False), keep_labels=True
    )
    cell = make_cell_plant()
    table_label = int(cell.plant.GetBodyByName("table_link").index())
    rows, cols = np.nonzero(np.ones((HEIGHT, WIDTH), dtype=bool))
    uv = np.column_stack([cols, rows]).astype(float)
    seen = 0
    for depth_mm, labels, X_WC in zip(
        frame_set.depth_mm, frame_set.labels, frame_set.X_WC, strict=True
    ):
        table = (labels.reshape(-1) == table_label) & (depth_mm.reshape(-1) > 0)
        if table.sum() < 1000:
            continue
        p_W = deproject_pixels(frame_set.K, X_WC, uv[table], depth_mm.reshape(-1)[table] / 1000.0)
        assert abs(np.median(p_W[:, 2]) - 0.75) < 0.002
        floor = (labels.reshape(-1) == 1) & (depth_mm.reshape(-1) > 0)
        p_W = deproject_pixels(frame_set.K, X_WC, uv[floor], depth_mm.reshape(-1)[floor] / 1000.0)
        assert np.abs(p_W[:, 2]).max() < 0.002
        seen += 1
    assert seen >= 2


def test_save_and_load(frames, tmp_path):
    path = tmp_path / "frames.npz"
    frames.save_npz(path)
    loaded = load_npz(path)
    np.testing.assert_array_equal(loaded.depth_mm, frames.depth_mm)
    np.testing.assert_array_equal(loaded.labels, frames.labels)
    assert [h.shape for h in loaded.heads] == [h.shape for h in frames.heads]
    for first, second in zip(loaded.heads, frames.heads, strict=True):
        np.testing.assert_array_equal(first, second)
    for first, second in zip(loaded.head_labels, frames.head_labels, strict=True):
        np.testing.assert_array_equal(first, second)
    np.testing.assert_array_equal(loaded.X_WC, frames.X_WC)
    bare = dataclasses.replace(frames, labels=None, head_labels=None, K=None, X_WC=None)
    bare.save_npz(path)
    assert FrameSet.load_npz(path).labels is None


def test_arguments():
    with pytest.raises(ValueError, match="num_frames"):
        generate_frames(num_frames=-1, seed=0)
    with pytest.raises(ValueError, match="seed"):
        generate_frames(num_frames=1, seed=-3)
    camera = default_camera()
    camera.width, camera.height, camera.center_x, camera.center_y = 320, 240, None, None
    small = generate_frames(num_frames=1, seed=0, camera=camera)
    assert small.depth_mm.shape == (1, 240, 320)
    assert small.K[0, 2] == pytest.approx(159.5)


def test_bodies_cover_the_anthropometric_range():
    axes = head_semi_axes()
    measures = ("head_length", "head_breadth", "head_height")
    p5 = np.array([ANTHROPOMETRY_MM[m][0] for m in measures]) / 2000
    p95 = np.array([ANTHROPOMETRY_MM[m][1] for m in measures]) / 2000
    # The pool holds both extremes; every anthropometric head lies inside the training ranges.
    np.testing.assert_allclose(axes[0], p5)
    np.testing.assert_allclose(axes[NUM_ANTHROPOMETRIC_HEADS - 1], p95)
    for k, m in enumerate(measures):
        lo, hi = anthropometric_range_m(m, TRAINING_MARGIN)
        assert np.all(2 * axes[:NUM_ANTHROPOMETRIC_HEADS, k] >= lo - 1e-9)
        assert np.all(2 * axes[:NUM_ANTHROPOMETRIC_HEADS, k] <= hi + 1e-9)
    # Heads are not spheres (length > breadth), except the cell's stand-ins.
    assert np.all(axes[:NUM_ANTHROPOMETRIC_HEADS, 0] > axes[:NUM_ANTHROPOMETRIC_HEADS, 1])
    stature = anthropometric_range_m("stature")
    assert STANDING_HEIGHT[0] <= stature[0] and STANDING_HEIGHT[1] >= stature[1]


def test_people_vary_as_people_do():
    generator = SceneGenerator(default_camera(), DepthNoise())
    rng = np.random.default_rng(4)
    people = [
        generator._sample_person(
            rng, {"head": set(), "body": set(), "shoulders": set(), "neck": set()}
        )
        for _ in range(300)
    ]
    assert {p.hat for p in people} == {None, "cap", "hardhat", "hood"}
    assert {p.arms for p in people} >= {"none", "raise_one", "reach_both", "box"}
    assert any(p.bend > 0.5 for p in people) and any(p.height < 1.3 for p in people)
    assert any(p.hair for p in people) and any(p.shoulders is None for p in people)
    yaws = np.array([p.yaw + p.head_yaw for p in people])
    assert np.ptp(np.mod(yaws, 2 * np.pi)) > 5.5  # heads at any yaw
    widths = [
        generator.pool.shoulders[p.shoulders].size[0] for p in people if p.shoulders is not None
    ]
    lo, hi = anthropometric_range_m("shoulder_breadth_bideltoid")
    assert min(widths) < lo / 2 + 0.02 and max(widths) > hi / 2 - 0.02
