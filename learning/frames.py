"""Sets of rendered depth frames with their true heads: :func:`generate_frames` and
:class:`FrameSet` (the scenes themselves are drawn by `barrierless.learning.scenes`)."""

from __future__ import annotations

import concurrent.futures
import dataclasses
import multiprocessing
import os
import pathlib

import numpy as np
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed
from pydrake.systems.sensors import CameraConfig
from tqdm import tqdm

from barrierless.learning.scenes import SceneGenerator
from barrierless.scenario import DepthNoise, default_camera
from barrierless.systems.pinhole import camera_intrinsics


@dataclasses.dataclass
class FrameSet:
    """Depth frames with their ground-truth heads.

    Attributes:
        depth_mm: Noisy depth images, (N, H, W) uint16 millimetres, 0 = no depth.
        heads: One (K_i, 4) float array per frame, a row per person in the scene, columns u, v
            (pixel of the projected head-sphere centre; may lie outside the image), radius_px
            (radius of the disc with the area of the projected head sphere) and
            visible_fraction (head pixels in the label image, hat included, over the pixels of
            the projected head, 0..1; 0 for heads out of view or hidden).
        labels: Ground-truth label images (N, H, W) int16, or None.
        head_labels: One (K_i,) int array per frame: the render label of each row's head.
        K: The 3x3 intrinsic matrix of the depth camera.
        X_WC: The depth camera pose of each frame, (N, 4, 4).
    """

    depth_mm: np.ndarray
    heads: list[np.ndarray]
    labels: np.ndarray | None = None
    head_labels: list[np.ndarray] | None = None
    K: np.ndarray | None = None
    X_WC: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.depth_mm.shape[0])

    def save_npz(self, path: str | os.PathLike) -> None:
        """Writes the frames to a compressed ``.npz`` file (see :meth:`load_npz`).

        Args:
            path: The file to write.
        """
        counts = np.array([len(h) for h in self.heads], dtype=np.int64)
        arrays = {
            "depth_mm": self.depth_mm,
            "head_counts": counts,
            "heads": _concatenate(self.heads, (0, 4), float),
        }
        if self.labels is not None:
            arrays["labels"] = self.labels
        if self.head_labels is not None:
            arrays["head_labels"] = _concatenate(self.head_labels, (0,), np.int64)
        if self.K is not None:
            arrays["K"] = self.K
        if self.X_WC is not None:
            arrays["X_WC"] = self.X_WC
        np.savez_compressed(pathlib.Path(path), **arrays)

    @classmethod
    def load_npz(cls, path: str | os.PathLike) -> FrameSet:
        """Reads frames written by :meth:`save_npz`.

        Args:
            path: The file to read.

        Returns:
            The frames.
        """
        with np.load(pathlib.Path(path)) as data:
            counts = data["head_counts"]
            splits = np.cumsum(counts)[:-1]
            head_labels = None
            if "head_labels" in data:
                head_labels = list(np.split(data["head_labels"], splits))
            return cls(
                depth_mm=data["depth_mm"],
                heads=list(np.split(data["heads"], splits)),
                labels=data["labels"] if "labels" in data else None,
                head_labels=head_labels,
                K=data["K"] if "K" in data else None,
                X_WC=data["X_WC"] if "X_WC" in data else None,
            )


def load_npz(path: str | os.PathLike) -> FrameSet:
    """Reads frames written by :meth:`FrameSet.save_npz`."""
    return FrameSet.load_npz(path)


def _concatenate(parts: list[np.ndarray], empty_shape: tuple[int, ...], dtype) -> np.ndarray:
    if not parts:
        return np.zeros(empty_shape, dtype=dtype)
    return np.concatenate(
        [np.asarray(p, dtype=dtype).reshape((-1,) + empty_shape[1:]) for p in parts]
    )


# The generator of a worker process (see generate_frames(workers=...)), built by _start_worker.
_worker_generator: SceneGenerator | None = None
# Frames per task handed to a worker.
_CHUNK = 25


def _start_worker(camera_yaml: str, noise: DepthNoise, noise_variety: bool) -> None:
    global _worker_generator
    camera = yaml_load_typed(schema=CameraConfig, data=camera_yaml)
    _worker_generator = SceneGenerator(camera, noise, noise_variety=noise_variety)


def _render_chunk(seed: int, indices: range, keep_labels: bool) -> list:
    assert _worker_generator is not None
    return [_render(_worker_generator, seed, i, keep_labels) for i in indices]


def _render(generator: SceneGenerator, seed: int, index: int, keep_labels: bool) -> tuple:
    depth, heads, head_labels, labels, X_WC = generator.frame(
        np.random.default_rng([int(seed), int(index)]), keep_labels
    )
    return depth, heads, head_labels, labels, X_WC.GetAsMatrix4()


def generate_frames(
    *,
    num_frames: int,
    seed: int,
    camera: CameraConfig | None = None,
    noise: DepthNoise | None = None,
    noise_variety: bool = False,
    progress: bool = False,
    keep_labels: bool = False,
    workers: int = 1,
) -> FrameSet:
    """Renders randomized overhead depth frames of the cell with people and their true heads.

    Frame i draws everything (camera pose, robot pose, people, noise) from
    ``np.random.default_rng([seed, i])``, so a frame does not depend on ``num_frames`` (nor on
    ``workers``) and the same seed gives the same arrays.

    What varies: 10 % of the frames are empty, the others hold 1-6 people (mostly 1-3), 30 %
    of the multi-person frames with two or three shoulder to shoulder. A person is standing
    (1.50-1.95 m) or, 12 %, crouching (1.00-1.30 m), with a body radius of 0.17-0.26 m, a head
    radius of 0.085-0.12 m, half of them leaning (head off the body axis), a quarter with
    ellipsoid shoulders; 15 % wear a helmet, 15 % a cap with a visor; arms are down (50 %),
    one or both raised, one or both reaching, or carrying a box. 15 % of the heads are placed
    at or beyond the image border (cut or outside, bodies still in view); in 15 % of the
    frames someone stands at the table, often crouching and leaning in under the arm, which
    reaches toward them. The robot's joints are random (40 % near the routine's home pose),
    with the wrist and tool above the table. 30 % of the frames have floor crates. The camera
    is the given one, jittered by ~3 cm and ~2 degrees, and in 30 % of the frames moved (up
    to 0.6 m sideways, 3.0-3.8 m high, turned by a multiple of 90 degrees, tilted ~4 degrees).

    Args:
        num_frames: How many frames (>= 0).
        seed: The seed (an integer >= 0).
        camera: The nominal camera (default: the cell's ``default_camera()``).
        noise: The depth error model (default: ``DepthNoise()``).
        noise_variety: Draw each frame's error model around ``noise`` and add a projector
            shadow to half the frames (:mod:`barrierless.learning.noise_variety`; the
            detector's training and validation data).
        progress: Show a tqdm progress bar.
        keep_labels: Also return the ground-truth label images.
        workers: Processes rendering in parallel (1: this process). More than one starts
            fresh interpreters (``spawn``): call it from code under ``if __name__ ==
            "__main__":`` or from an installed command, and only for a few hundred frames or
            more (each worker takes ~2 s to start).

    Returns:
        The frames.

    Raises:
        ValueError: If num_frames, seed or workers is out of range or not an integer.
    """
    if int(num_frames) != num_frames or num_frames < 0:
        raise ValueError(f"num_frames={num_frames!r} must be an integer >= 0")
    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed={seed!r} must be an integer >= 0")
    if int(workers) != workers or workers < 1:
        raise ValueError(f"workers={workers!r} must be an integer >= 1")
    num_frames, seed, workers = int(num_frames), int(seed), int(workers)
    camera = default_camera() if camera is None else camera
    noise = DepthNoise() if noise is None else noise
    intrinsics = camera_intrinsics(camera)
    shape = (num_frames, intrinsics.height(), intrinsics.width())
    depth_mm = np.zeros(shape, dtype=np.uint16)
    labels = np.zeros(shape, dtype=np.int16) if keep_labels else None
    heads, head_labels = [], []
    X_WC = np.zeros((num_frames, 4, 4))

    def store(i: int, frame: tuple) -> None:
        depth_mm[i] = frame[0]
        heads.append(frame[1])
        head_labels.append(frame[2])
        if labels is not None:
            labels[i] = frame[3]
        X_WC[i] = frame[4]

    with tqdm(total=num_frames, desc="frames", disable=not progress) as bar:
        if workers == 1 or num_frames <= _CHUNK:
            generator = SceneGenerator(camera, noise, noise_variety=noise_variety)
            for i in range(num_frames):
                store(i, _render(generator, seed, i, keep_labels))
                bar.update(1)
        else:
            chunks = [range(k, min(k + _CHUNK, num_frames)) for k in range(0, num_frames, _CHUNK)]
            with concurrent.futures.ProcessPoolExecutor(
                max_workers=workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_start_worker,
                initargs=(yaml_dump_typed(camera), noise, noise_variety),
            ) as pool:
                results = pool.map(
                    _render_chunk,
                    [seed] * len(chunks),
                    chunks,
                    [keep_labels] * len(chunks),
                )
                for chunk, frames in zip(chunks, results, strict=True):
                    for i, frame in zip(chunk, frames, strict=True):
                        store(i, frame)
                    bar.update(len(chunk))
    return FrameSet(
        depth_mm=depth_mm,
        heads=heads,
        labels=labels,
        head_labels=head_labels,
        K=np.asarray(intrinsics.intrinsic_matrix(), dtype=float),
        X_WC=X_WC,
    )
