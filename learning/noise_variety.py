"""Depth-error variety for the training family: a depth sensor is not one noise model.

The shipped CNN was trained on frames through one fixed Kinect model
(:class:`barrierless.scenario.DepthNoise`'s defaults: holes on both sides of every depth edge
with probability 0.5). Scored on the held-out family's bodies (120 frames, seed 777, score 0.5),
it found 45 % of the heads through the held-out family's own depth errors, 81 % through the
cell's Kinect model, and **none** on perfect depth: it had learned the ring of holes around a
head, an artefact of one error model, as much as the head. So each training frame draws its
own error model here:

- :func:`sample_depth_noise`: the cell's model with every parameter drawn over a wide range
  (axial noise 0-3x, disparity step 0-1/4 px, edge holes with probability 0-1 above an edge
  jump of 2-15 cm, dropouts 1e-4-2e-2, border bands 0-16 px), and 10 % of the frames perfect
  depth (rounded to millimetres only);
- :func:`projector_shadow`: a structured-light sensor's projector sits beside its camera
  (7.5 cm on a Kinect v1), so the background just beside a foreground edge, on the
  projector's side, gets no pattern and no depth. Computed from the geometry, not drawn
  as noise: a pixel is shadowed when a nearer pixel on its row throws the pattern past it
  (a running maximum of the projector column u + s d(u), d = f b / z the disparity in pixels).

None of this shares code with the held-out family (``barrierless.verification.heldout``): the
variety is written from the sensor's geometry and the cell's own model's parameters.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from barrierless.scenario import DepthNoise

PERFECT_DEPTH_SHARE = 0.1
"""Share of the varied frames with no depth error at all (millimetre rounding only)."""
SHADOW_SHARE = 0.5
"""Share of the varied frames with a projector shadow (its side drawn per frame)."""


def sample_depth_noise(rng: np.random.Generator, nominal: DepthNoise) -> DepthNoise:
    """One frame's error model: ``nominal`` with its parameters drawn over wide ranges.

    Args:
        rng: The frame's generator (a fixed number of draws per call).
        nominal: The cell's model; its baseline, axial_z0 and range are kept.

    Returns:
        The frame's DepthNoise (``enabled`` False for a perfect-depth frame).
    """
    draws = rng.random(9)
    if draws[0] < PERFECT_DEPTH_SHARE:
        return dataclasses.replace(nominal, enabled=False)
    axial_scale = 3.0 * draws[1]
    return dataclasses.replace(
        nominal,
        enabled=True,
        axial_a=nominal.axial_a * axial_scale,
        axial_b=nominal.axial_b * axial_scale,
        disparity_step=0.25 * draws[2],
        edge_jump=0.02 + 0.13 * draws[3],
        edge_hole_probability=float(draws[4]),
        dropout_probability=float(10.0 ** (-4.0 + 2.3 * draws[5])),
        border_px=[int(16 * d) for d in rng.random(4)],
    )


def projector_shadow(
    depth_m: np.ndarray, *, focal_px: float, baseline_m: float, side: int
) -> np.ndarray:
    """The pixels a structured-light projector beside the camera cannot light.

    Args:
        depth_m: (H, W) depth along the optical axis, metres; inf, 0 or nan: no return.
        focal_px: Focal length, pixels.
        baseline_m: Projector-to-camera offset along the image rows, metres (> 0).
        side: +1 when the shadow falls toward larger u (the projector on the side of
            smaller u), -1 for the other side.

    Returns:
        (H, W) bool, True where the pixel is in the projector's shadow.

    Raises:
        ValueError: side not +-1, focal_px or baseline_m not > 0, or depth not 2-D.
    """
    if side not in (1, -1):
        raise ValueError(f"side={side!r} must be +1 or -1")
    if not (focal_px > 0 and baseline_m > 0):
        raise ValueError(f"focal_px={focal_px!r} and baseline_m={baseline_m!r} must be > 0")
    depth = np.asarray(depth_m, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"depth_m.shape={depth.shape!r} must be (H, W)")
    if side < 0:
        depth = depth[:, ::-1]
    valid = np.isfinite(depth) & (depth > 0)
    disparity = np.zeros_like(depth)
    np.divide(focal_px * baseline_m, depth, out=disparity, where=valid)
    columns = np.arange(depth.shape[1], dtype=np.float64)
    projector_u = np.where(valid, columns + disparity, -np.inf)
    reach = np.maximum.accumulate(projector_u, axis=1)
    shadow = np.zeros_like(valid)
    # Half a pixel of tolerance: a smooth slope lit at a grazing angle stays lit.
    shadow[:, 1:] = valid[:, 1:] & (reach[:, :-1] > projector_u[:, 1:] + 0.5)
    return shadow[:, ::-1] if side < 0 else shadow
