"""Head centres of upright ellipsoidal heads, fitted for all heads of a frame at once (numpy).

The position estimator (`barrierless.systems.position_estimator`) calls
:func:`fit_head_ellipsoids` once per frame with every measured track's pixel.

Model (frame R: z up, floor at z = 0). A head is an upright ellipsoid: centre c, any yaw, two
horizontal semi-axes (breadth / 2, length / 2) and a vertical semi-axis h (head height / 2).
Its surface is s(q) = 1 with

    s(q)^2 = d_xy^T P d_xy + d_z^2 / h^2,   d = q - c,

P a symmetric 2 x 2 matrix (P = R(yaw) diag(1/a^2, 1/b^2) R(yaw)^T: no yaw angle, so a round
head is no singular case). A sphere of radius r is P = I / r^2 with h = r.

**The point reported** is the centre c of the best-fit ellipsoid whose vertical semi-axis is
the stated ``head_half_height`` h = 0.115 m (half an adult head's height, chin to crown, about
0.23 m: DIN 33402 / ANSUR II put it at about 0.21-0.25 m); the crown (the standing height) is
c_z + h, straight above the centre whatever the yaw. So c is the crown minus 0.115 m, placed
horizontally over the crown. The horizontal shape (P: breadth, length, yaw) is fitted. h is
not: seen from above, the camera sees the head's upper half, and Kinect depth (5 mm noise,
1 cm quantization steps at 1.8 m) fixes it poorly and with a bias (a fit with h free shrank
it from 0.115 to 0.109 m on the cell's noise model, 6 mm of centre height). A head whose
height differs from 0.23 m by 2 dh has its reported centre dh off vertically; its crown and
its horizontal position do not move.

**The fit**: Levenberg-Marquardt least squares on the radial residuals e = |d| (1 - 1 / s) (a
point's distance to the surface along the line through the centre; for a sphere |d| - r
exactly), batched: the points of all heads are padded to one (M, N) array and every step is one
set of numpy operations for all heads, and each head gives at most ``max_points`` points, so
the cost per frame barely grows with the number of people. Points farther than a gate from the
current surface (shoulders, floor, a raised arm, speckle) and points more than
``below_centre_m`` below the centre (neck, shoulders close under the head) are left out of each
step; the gate tightens over the iterations. A weak prior holds the horizontal semi-axes near
``horizontal_semi_axis`` where the depth says little (a head cut by the image border).

**Start**: the crown's height is a high quantile of the heights seen near the detector's pixel's
ray; the centre starts on that ray (the detector places its pixel at the projection of the head
centre) one ``head_half_height`` below that crown.

**More than one start.** Four steps with a tightening gate go to the answer nearest the start,
and a head can have two, a few centimetres apart (on a held-out evaluation recording one
standing person was seen 2.3 cm off in 24 of 30 frames with the shipped weights, the fit
started from the tracker's pixel, and within 1 cm in the other 6). A head whose first fit is
refused, or fits badly (its *misfit*, the mean over its candidate points of the squared radial residual capped at the last gate's square, a point
below the centre's cut-off counting the cap, exceeds ``refit_misfit`` depth-noise variances), is
fitted again from ``extra_starts`` more starts, spread evenly on a horizontal circle of
``start_spread_m`` around the first, in one more batch for all such heads. It keeps the accepted
answer of least *truncated cost* (the capped residuals over the noise variance, plus the
semi-axes' prior term: the objective the steps lower). Every start of a head sees the same
candidate points, so the costs compare; a tie keeps the first start. ``extra_starts = 0`` is
the single fit, which the fused chain (`barrierless.systems.head_locator.FUSED_FIT_PARAMS`) and
the estimator's head-shape rule use: they count accepted fits, and the further starts accept
some that one start refuses.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.math import RigidTransform

from barrierless.systems.pinhole import check_intrinsics


@dataclasses.dataclass(frozen=True)
class EllipsoidFitParams:
    """Settings of :func:`fit_head_ellipsoids` (SI units).

    Attributes:
        head_half_height: the vertical semi-axis h (half the head's height), m.
        horizontal_semi_axis: prior mean of both horizontal semi-axes (start of the fit), m.
        horizontal_sigma: prior standard deviation of the horizontal semi-axes, m (weak).
        depth_sigma_m: the depth noise the residuals are weighed against, m.
        window_m: half-width of the square of pixels taken around each head, as a head size at
            the head's range, m.
        stride_px: every stride_px-th row and column of that square is used.
        crown_disc_m: radius of the disc around the pixel whose heights give the start crown, m.
        crown_quantile: the quantile of those heights taken as the start crown.
        gates_m: largest residual of a point used, per iteration (the last repeats), m.
        below_centre_m: points lower than this below the centre are not the head, m.
        iterations: Levenberg-Marquardt steps.
        min_points: fewest points on the head for a fit.
        max_points: most points of a head the fit uses (spread evenly over the head).
        max_shift_m: a fit moving the centre farther than this from its start is refused, m
            (measured from the first start, whichever start the fit came from).
        semi_axis_range: (low, high) semi-axes a fit may end with, m; outside, it is refused.
        extra_starts: further starts of a head's fit besides the first (0: one start only).
        start_spread_m: their horizontal distance from the first start, m.
        refit_misfit: a head is fitted from the further starts when its first fit is refused or
            its misfit (mean capped squared residual of its candidate points, in depth-noise
            variances ``depth_sigma_m ** 2``) exceeds this.
    """

    head_half_height: float = 0.115
    horizontal_semi_axis: float = 0.09
    horizontal_sigma: float = 0.03
    depth_sigma_m: float = 0.005
    window_m: float = 0.13
    stride_px: int = 2
    crown_disc_m: float = 0.04
    crown_quantile: float = 0.9
    gates_m: tuple[float, ...] = (0.05, 0.03, 0.02, 0.015)
    below_centre_m: float = 0.02
    iterations: int = 4
    min_points: int = 20
    max_points: int = 400
    max_shift_m: float = 0.08
    semi_axis_range: tuple[float, float] = (0.05, 0.16)
    extra_starts: int = 4
    start_spread_m: float = 0.02
    refit_misfit: float = 1.5

    def __post_init__(self):
        for name in (
            "head_half_height",
            "horizontal_semi_axis",
            "horizontal_sigma",
            "depth_sigma_m",
            "window_m",
            "crown_disc_m",
            "max_shift_m",
            "start_spread_m",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}={value!r} must be > 0")
        if not (isinstance(self.stride_px, int) and self.stride_px >= 1):
            raise ValueError(f"stride_px={self.stride_px!r} must be an int >= 1")
        starts = self.extra_starts
        if not (isinstance(starts, int) and not isinstance(starts, bool) and 0 <= starts <= 16):
            raise ValueError(f"extra_starts={self.extra_starts!r} must be an int in [0, 16]")
        if not (self.refit_misfit > 0):  # inf: refit refused fits only
            raise ValueError(f"refit_misfit={self.refit_misfit!r} must be > 0 (inf allowed)")
        if not 0 < self.crown_quantile <= 1:
            raise ValueError(f"crown_quantile={self.crown_quantile!r} must be in (0, 1]")
        if not (self.gates_m and all(g > 0 for g in self.gates_m)):
            raise ValueError(f"gates_m={self.gates_m!r} must be positive distances")
        if not 0 < self.semi_axis_range[0] < self.semi_axis_range[1]:
            raise ValueError(f"semi_axis_range={self.semi_axis_range!r} must be 0 < low < high")


@dataclasses.dataclass(frozen=True)
class HeadEllipsoids:
    """What :func:`fit_head_ellipsoids` found, one row per head.

    Attributes:
        centre_R: (M, 3) ellipsoid centres in frame R, m (the start for refused fits).
        crown_z: (M,) height of the top of the head, m (c_z + h).
        semi_axes: (M, 3) horizontal semi-axes (major, minor) and the vertical one (the stated
            head_half_height), m.
        fitted: (M,) True where the fit was accepted.
        measured: (M,) True where the head had depth enough for a start at all.
    """

    centre_R: np.ndarray
    crown_z: np.ndarray
    semi_axes: np.ndarray
    fitted: np.ndarray
    measured: np.ndarray


def _pixel_grid(half_px: int, stride_px: int) -> tuple[np.ndarray, np.ndarray]:
    offsets = np.arange(-(half_px // stride_px) * stride_px, half_px + 1, stride_px)
    du, dv = np.meshgrid(offsets, offsets)
    return du.ravel(), dv.ravel()


def gather_head_points(
    depth_mm: np.ndarray,
    K: np.ndarray,
    X_RC: RigidTransform,
    pixels: np.ndarray,
    half_px: int,
    stride_px: int,
) -> tuple[np.ndarray, np.ndarray]:
    """The surface points (frame R) of a square of pixels around each head pixel.

    Args:
        depth_mm: (H, W) depth, millimetres, 0 = no depth.
        K: (3, 3) intrinsics.
        X_RC: the camera's pose in R.
        pixels: (M, 2) head pixels [u, v].
        half_px: half-width of the square, px.
        stride_px: pixel step.

    Returns:
        (points (M, N, 3), valid (M, N)): entries without depth or outside the image are not
        valid (their points are meaningless).
    """
    height, width = depth_mm.shape
    du, dv = _pixel_grid(int(half_px), int(stride_px))
    centre = np.rint(pixels).astype(np.int64)
    cols = centre[:, :1] + du[None, :]
    rows = centre[:, 1:2] + dv[None, :]
    lowest, highest = centre.min(axis=0) - half_px, centre.max(axis=0) + half_px
    if lowest.min() >= 0 and highest[0] < width and highest[1] < height:
        z = depth_mm[rows, cols]
        valid = z > 0
    else:
        inside = (cols >= 0) & (cols < width) & (rows >= 0) & (rows < height)
        z = depth_mm[np.clip(rows, 0, height - 1), np.clip(cols, 0, width - 1)]
        valid = inside & (z > 0)
    # The ray of pixel (u, v) in R is A [u, v, 1]: the square's rays are the centre pixel's
    # plus the offsets'.
    A = X_RC.rotation().matrix() @ np.linalg.inv(K)
    rays = (np.column_stack([centre, np.ones(len(centre))]) @ A.T)[:, None, :] + (
        np.column_stack([du, dv]) @ A[:, :2].T
    )[None, :, :]
    points = (z * 0.001)[..., None] * rays + X_RC.translation()
    return points, valid


def _start(K, X_RC, depth_mm, pixels, params):
    """Start centres (M, 3), crowns (M,) and which heads have one (M,): the crown is a high
    quantile of the heights of the points near the pixel's ray (at their own height)."""
    p_RC = X_RC.translation()
    nearest = max(p_RC[2] - 2.3, 0.5)
    half_px = max(2, int(math.ceil(1.5 * K[0, 0] * params.crown_disc_m / nearest)))
    points, valid = gather_head_points(depth_mm, K, X_RC, pixels, half_px, params.stride_px)
    rays_R = (
        np.column_stack([pixels, np.ones(len(pixels))])
        @ (X_RC.rotation().matrix() @ np.linalg.inv(K)).T
    )
    t = (points[..., 2] - p_RC[2]) / rays_R[:, None, 2]
    off_ray = points[..., :2] - (p_RC[:2] + t[..., None] * rays_R[:, None, :2])
    near = valid & (np.sum(off_ray * off_ray, axis=-1) <= params.crown_disc_m**2)
    heights = np.where(near, points[..., 2], -np.inf)
    count = near.sum(axis=1)
    ordered = np.sort(heights, axis=1)
    n = heights.shape[1]
    index = n - count + np.clip(np.ceil(params.crown_quantile * count) - 1, 0, None).astype(int)
    crown = ordered[np.arange(len(pixels)), np.clip(index, 0, n - 1)]
    has_start = count >= 3
    crown = np.where(has_start, crown, 0.0)
    s = (crown - params.head_half_height - p_RC[2]) / rays_R[:, 2]
    return p_RC + s[:, None] * rays_R, crown, has_start


def fit_head_ellipsoids(
    depth_mm: np.ndarray,
    K: np.ndarray,
    X_RC: RigidTransform,
    pixels: np.ndarray,
    *,
    params: EllipsoidFitParams = EllipsoidFitParams(),
) -> HeadEllipsoids:
    """The upright ellipsoid of every head of one frame (see the module docstring).

    Args:
        depth_mm: (H, W) uint16 depth, millimetres, 0 = no depth.
        K: (3, 3) intrinsics.
        X_RC: the camera's pose in R (z up).
        pixels: (M, 2) head pixels [u, v] (the detector's: the projection of the centre).
        params: the fit's settings.

    Returns:
        The centres, crowns and semi-axes; a head whose fit is refused (too few points on it, a
        degenerate spread, a shift beyond max_shift_m, semi-axes outside semi_axis_range) keeps
        its start centre (on its pixel's ray, below the start crown) with ``fitted`` False.

    Raises:
        ValueError: a bad image or pixel array.
    """
    prepared = _prepare(depth_mm, K, X_RC, pixels, params)
    if prepared is None:
        m = len(np.asarray(pixels).reshape(-1, 2))
        empty = np.zeros((m, 3))
        false = np.zeros(m, bool)
        return HeadEllipsoids(empty, np.zeros(m), empty.copy(), false, false.copy())
    start, has_start, _, points, valid = prepared
    return _solve(start, has_start, points, valid, params)


def fit_head_ellipsoids_of_cameras(
    views: list[tuple[np.ndarray, np.ndarray, RigidTransform, np.ndarray]],
    *,
    params: EllipsoidFitParams = EllipsoidFitParams(),
) -> list[HeadEllipsoids]:
    """:func:`fit_head_ellipsoids` of several cameras' heads in one batched fit.

    Each camera's points are gathered from its own depth with its own K and pose; the
    Levenberg-Marquardt steps then run once over the heads of all cameras (their point arrays
    padded to one length with points that count for nothing). Each head's result is the one
    :func:`fit_head_ellipsoids` gives it alone (a test compares them), to rounding: the gather and
    the sums round differently in another batch, and the choice between further starts whose
    answers lie close and cost nearly the same can turn that into a fraction of a millimetre (a
    head near the ``refit_misfit`` threshold could go either way).

    Args:
        views: per camera, (depth_mm (H, W), K (3, 3), X_RC, pixels (M_k, 2)).
        params: the fit's settings.

    Returns:
        Per camera, its heads' HeadEllipsoids.
    """
    prepared = [_prepare(depth, K, X_RC, pixels, params) for depth, K, X_RC, pixels in views]
    parts = [q for q in prepared if q is not None]
    if not parts:
        return [fit_head_ellipsoids(*view[:3], view[3], params=params) for view in views]
    n = max(q[3].shape[1] for q in parts)

    def padded(array, fill):
        width = [(0, 0), (0, n - array.shape[1])] + [(0, 0)] * (array.ndim - 2)
        return np.pad(array, width, constant_values=fill)

    start = np.concatenate([q[0] for q in parts])
    has_start = np.concatenate([q[1] for q in parts])
    points = np.concatenate([padded(q[3], 0.0) for q in parts])
    valid = np.concatenate([padded(q[4], False) for q in parts])
    fitted = _solve(start, has_start, points, valid, params)
    results, row = [], 0
    for view, q in zip(views, prepared, strict=True):
        if q is None:
            results.append(fit_head_ellipsoids(*view[:3], view[3], params=params))
            continue
        rows = slice(row, row + len(q[0]))
        row += len(q[0])
        results.append(
            HeadEllipsoids(
                centre_R=fitted.centre_R[rows],
                crown_z=fitted.crown_z[rows],
                semi_axes=fitted.semi_axes[rows],
                fitted=fitted.fitted[rows],
                measured=fitted.measured[rows],
            )
        )
    return results


def _prepare(depth_mm, K, X_RC, pixels, p: EllipsoidFitParams):
    """The start and the candidate points of every head of one camera's frame:
    (start (M, 3), has_start (M,), crown (M,), points (M, N, 3), valid (M, N)), or None
    without heads or depth."""
    depth_mm = np.asarray(depth_mm)
    if depth_mm.ndim != 2:
        raise ValueError(f"depth_mm must be (H, W); got shape {depth_mm.shape!r}")
    K = check_intrinsics(K)
    pixels = np.asarray(pixels, dtype=float).reshape(-1, 2)
    m = len(pixels)
    h0 = p.head_half_height
    if m == 0 or depth_mm.size == 0:
        return None
    start, crown, has_start = _start(K, X_RC, depth_mm, pixels, p)
    # The square covers a head of window_m at the range of the highest crown.
    highest = float(np.max(np.where(has_start, crown, 0.0)))
    nearest = max(X_RC.translation()[2] - highest, 0.5)
    half_px = max(4, int(math.ceil(K[0, 0] * p.window_m / nearest)))
    points, valid = gather_head_points(depth_mm, K, X_RC, pixels, half_px, p.stride_px)
    # Keep the points that may be on the head (near the start centre, between the start crown
    # and a little below the centre), packed to the front: the floor and the shoulders around
    # a head are most of the square, and the fit's cost is its points.
    d_start = points - start[:, None, :]
    candidate = (
        valid
        & (np.sum(d_start[..., :2] ** 2, axis=-1) <= p.window_m**2)
        & (
            np.abs(d_start[..., 2] - 0.5 * (h0 - p.below_centre_m))
            <= 0.5 * (h0 + p.below_centre_m) + p.gates_m[0]
        )
    )
    # At most max_points of them, evenly spread through each head's candidates (a close head
    # has several times the pixels of a far one, and no more information about its centre).
    counts = candidate.sum(axis=1)
    n = int(min(counts.max(), p.max_points))
    order = np.argsort(~candidate, axis=1, kind="stable")
    j = np.arange(n)[None, :]
    pick = np.where(counts[:, None] > n, (j * counts[:, None]) // max(n, 1), j)
    order = np.take_along_axis(order, pick, axis=1)
    points = np.take_along_axis(points, order[..., None], axis=1)
    valid = j < counts[:, None]

    return start, has_start, crown, points, valid


def _solve(start, has_start, points, valid, p: EllipsoidFitParams) -> HeadEllipsoids:
    """The fit of prepared heads (of one camera or several), from more starts where the first
    one's answer is refused or fits badly (module docstring)."""
    h0, a0 = p.head_half_height, p.horizontal_semi_axis
    theta, ok = _levenberg_marquardt(start, has_start, points, valid, p)
    ok &= _acceptable(theta, start, p)
    if p.extra_starts:
        cost, misfit = _truncated_cost(theta, points, valid, p)
        # Heads with too few points to fit from any start are not fitted again.
        enough = has_start & (valid.sum(axis=1) >= p.min_points)
        again = np.flatnonzero(enough & (~ok | (misfit > p.refit_misfit)))
    if p.extra_starts and len(again):
        n = p.extra_starts
        angle = 2.0 * np.pi * np.arange(n) / n
        offsets = p.start_spread_m * np.column_stack([np.cos(angle), np.sin(angle), np.zeros(n)])
        rows = np.repeat(again, n)
        more, more_ok = _levenberg_marquardt(
            (start[again, None, :] + offsets[None, :, :]).reshape(-1, 3),
            has_start[rows],
            points[rows],
            valid[rows],
            p,
        )
        more_ok &= _acceptable(more, start[rows], p)
        more_cost, _ = _truncated_cost(more, points[rows], valid[rows], p)
        costs = np.column_stack(
            [
                np.where(ok[again], cost[again], np.inf),
                np.where(more_ok, more_cost, np.inf).reshape(-1, n),
            ]
        )
        best = np.argmin(costs, axis=1)  # 0, the first start, on a tie or where none is accepted
        moved = best > 0
        pick = (np.arange(len(again)) * n + best - 1)[moved]
        theta[again[moved]], ok[again[moved]] = more[pick], True
    centre = np.where(ok[:, None], theta[:, :3], start)
    semi = np.where(ok[:, None], _semi_axes(theta, h0), [a0, a0, h0])
    return HeadEllipsoids(
        centre_R=centre,
        crown_z=centre[:, 2] + semi[:, 2],
        semi_axes=semi,
        fitted=ok,
        measured=has_start,
    )


def _semi_axes(theta, h0) -> np.ndarray:
    """(M, 3) semi-axes (major, minor, vertical) of the fitted P (NaN where not positive)."""
    pxx, pxy, pyy = theta[:, 3], theta[:, 4], theta[:, 5]
    trace, det = pxx + pyy, pxx * pyy - pxy * pxy
    root = np.sqrt(np.maximum(0.25 * trace * trace - det, 0.0))
    eig_low, eig_high = 0.5 * trace - root, 0.5 * trace + root
    with np.errstate(divide="ignore", invalid="ignore"):
        low = np.where(eig_low > 0, 1 / np.sqrt(np.where(eig_low > 0, eig_low, 1.0)), np.nan)
        high = np.where(eig_high > 0, 1 / np.sqrt(np.where(eig_high > 0, eig_high, 1.0)), np.nan)
    return np.column_stack([low, high, np.full(len(theta), h0)])


def _acceptable(theta, start, p: EllipsoidFitParams) -> np.ndarray:
    """(M,) whether a fit ends with a positive P, semi-axes in range and within the shift."""
    semi = _semi_axes(theta, p.head_half_height)
    low, high = p.semi_axis_range
    in_range = np.all((semi >= low) & (semi <= high), axis=1)  # NaN compares False
    return in_range & (np.linalg.norm(theta[:, :3] - start, axis=1) <= p.max_shift_m)


def _levenberg_marquardt(start, has_start, points, valid, p: EllipsoidFitParams):
    """The Levenberg-Marquardt steps from each row's start: theta (M, 6) and ok (M,), enough
    points on the head at every step."""
    m = len(start)
    h0, a0 = p.head_half_height, p.horizontal_semi_axis
    # theta = [c_x, c_y, c_z, P_xx, P_xy, P_yy]; k = 1 / h^2 is stated.
    theta = np.zeros((m, 6))
    theta[:, :3] = start
    theta[:, 3] = theta[:, 5] = 1.0 / a0**2
    k = 1.0 / h0**2
    prior_weight, prior_mean = _shape_prior(p)
    noise_weight = 1.0 / p.depth_sigma_m**2
    ok = has_start.copy()
    diagonal = np.arange(6)
    for iteration in range(p.iterations):
        gate = p.gates_m[min(iteration, len(p.gates_m) - 1)]
        d, s, norm, residual = _radial_residuals(theta, points, k)
        pxx, pxy, pyy = (theta[:, i, None] for i in (3, 4, 5))
        dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
        used = valid & (np.abs(residual) <= gate) & (dz >= -p.below_centre_m)
        ok &= used.sum(axis=1) >= p.min_points
        # e = |d| (1 - 1 / s): de/dc = -(1 - 1/s) d / |d| + |d| / s^2 ds/dc, with
        # ds/dc = -G d / s and ds/dtheta_shape = d(s^2)/dtheta_shape / (2 s).
        a_term = (1.0 - 1.0 / s) / norm
        b_term = norm / (s * s * s)
        J = np.empty(points.shape[:2] + (6,))
        J[..., 0] = -a_term * dx - b_term * (pxx * dx + pxy * dy)
        J[..., 1] = -a_term * dy - b_term * (pxy * dx + pyy * dy)
        J[..., 2] = -a_term * dz - b_term * k * dz
        half = 0.5 * b_term
        J[..., 3] = half * dx * dx
        J[..., 4] = b_term * dx * dy
        J[..., 5] = half * dy * dy
        w = used * noise_weight
        Jw = J * w[..., None]
        normal = np.matmul(Jw.transpose(0, 2, 1), J)
        gradient = np.matmul(Jw.transpose(0, 2, 1), residual[..., None])[..., 0]
        normal[:, diagonal[3:], diagonal[3:]] += prior_weight
        gradient[:, 3:] += prior_weight * (theta[:, 3:] - prior_mean)
        # Levenberg-Marquardt damping, relative to the curvature of each parameter.
        normal[:, diagonal, diagonal] *= 1.0 + 1e-3
        normal[~ok] = np.eye(6)
        gradient[~ok] = 0.0
        theta = theta - np.linalg.solve(normal, gradient[..., None])[..., 0]

    return theta, ok


def _shape_prior(p: EllipsoidFitParams) -> tuple[np.ndarray, np.ndarray]:
    """The weak prior on [P_xx, P_xy, P_yy]: its weights and its mean, P = I / a0^2, with the
    1-sigma in P from 1-sigma in the semi-axes (d(1/a^2) = 2 da / a^3)."""
    a0 = p.horizontal_semi_axis
    sigma_p = 2.0 * p.horizontal_sigma / a0**3
    return np.array([1.0, 2.0, 1.0]) / sigma_p**2, np.array([1.0 / a0**2, 0.0, 1.0 / a0**2])


def _truncated_cost(theta, points, valid, p: EllipsoidFitParams):
    """The truncated cost (M,) of each row's ellipsoid and its misfit (M,): the mean capped
    squared residual of the candidate points, in depth-noise variances (module docstring)."""
    h0 = p.head_half_height
    d, _, _, residual = _radial_residuals(theta, points, 1.0 / h0**2)
    # The cap: the square of the gate of the last step.
    cap = p.gates_m[min(p.iterations - 1, len(p.gates_m) - 1)] ** 2
    capped = np.where(d[..., 2] >= -p.below_centre_m, np.minimum(residual * residual, cap), cap)
    noise_weight = 1.0 / p.depth_sigma_m**2
    residual_cost = noise_weight * np.sum(np.where(valid, capped, 0.0), axis=1)
    prior_weight, prior_mean = _shape_prior(p)  # the steps' prior
    prior = np.sum(prior_weight * (theta[:, 3:] - prior_mean) ** 2, axis=1)
    return residual_cost + prior, residual_cost / np.maximum(valid.sum(axis=1), 1)


def _radial_residuals(theta, points, k):
    """(d, s, |d|, e) of every point against each row's ellipsoid (module docstring)."""
    d = points - theta[:, None, :3]
    pxx, pxy, pyy = (theta[:, i, None] for i in (3, 4, 5))
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    s2 = pxx * dx * dx + 2 * pxy * dx * dy + pyy * dy * dy + k * dz * dz
    s = np.sqrt(np.maximum(s2, 1e-12))
    norm = np.sqrt(np.sum(d * d, axis=-1)) + 1e-12
    return d, s, norm, norm * (1.0 - 1.0 / s)
