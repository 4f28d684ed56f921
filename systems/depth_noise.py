"""The Kinect v1-like depth error model: perfect rendered depth in, noisy millimetres out.

:func:`apply_kinect_noise` adds axial noise, disparity quantization, holes at depth edges,
dropouts, a blind border band and the measurable range to a depth image, drawing everything
from a numpy Generator; :class:`barrierless.systems.camera.KinectDepthModel` calls it once per
captured frame.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np
from scipy.special import ndtri

from barrierless.scenario import DepthNoise

# A depth larger than any measurable one, standing in for "no return" in the edge test.
_NO_RETURN_M = np.float32(1.0e4)
# The 3x3 neighbourhood of the edge test.
_KERNEL_3X3 = np.ones((3, 3), dtype=np.uint8)
# Largest value a uint16 millimetre image can hold.
_MAX_MM = 65535


@functools.cache
def _standard_normal_table() -> np.ndarray:
    """Quantiles of the standard normal at (k + 1/2) / 2^16, k = 0 .. 2^16 - 1 (float32)."""
    table = ndtri((np.arange(1 << 16, dtype=np.float64) + 0.5) / (1 << 16)).astype(np.float32)
    table.setflags(write=False)
    return table


def _standard_normal(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Standard normal float32 draws by inverse-CDF lookup of uniform 16-bit integers.

    About five times faster than ``Generator.standard_normal`` for an image; the draws are
    exact quantiles of 65536 equally likely levels (tails to +-4.3 sigma).
    """
    return np.take(_standard_normal_table(), rng.integers(0, 1 << 16, size=shape, dtype=np.uint16))


def check_noise(noise: DepthNoise) -> None:
    """Raises ValueError, quoting the value, when a parameter of ``noise`` is out of its range."""
    for name in ("axial_a", "axial_b", "disparity_step", "edge_jump", "min_range"):
        value = getattr(noise, name)
        if not value >= 0:
            raise ValueError(f"noise.{name}={value!r} must be >= 0")
    if noise.disparity_step > 0 and not noise.baseline > 0:
        raise ValueError(f"noise.baseline={noise.baseline!r} must be > 0")
    for name in ("edge_hole_probability", "dropout_probability"):
        value = getattr(noise, name)
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"noise.{name}={value!r} must be in [0, 1]")
    if not noise.max_range > noise.min_range:
        raise ValueError(
            f"noise.max_range={noise.max_range!r} must be > min_range={noise.min_range!r}"
        )
    border = list(noise.border_px)
    if len(border) != 4 or any(int(b) != b or b < 0 for b in border):
        raise ValueError(
            f"noise.border_px={noise.border_px!r} must be 4 integers >= 0 [left, right, top, bottom]"
        )


def apply_kinect_noise(
    depth_m: np.ndarray, *, noise: DepthNoise, focal_px: float, rng: np.random.Generator
) -> np.ndarray:
    """Turns a perfect depth image into a Kinect v1-like millimetre depth image.

    In order: pixels whose 3x3 neighbourhood spans more than ``noise.edge_jump`` (a missing
    return counts as infinitely far) are dropped with ``noise.edge_hole_probability``; axial
    Gaussian noise with sigma_z = axial_a + axial_b (z - axial_z0)^2 is added; the depth is
    quantized in disparity, d = focal_px * baseline / z rounded to multiples of
    ``disparity_step`` pixels, which spaces the depth levels by
    z^2 * disparity_step / (focal_px * baseline); isolated pixels drop out with
    ``dropout_probability``; the border band ``border_px`` and depths outside
    [min_range, max_range] become 0. With ``noise.enabled`` false the image is only rounded
    to millimetres (no return -> 0, beyond 65.535 m -> 0).

    Args:
        depth_m: Depth along the optical axis, metres, shape (H, W) (or (H, W, 1), as Drake
            images hold it); inf, 0, negative or nan mean no return.
        noise: The error model's parameters.
        focal_px: The focal length in pixels (the disparity's scale).
        rng: The source of all random draws (a fixed number of draws per call order, so a
            seeded generator replays the same image).

    Returns:
        The depth in millimetres, shape (H, W), uint16, 0 where there is no depth.

    Raises:
        ValueError: If the image is not 2-D, ``focal_px`` is not > 0 or a noise parameter is
            out of its range.
    """
    depth = np.asarray(depth_m, dtype=np.float32)
    if depth.ndim == 3 and depth.shape[2] == 1:
        depth = depth[:, :, 0]
    if depth.ndim != 2:
        raise ValueError(f"depth_m.shape={np.shape(depth_m)!r} must be (H, W)")
    if not focal_px > 0:
        raise ValueError(f"focal_px={focal_px!r} must be > 0")
    valid = np.isfinite(depth) & (depth > 0)
    if not noise.enabled:
        mm = np.rint(np.where(valid, depth, np.float32(0)) * np.float32(1000.0))
        mm[mm > _MAX_MM] = 0
        return mm.astype(np.uint16)
    check_noise(noise)
    height, width = depth.shape

    # Holes at depth discontinuities (the projector's shadow and the matcher's failures).
    returns = np.where(valid, depth, _NO_RETURN_M)
    span = cv2.dilate(returns, _KERNEL_3X3, borderType=cv2.BORDER_REPLICATE)
    span -= cv2.erode(returns, _KERNEL_3X3, borderType=cv2.BORDER_REPLICATE)
    edge = np.flatnonzero(valid & (span > np.float32(noise.edge_jump)))
    holes = edge[rng.random(edge.size) < noise.edge_hole_probability]

    # Axial noise, growing with the square of the depth: z += (a + b (z - z0)^2) N(0, 1).
    z = np.where(valid, depth, np.float32(0))
    noise_m = z - np.float32(noise.axial_z0)
    np.square(noise_m, out=noise_m)
    noise_m *= np.float32(noise.axial_b)
    noise_m += np.float32(noise.axial_a)
    noise_m *= _standard_normal(rng, z.shape)
    z += noise_m

    # Disparity quantization: d = f b / z rounded to multiples of the disparity step.
    if noise.disparity_step > 0:
        scale = np.float32(focal_px * noise.baseline / noise.disparity_step)
        with np.errstate(divide="ignore", invalid="ignore"):
            steps = np.rint(np.divide(scale, z, out=noise_m), out=noise_m)
            np.divide(scale, steps, out=z)
    measured = valid & (z >= noise.min_range) & (z <= noise.max_range)

    # Isolated dropouts: a binomial count of uniformly placed pixels.
    count = rng.binomial(height * width, noise.dropout_probability)
    dropouts = rng.integers(0, height * width, size=count)

    z *= np.float32(1000.0)
    z *= measured
    mm = np.rint(z, out=z).astype(np.uint16)
    flat = mm.reshape(-1)
    flat[holes] = 0
    flat[dropouts] = 0
    left, right, top, bottom = (int(b) for b in noise.border_px)
    mm[:, :left] = 0
    mm[:, width - right :] = 0
    mm[:top, :] = 0
    mm[height - bottom :, :] = 0
    return mm
