"""The head detector's data: randomized frames (cached), net inputs, training targets and
augmentation.

Data: :func:`barrierless.learning.frames.generate_frames` renders randomized overhead depth
frames, each through a depth error model of its own (``noise_variety``, :data:`NOISE_VARIETY`;
:mod:`barrierless.learning.noise_variety`); the training set uses seed ``seed * 1000 + 1`` and the validation set seed
``seed * 1000 + 2`` (:func:`data_seeds`). Evaluations of the shipped weights must use other
seeds (the shipped weights use ``seed = 0``: data seeds 1 and 2).

Targets: Gaussian bumps (sigma = radius / 3, in cells) peaked at each positive's cell (a head at
least :data:`LABEL_VISIBLE_FRACTION` visible, centred in the image), with the don't-care heads'
cells masked out, and the sub-cell offsets at the peaks.

Augmentation (drawn from the run's torch.Generator): a rot90 of the whole batch with
probability 1/2, per-frame horizontal and vertical flips (each 1/2), and a per-frame offset of
the heights uniform in +-5 cm (an error of the per-frame floor estimate, as if the camera were
up to 5 cm higher or lower); labels are transformed with the frames.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import sys
import zipfile

import numpy as np

from barrierless.learning.frames import generate_frames
from barrierless.systems.head_detector import Preprocessing, preprocess_depth
from barrierless.torch_import import torch
from barrierless.verification.detection_metrics import positive_heads

LABEL_VISIBLE_FRACTION = 0.3
"""Heads at least this visible (and centred in the image) are the positives the net is trained
on, and the positives of the detector's main validation metrics. Deliberately looser than "in
view" (:data:`barrierless.verification.detection_metrics.IN_VIEW_VISIBLE_FRACTION`, 0.5): the
net also learns heads that are partly hidden or cut by the border, so it finds the in-view ones
with margin; heads between the two are what a detector may or may not report."""
NOISE_VARIETY = True
"""The training and validation frames draw a depth error model per frame (and a projector
shadow for half of them) instead of the cell's one model."""
DEPTH_OFFSET_M = 0.05
"""Half-range of the height-offset augmentation (an error of the floor estimate), metres."""


def data_seeds(seed: int) -> dict[str, int]:
    """The ``generate_frames`` seeds of a training run: train ``seed * 1000 + 1``, val
    ``seed * 1000 + 2``."""
    return {"train": seed * 1000 + 1, "val": seed * 1000 + 2}


@dataclasses.dataclass
class PreparedFrames:
    """Frames turned into net inputs, with their labels.

    Attributes:
        inputs: (N, 2, h, w) float16 preprocessed frames.
        heads: Per frame, (K_i, 4) float64 ``u, v, radius_px, visible_fraction``.
        image_shape: (H, W) of the full-resolution frames.
    """

    inputs: torch.Tensor
    heads: list[np.ndarray]
    image_shape: tuple[int, int]

    def __len__(self) -> int:
        return len(self.heads)


def prepare_frames(
    depth_mm: np.ndarray, heads: list[np.ndarray], *, preprocessing: Preprocessing
) -> PreparedFrames:
    """Preprocesses (N, H, W) uint16 frames in chunks into float16 net inputs.

    Args:
        depth_mm: (N, H, W) uint16 millimetres.
        heads: Per frame, (K_i, 4) ``u, v, radius_px, visible_fraction``.
        preprocessing: The input transform.

    Returns:
        The prepared frames.
    """
    if len(heads) != len(depth_mm):
        raise ValueError(f"{len(heads)} head arrays for {len(depth_mm)} frames")
    chunks = [
        preprocess_depth(depth_mm[i : i + 256], preprocessing=preprocessing).to(torch.float16)
        for i in range(0, len(depth_mm), 256)
    ]
    d = preprocessing.downsample
    inputs = (
        torch.cat(chunks)
        if chunks
        else torch.zeros(
            (0, 2, depth_mm.shape[1] // d, depth_mm.shape[2] // d), dtype=torch.float16
        )
    )
    return PreparedFrames(
        inputs=inputs,
        heads=[np.asarray(h, dtype=np.float64).reshape(-1, 4) for h in heads],
        image_shape=(int(depth_mm.shape[1]), int(depth_mm.shape[2])),
    )


def load_or_generate(
    *, num_frames: int, seed: int, data_cache: pathlib.Path | None, progress: bool
) -> tuple[np.ndarray, list[np.ndarray]]:
    """``generate_frames(num_frames=num_frames, seed=seed, noise_variety=NOISE_VARIETY)``: its
    depth frames and heads, read
    from / written to the folder ``data_cache`` (uncompressed .npz) when given.

    Frame i of ``generate_frames`` depends on (seed, i) only, so the first frames of a cached
    larger set of the same seed serve as well.
    """
    cache_file = None
    if data_cache is not None:
        stem = f"head_frames_{'varied_' if NOISE_VARIETY else ''}seed{seed}"
        cache_file = pathlib.Path(data_cache) / f"{stem}_n{num_frames}.npz"
        cached = sorted(
            (int(f.stem.rpartition("_n")[2]), f)
            for f in pathlib.Path(data_cache).glob(f"{stem}_n*.npz")
            if f.stem.rpartition("_n")[2].isdigit()
        )
        for n, f in cached:
            if n >= num_frames:
                try:
                    with np.load(f) as data:
                        counts = data["counts"]
                        heads = (
                            np.split(data["heads"], np.cumsum(counts)[:-1]) if len(counts) else []
                        )
                        return data["depth_mm"][:num_frames], [
                            h.reshape(-1, 4) for h in heads[:num_frames]
                        ]
                except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as e:
                    # Written whole or not at all (a rename), so damaged by something else: the
                    # frames are made again (and a cache of this size written anew).
                    print(
                        f"barrierless: data cache {f} cannot be read ({type(e).__name__}: {e}); "
                        "making its frames again",
                        file=sys.stderr,
                    )
    frames = generate_frames(
        num_frames=num_frames, seed=seed, noise_variety=NOISE_VARIETY, progress=progress
    )
    depth_mm, heads = frames.depth_mm, [np.asarray(h, float).reshape(-1, 4) for h in frames.heads]
    if cache_file is not None:
        cache_file.parent.mkdir(parents=True, exist_ok=True)
        tmp = cache_file.with_name(cache_file.stem + ".partial.npz")
        np.savez(
            tmp,
            depth_mm=depth_mm,
            heads=np.concatenate([np.zeros((0, 4))] + heads),
            counts=np.array([len(h) for h in heads], dtype=np.int64),
        )
        tmp.replace(cache_file)
    return depth_mm, heads


def make_targets(
    heads: list[np.ndarray],
    *,
    image_shape: tuple[int, int],
    grid_shape: tuple[int, int],
    stride: int,
) -> tuple[torch.Tensor, ...]:
    """Training targets of a batch at the heatmap resolution.

    Args:
        heads: Per frame, (K_i, 4) ``u, v, radius_px, visible_fraction``.
        image_shape: (H, W) full-resolution size.
        grid_shape: (h, w) heatmap size.
        stride: Full-resolution pixels per cell.

    Returns:
        heat (N, h, w) Gaussian bumps, peaks (N, h, w) 1 at positives' cells, weight (N, h, w)
        0 on don't-care heads, offsets (N, 2, h, w) at the peaks; float32.
    """
    n = len(heads)
    gh, gw = grid_shape
    heat = np.zeros((n, gh, gw), np.float32)
    peaks = np.zeros((n, gh, gw), np.float32)
    weight = np.ones((n, gh, gw), np.float32)
    offsets = np.zeros((n, 2, gh, gw), np.float32)
    rows, cols = np.mgrid[0:gh, 0:gw].astype(np.float32)
    for b, frame_heads in enumerate(heads):
        if len(frame_heads) == 0:
            continue
        positive = positive_heads(frame_heads, image_shape, LABEL_VISIBLE_FRACTION)
        for (u, v, radius, vis), is_positive in zip(frame_heads, positive, strict=True):
            cu, cv, r = u / stride, v / stride, radius / stride
            if is_positive:
                j = min(int(math.floor(cu)), gw - 1)
                i = min(int(math.floor(cv)), gh - 1)
                sigma = max(r / 3.0, 0.4)
                bump = np.exp(-((cols - j) ** 2 + (rows - i) ** 2) / (2 * sigma**2))
                np.maximum(heat[b], bump, out=heat[b])
                peaks[b, i, j] = 1.0
                offsets[b, :, i, j] = (cu - j, cv - i)
            elif vis > 0:
                near = np.hypot(cols + 0.5 - cu, rows + 0.5 - cv) <= r + 0.5
                weight[b][near] = 0.0
        weight[b][peaks[b] > 0] = 1.0
    return tuple(torch.from_numpy(a) for a in (heat, peaks, weight, offsets))


def augment(
    inputs: torch.Tensor,
    heads: list[np.ndarray],
    *,
    image_shape: tuple[int, int],
    preprocessing: Preprocessing,
    generator: torch.Generator,
) -> tuple[torch.Tensor, list[np.ndarray], tuple[int, int]]:
    """Random rot90 (whole batch), flips and depth offsets (per frame); see the module docstring.

    Returns:
        The augmented inputs, heads (transformed copies) and full-resolution image shape.
    """
    n = len(heads)
    heads = [h.copy() for h in heads]
    height, width = image_shape
    x = inputs.to(torch.float32)
    if torch.rand((), generator=generator) < 0.5:
        # torch.rot90 (counter-clockwise): pixel (row v, column u) -> (row W - 1 - u, column v).
        x = torch.rot90(x, 1, dims=(2, 3))
        for h in heads:
            h[:, 0], h[:, 1] = h[:, 1].copy(), width - 1 - h[:, 0]
        height, width = width, height
    flip_u = torch.rand(n, generator=generator) < 0.5
    flip_v = torch.rand(n, generator=generator) < 0.5
    x = torch.where(flip_u[:, None, None, None], x.flip(3), x)
    x = torch.where(flip_v[:, None, None, None], x.flip(2), x)
    for b, h in enumerate(heads):
        if flip_u[b]:
            h[:, 0] = width - 1 - h[:, 0]
        if flip_v[b]:
            h[:, 1] = height - 1 - h[:, 1]
    offset_m = (torch.rand(n, generator=generator) * 2 - 1) * DEPTH_OFFSET_M
    shift = (offset_m / preprocessing.height_scale_m)[:, None, None]
    x[:, 0] = x[:, 0] - shift * (x[:, 1] > 0)
    return x, heads, (height, width)
