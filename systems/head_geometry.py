"""Head geometry: a head sphere's centre and radius from an overhead depth image (pure numpy).

The position estimator (`barrierless.systems.position_estimator`) calls these per track.

Geometry (camera frame C: +x right, +y down, +z along the optical axis; pixel centres at integer
coordinates, as Drake's CameraInfo; depth images hold z along the optical axis, not range):

- A head is a sphere of radius r. The camera centre o, the head centre c and the head-centre
  pixel (u, v) lie on one ray d (unit): the pixel is the projection of c, so c = t d for some
  range t. Every depth pixel of the head is a surface point q with |q - c| = r, which fixes t;
  :func:`head_centre_range` takes the robust median over a disc of pixels around (u, v).
- Heads differ in size, and a radius 1 cm wrong puts the centre 1 cm off along the ray (6 mm
  sideways 35 degrees off the vertical). :func:`head_silhouette_radius` measures the radius
  from the head's outline: the distance from the centre at which rays stop meeting the head.
- :func:`fit_head_centre` then frees the centre from the ray: a least-squares sphere of the
  measured radius through the head's surface points, which corrects the detector's pixel (good
  to about a pixel, leaning up to 1 px towards the image centre at the image edge).
- The operator's horizontal position is (c_x, c_y) in the reference frame R (z up, floor at
  z = 0; the cell passes R = world); the operator's height (top of head above the floor) is
  c_z + r.
- Reading "the top of the head straight above the centre", i.e. taking a surface point's x, y
  as the position, is off by r sin(theta) horizontally for a ray theta off the vertical: 3.7 cm for
  a 0.11 m head seen 20 degrees off-axis. Reading one near-surface depth and placing the centre
  r beyond it along the ray is off too (the sphere's nearest point along the optical axis is not
  on the ray): up to 9 mm towards the image centre at the image edge. The fit has neither bias.
- The detector's pixel only places the discs: the fitted centre does not depend on it (a pixel
  3 cm off the head centre still gives the centre to under a millimetre on exact depth).
- What the fit cannot know: a head is not a sphere. On real heads (hair, hats, ellipsoidal
  skulls) the fitted sphere's centre stands for the head's; the synthetic heads are spheres.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.math import RigidTransform

from barrierless.systems.pinhole import check_intrinsics, deproject_pixels, project_points


def _window_depths(
    depth_mm: np.ndarray,
    u: float,
    v: float,
    radius_px: int,
    min_valid_fraction: float,
    stride_px: int = 1,
) -> np.ndarray | None:
    """The valid pixels of the disc of radius ``radius_px`` around (u, v), clipped to the image,
    as rows [column, row, depth_mm]; None when fewer than max(3, min_valid_fraction * full disc
    area) are valid or (u, v) is not finite. With ``stride_px`` > 1 only every stride_px-th row
    and column around the disc's centre pixel is taken (the areas counted alike).

    Raises:
        ValueError: a bad image shape or radius.
    """
    depth_mm = np.asarray(depth_mm)
    if depth_mm.ndim != 2:
        raise ValueError(f"depth_mm must be (H, W); got shape {depth_mm.shape!r}")
    if not radius_px >= 1:
        raise ValueError(f"radius_px={radius_px!r} must be >= 1")
    if not (math.isfinite(u) and math.isfinite(v)):
        return None
    r = int(radius_px)
    iu, iv = int(round(u)), int(round(v))
    height, width = depth_mm.shape
    step = max(1, int(stride_px))
    rows = np.arange(iv - (r // step) * step, iv + r + 1, step)
    cols = np.arange(iu - (r // step) * step, iu + r + 1, step)
    disc = (rows[:, None] - v) ** 2 + (cols[None, :] - u) ** 2 <= r * r
    full_area = int(disc.sum())
    row_in = (rows >= 0) & (rows < height)
    col_in = (cols >= 0) & (cols < width)
    if not row_in.any() or not col_in.any():
        return None
    rows, cols = rows[row_in], cols[col_in]
    window = depth_mm[rows[0] : rows[-1] + 1 : step, cols[0] : cols[-1] + 1 : step]
    inside = disc[np.ix_(row_in, col_in)] & (window > 0)
    if int(inside.sum()) < max(3, min_valid_fraction * full_area):
        return None
    r_index, c_index = np.nonzero(inside)
    return np.column_stack([cols[c_index], rows[r_index], window[inside]]).astype(float)


def _supported(values: np.ndarray, tolerance: float, min_support_fraction: float) -> np.ndarray:
    """The sorted `values` that at least max(3, min_support_fraction * len) values (themselves
    included) lie within `tolerance` of: isolated outliers dropped."""
    values = np.sort(values)
    support = np.searchsorted(values, values + tolerance, side="right") - np.searchsorted(
        values, values - tolerance, side="left"
    )
    return values[support >= max(3, min_support_fraction * len(values))]


def _pixel_rays(K: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """(3, N) camera-frame rays with z = 1 of the pixel rows [column, row, ...]; times the
    depth in metres they are the surface points."""
    return np.linalg.solve(K, np.vstack([pixels[:, 0], pixels[:, 1], np.ones(len(pixels))]))


def head_centre_range(
    depth_mm: np.ndarray,
    K: np.ndarray,
    u: float,
    v: float,
    *,
    head_radius: float,
    radius_px: int,
    min_valid_fraction: float = 0.25,
    outlier_tolerance_m: float = 0.025,
    min_support_fraction: float = 0.05,
    far_gate_m: float = 0.05,
) -> float | None:
    """How far the head centre lies from the camera centre along the ray of pixel (u, v), from
    every depth pixel of a disc around it (the head being a sphere of radius ``head_radius``).

    Each valid pixel i of the disc is a surface point q_i (camera frame). A sphere of radius r
    whose centre c = t d lies on the unit ray d of (u, v) passes through q_i when
    t_i = d.q_i + sqrt(r^2 - |q_i - (d.q_i) d|^2); a pixel farther than r from the ray is not on
    the head and is dropped. Isolated values (see min_support_fraction) and
    values more than ``far_gate_m`` beyond the 10th percentile (shoulders, floor: the head is the
    nearest surface) are dropped; the median of the rest is t.

    Every pixel thus estimates the same quantity, so the pixels' noise averages out and the
    curvature of the head does not bias the result. (Reading one near-surface depth from the
    disc and treating it as the depth where the centre ray meets the head is biased: the
    sphere's nearest point along the optical axis is not on that ray when the head is off-axis,
    which pulled positions towards the image centre by up to 9 mm at the image edge.)

    Args:
        depth_mm: (H, W) uint16 depth image, millimetres, 0 = no depth.
        K: (3, 3) intrinsics.
        u: head-centre column, px.
        v: head-centre row, px.
        head_radius: the head sphere's radius, m (> 0).
        radius_px: disc radius, px (>= 1); keep it inside the head's image.
        min_valid_fraction: fewest valid pixels, as a share of the full disc; also the least
            share of them that must lie within head_radius of the ray.
        outlier_tolerance_m: band within which values support each other, m.
        min_support_fraction: least support of a kept value (values within
            outlier_tolerance_m of it, itself included), as a share of the values.
        far_gate_m: how far beyond the 10th percentile a value may lie, m.

    Returns:
        t, metres (the head centre is t d in the camera frame), or None when too few pixels
        are on the head (a hole, the image border, a pixel outside the image).

    Raises:
        ValueError: a bad image shape or parameter.
    """
    if not head_radius > 0:
        raise ValueError(f"head_radius={head_radius!r} must be > 0")
    K = check_intrinsics(K)
    pixels = _window_depths(depth_mm, u, v, radius_px, min_valid_fraction)
    if pixels is None:
        return None
    d = np.linalg.solve(K, np.array([u, v, 1.0]))
    d /= np.linalg.norm(d)
    q = _pixel_rays(K, pixels) * (pixels[:, 2] / 1000.0)
    along = d @ q
    off_ray_sq = np.sum(q * q, axis=0) - along**2
    on_head = off_ray_sq <= head_radius**2
    if int(on_head.sum()) < max(3, min_valid_fraction * len(pixels)):
        return None
    t = along[on_head] + np.sqrt(head_radius**2 - off_ray_sq[on_head])
    kept = _supported(t, outlier_tolerance_m, min_support_fraction)
    if len(kept) == 0:
        return None
    kept = kept[kept <= np.percentile(kept, 10.0) + far_gate_m]
    return float(np.median(kept))


def fit_head_centre(
    depth_mm: np.ndarray,
    K: np.ndarray,
    u: float,
    v: float,
    *,
    head_radius: float,
    range_m: float,
    window_scale: float = 0.7,
    residual_gate_m: float = 0.02,
    max_shift_m: float = 0.05,
    iterations: int = 4,
) -> np.ndarray | None:
    """The head centre (camera frame) fitted to the depth of the head: a sphere of radius
    ``head_radius`` through the surface points of a disc around (u, v), by Gauss-Newton least
    squares on the radial residuals |q_i - c| - r, starting from the centre at ``range_m`` along
    the ray of (u, v) (:func:`head_centre_range`).

    The detector's pixel is good to about a pixel (3 mm at head height) and leans a little
    towards the image centre; the surface of the head fixes the centre to under a millimetre
    (the head's depth slopes across the disc, so a sideways shift changes many depths). Points
    whose residual exceeds ``residual_gate_m`` (shoulders, floor, a raised hand, speckle) are
    left out of each step.

    Args:
        depth_mm: (H, W) uint16 depth image, millimetres, 0 = no depth.
        K: (3, 3) intrinsics.
        u: head-centre column from the detector, px.
        v: head-centre row from the detector, px.
        head_radius: the head sphere's radius, m (> 0).
        range_m: the starting centre's distance along the ray, m (> 0).
        window_scale: disc radius as a share of the head's image radius at range_m.
        residual_gate_m: largest residual of a point used in a step, m.
        max_shift_m: the fit is refused when it moves the centre farther than this, m.
        iterations: Gauss-Newton steps.

    Returns:
        The centre (3,) in the camera frame, or None when the fit is refused (too few points
        on the head, a degenerate spread, a shift beyond max_shift_m); the caller then keeps
        the centre on the ray.

    Raises:
        ValueError: a bad parameter.
    """
    if not head_radius > 0:
        raise ValueError(f"head_radius={head_radius!r} must be > 0")
    if not range_m > head_radius:
        raise ValueError(f"range_m={range_m!r} must exceed head_radius={head_radius!r}")
    K = check_intrinsics(K)
    window = max(2, int(round(window_scale * K[0, 0] * head_radius / range_m)))
    pixels = _window_depths(depth_mm, u, v, window, 0.25)
    if pixels is None:
        return None
    ray = np.linalg.solve(K, np.array([u, v, 1.0]))
    start = range_m * ray / np.linalg.norm(ray)
    q = _pixel_rays(K, pixels) * (pixels[:, 2] / 1000.0)
    least_points = max(12, 0.25 * len(pixels))
    centre = start.copy()
    for _ in range(iterations):
        offsets = q - centre[:, None]
        distances = np.linalg.norm(offsets, axis=0)
        residuals = distances - head_radius
        used = np.abs(residuals) <= residual_gate_m
        if int(used.sum()) < least_points:
            return None
        # d(residual)/d(centre) = -(q - c) / |q - c|; the normal equations of the step.
        jacobian = offsets[:, used] / distances[used]
        normal = jacobian @ jacobian.T
        # A spread of normals too narrow to fix the centre in 3D (a sliver of surface).
        if not np.linalg.det(normal) > 1e-9 * np.trace(normal) ** 3:
            return None
        centre = centre + np.linalg.solve(normal, jacobian @ residuals[used])
    if not np.linalg.norm(centre - start) <= max_shift_m:
        return None
    return centre


def head_silhouette_radius(
    depth_mm: np.ndarray,
    K: np.ndarray,
    centre_C: np.ndarray,
    *,
    head_radius: float,
    radius_range: tuple[float, float] = (0.08, 0.14),
    on_head_margin_m: float = 0.025,
    stride_px: int = 3,
    least_background_fraction: float = 0.2,
    outline_band_m: float = 0.03,
) -> float | None:
    """The radius of the head around `centre_C` (camera frame), from its outline in the depth
    image: the distance from the centre at which rays stop meeting the head.

    For every valid pixel of a disc around the centre's pixel (every ``stride_px``-th row and
    column around it, out to 1.5 x the image radius of a head of radius_range[1]), rho is the
    distance between its ray and the centre, and the pixel is *on the head* when its surface
    point lies within head_radius + on_head_margin_m of the centre (shoulders, floor, another
    person or an arm above are not). The radius is the rho threshold that best separates
    on-head pixels (below) from the rest (above): the fewest pixels on the wrong side.

    The centre need not be exact: on the detector's ray (a few millimetres off sideways) or
    fitted with a radius 1 cm wrong (1 cm off along the ray), the outline pixels on one side
    move in rho as those on the other move out, and the threshold barely moves. Depth holes at
    the outline (the Kinect drops pixels on both sides of a depth edge alike) do not bias the
    threshold.

    Args:
        depth_mm: (H, W) uint16 depth image, millimetres, 0 = no depth.
        K: (3, 3) intrinsics.
        centre_C: (3,) the head centre in the camera frame, m (e.g. :func:`fit_head_centre`).
        head_radius: the radius assumed so far, m (> 0).
        radius_range: (low, high) radii accepted, m.
        on_head_margin_m: how far beyond head_radius from the centre a surface point may lie
            and still be on the head, m.
        stride_px: pixel step of the disc's rows and columns.
        least_background_fraction: fewest pixels off the head, as a share of the valid ones
            (without them there is no outline to see).
        outline_band_m: width (in rho) of the band just outside the outline whose pixels
            must mostly lie behind the head: at a range beyond the centre's + head_radius / 2.

    Returns:
        The radius, m, or None when there is no outline to measure (too little of the disc
        valid or off the head; no depth edge at the threshold) or it falls outside
        radius_range.

    Raises:
        ValueError: a bad parameter.
    """
    if not head_radius > 0:
        raise ValueError(f"head_radius={head_radius!r} must be > 0")
    low, high = radius_range
    if not 0 < low < high:
        raise ValueError(f"radius_range={radius_range!r} must satisfy 0 < low < high")
    K = check_intrinsics(K)
    centre_C = np.asarray(centre_C, dtype=float)
    distance = float(np.linalg.norm(centre_C))
    if not (centre_C[2] > 0 and distance > high):
        return None
    u, v = (K @ centre_C)[:2] / centre_C[2]
    window = max(2, int(round(1.5 * K[0, 0] * high / distance)))
    pixels = _window_depths(depth_mm, u, v, window, 0.0, stride_px=stride_px)
    if pixels is None or len(pixels) < 12:
        return None
    rays = _pixel_rays(K, pixels)
    units = rays / np.linalg.norm(rays, axis=0)
    rho = np.linalg.norm(centre_C[:, None] - units * (centre_C @ units), axis=0)
    points = rays * (pixels[:, 2] / 1000.0)
    on_head = np.linalg.norm(points - centre_C[:, None], axis=0) <= head_radius + on_head_margin_m
    if (~on_head).sum() < least_background_fraction * len(pixels) or on_head.sum() < 12:
        return None
    order = np.argsort(rho)
    rho, on_head = rho[order], on_head[order]
    # Threshold after the k-th pixel: off-head pixels among the first k + on-head ones after.
    wrong = np.cumsum(~on_head) + (on_head.sum() - np.cumsum(on_head))
    k = int(np.argmin(wrong))
    radius = 0.5 * (rho[k] + rho[min(k + 1, len(rho) - 1)])
    if not low <= radius <= high:
        return None
    # An outline is a depth edge: just outside it the rays meet what lies behind the head
    # (shoulders, floor), not a surface in front of its centre (a flat surface, an arm).
    ranges = np.linalg.norm(points, axis=0)[order]
    band = ~on_head & (rho > radius) & (rho <= radius + outline_band_m)
    if band.sum() < 6 or np.median(ranges[band]) < distance + 0.5 * head_radius:
        return None
    return float(radius)


def deproject(
    K: np.ndarray, X_RC: RigidTransform, u: float, v: float, depth_z_m: float
) -> np.ndarray:
    """The point of pixel (u, v) at depth z (along the optical axis), in frame R (one pixel of
    :func:`barrierless.systems.camera.deproject_pixels`).

    Args:
        K: (3, 3) camera intrinsics.
        X_RC: pose of the camera frame C in the reference frame R.
        u: column, px.
        v: row, px.
        depth_z_m: depth along the camera's +z axis, metres.

    Returns:
        p_RP (3,), metres.
    """
    return deproject_pixels(K, X_RC, [[u, v]], [depth_z_m])[0]


def project(K: np.ndarray, X_RC: RigidTransform, p_RP: np.ndarray) -> tuple[float, float]:
    """The pixel (u, v) of the point p_RP (the inverse of :func:`deproject`).

    Args:
        K: (3, 3) camera intrinsics.
        X_RC: pose of the camera frame C in the reference frame R.
        p_RP: (3,) point in R, metres; it must lie in front of the camera.

    Returns:
        (u, v), px.
    """
    u, v = project_points(K, X_RC, np.asarray(p_RP, dtype=float).reshape(1, 3))[0]
    return float(u), float(v)


def ray_point_at_height(
    K: np.ndarray, X_RC: RigidTransform, u: float, v: float, z_R: float
) -> np.ndarray | None:
    """Where the ray through pixel (u, v) crosses the horizontal plane z = z_R of frame R.

    Returns:
        p_R (3,), or None when the ray does not reach the plane in front of the camera.
    """
    direction_R = X_RC.rotation().matrix() @ np.linalg.solve(K, np.array([u, v, 1.0]))
    p_RC = X_RC.translation()
    if abs(direction_R[2]) < 1e-12:
        return None
    t = (z_R - p_RC[2]) / direction_R[2]
    if not t > 0:
        return None
    return p_RC + t * direction_R
