"""The held-out family's own Kinect-like depth errors (not `barrierless.systems.depth_noise`).

A structured-light camera measures disparity, so the errors are made there: the rendered depth
z (metres) becomes the disparity ``D = f b / z`` (b = 7.5 cm baseline), gets noise whose standard
deviation gives the axial sigma of Khoshelham & Elberink (2012), about 1.5 mm at 1 m and 4 cm at
5 m (``sigma_z = 1.43e-3 z^2``), half of it drawn per 4 x 4 pixel block (the correlation window of
the matcher) and half per pixel, and is rounded to 1/10 px. Holes: the projector's shadow, a band
on one side of every depth step as wide as the disparity jump (pixels that the projector, 7.5 cm
to the side, cannot light); slanted surfaces (the depth gradient steeper than 2.5 m per metre of
image plane) drop out with a probability that grows with the slant; scattered speckle dropouts;
a ragged border without depth (10-22 px on the left, 2-6 px elsewhere); depths outside 0.5-4.2 m.
"""

from __future__ import annotations

import numpy as np

BASELINE_M = 0.075
SIGMA_Z_PER_M2 = 1.43e-3
DISPARITY_STEP_PX = 0.1
RANGE_M = (0.5, 4.2)


def kinect_like(depth_m: np.ndarray, focal_px: float, rng: np.random.Generator) -> np.ndarray:
    """Noisy uint16 millimetres (0 = no depth) of a perfect depth image (metres, inf or 0 for
    no return).

    Args:
        depth_m: (H, W) rendered depth, metres.
        focal_px: The focal length in pixels.
        rng: Draws every random choice.
    """
    z = np.asarray(depth_m, dtype=np.float64)
    height, width = z.shape
    valid = np.isfinite(z) & (z > 0)
    z = np.where(valid, z, 10.0)
    fb = focal_px * BASELINE_M
    disparity = fb / z
    # sigma_D = fb sigma_z / z^2 = fb * SIGMA_Z_PER_M2: constant in disparity.
    sigma_d = fb * SIGMA_Z_PER_M2
    blocks = rng.standard_normal(((height + 3) // 4, (width + 3) // 4))
    block_noise = np.repeat(np.repeat(blocks, 4, axis=0), 4, axis=1)[:height, :width]
    pixel_noise = rng.standard_normal((height, width))
    noisy = disparity + sigma_d * np.sqrt(0.5) * (block_noise + pixel_noise)
    noisy = np.round(noisy / DISPARITY_STEP_PX) * DISPARITY_STEP_PX
    out = fb / np.maximum(noisy, 1e-6)
    keep = valid.copy()
    # Projector shadow: left of a step towards the camera (the projector sits to the right).
    jump = disparity[:, 1:] - disparity[:, :-1]  # > 0 where the right pixel is nearer
    rows, cols = np.nonzero(jump > 0.8)
    widths = np.minimum(np.round(jump[rows, cols] * 0.9).astype(int), 25)
    for w in range(1, int(widths.max(initial=0)) + 1):
        sel = widths >= w
        c = cols[sel] - w + 1
        ok = c >= 0
        keep[rows[sel][ok], c[ok]] = False
    # Slant dropouts.
    gy, gx = np.gradient(z)
    slant = np.hypot(gx, gy) * focal_px / z
    p_slant = np.clip((slant - 2.5) / 6.0, 0.0, 0.9)
    keep &= rng.random((height, width)) >= p_slant
    keep &= rng.random((height, width)) >= 0.003
    # Ragged border.
    left = rng.integers(10, 23, size=height)
    right = rng.integers(2, 7, size=height)
    columns = np.arange(width)
    keep &= (columns[None, :] >= left[:, None]) & (columns[None, :] < width - right[:, None])
    keep[: int(rng.integers(2, 7))] = False
    keep[height - int(rng.integers(2, 7)) :] = False
    keep &= (out >= RANGE_M[0]) & (out <= RANGE_M[1])
    return np.where(keep, np.round(out * 1000.0), 0).astype(np.uint16)
