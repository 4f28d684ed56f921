"""Conservative bounding volumes of SceneGraph shapes, for a broad phase before exact queries.

A shape posed at ``X_FG`` in a frame F is bounded by a *swept sphere*: the set of points within
``radius`` of a segment ``[a_F, b_F]`` (a sphere when a = b). For two swept spheres the distance
of their segments less both radii is a lower bound on the signed distance of the shapes inside
them: when the bounds are apart the shapes are at least that far apart; when they overlap, the
shapes' penetration depth is at most the bounds' overlap (moving one shape by that much along the
segments' closest-point direction separates the bounds, hence the shapes).
"""

from __future__ import annotations

import numpy as np
from pydrake.geometry import Box, Capsule, Cylinder, Ellipsoid, Shape, Sphere
from pydrake.math import RigidTransform


def bounding_segment(
    shape: Shape, X_FG: RigidTransform
) -> tuple[np.ndarray, np.ndarray, float] | None:
    """A swept sphere (a_F, b_F, radius) containing ``shape`` posed at ``X_FG`` in frame F.

    Spheres, cylinders and capsules (along G's z axis), boxes (along their longest axis) and
    ellipsoids (their largest semi-axis as a sphere) are bounded; any other shape gives None
    (no bound: a broad phase must always query it).
    """
    if isinstance(shape, Sphere):
        half, radius = np.zeros(3), shape.radius()
    elif isinstance(shape, Cylinder | Capsule):
        half, radius = np.array([0.0, 0.0, shape.length() / 2.0]), shape.radius()
    elif isinstance(shape, Box):
        extents = np.array([shape.width(), shape.depth(), shape.height()]) / 2.0
        axis = int(np.argmax(extents))
        half = np.zeros(3)
        half[axis] = extents[axis]
        radius = float(np.linalg.norm(np.delete(extents, axis)))
    elif isinstance(shape, Ellipsoid):
        half, radius = np.zeros(3), max(shape.a(), shape.b(), shape.c())
    else:
        return None
    centre = X_FG.translation()
    axis_F = X_FG.rotation().multiply(half)
    return centre - axis_F, centre + axis_F, float(radius)


def sphere_of(segment: tuple[np.ndarray, np.ndarray, float]) -> tuple[np.ndarray, float]:
    """The sphere (centre, radius) containing a swept sphere."""
    a, b, radius = segment
    return (a + b) / 2.0, float(np.linalg.norm(b - a)) / 2.0 + radius


def point_segment_distances(
    points: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    inverse_length2: np.ndarray | None = None,
) -> np.ndarray:
    """Distances (M, N) from each of N points (N, 3) to each of M segments (M, 3), (M, 3).

    ``inverse_length2``: 1 / |end - start|^2 per segment (0 for a point), when the caller has it
    (it does not change as a segment moves rigidly).
    """
    direction = ends - starts
    if inverse_length2 is None:
        inverse_length2 = inverse_squared_lengths(direction)
    offset = points[None, :, :] - starts[:, None, :]
    t = (offset @ direction[:, :, None])[:, :, 0]
    t *= inverse_length2[:, None]
    # Clamped to the segment (np.minimum/np.maximum: np.clip's overhead is many times theirs).
    np.maximum(np.minimum(t, 1.0, out=t), 0.0, out=t)
    gap = offset - t[:, :, None] * direction[:, None, :]
    gap *= gap
    return np.sqrt(gap.sum(axis=2))


def inverse_squared_lengths(direction: np.ndarray) -> np.ndarray:
    """1 / |d|^2 per row of ``direction`` (M, 3); 0 where d = 0."""
    length2 = (direction * direction).sum(axis=1)
    return np.divide(1.0, length2, out=np.zeros_like(length2), where=length2 > 0.0)


def inner_segment(
    shape: Shape, X_FG: RigidTransform
) -> tuple[np.ndarray, np.ndarray, float] | None:
    """A swept sphere (a_F, b_F, radius) inside ``shape`` posed at ``X_FG`` in frame F.

    The counterpart of :func:`bounding_segment`: the distance between two shapes is at most that
    between swept spheres inside them (so a bounding and an inner swept sphere bound it from
    both sides). A capsule or a sphere is its own; a cylinder (radius r, length l) holds its axis
    shortened by r at either end with radius r (the centre, radius l / 2, when l < 2 r); a box
    its longest axis shortened likewise, with the smaller half extent of the other two as the
    radius; an ellipsoid the sphere of its smallest semi-axis. Any other shape gives None.
    """
    if isinstance(shape, Sphere):
        half, radius = np.zeros(3), shape.radius()
    elif isinstance(shape, Capsule):
        half, radius = np.array([0.0, 0.0, shape.length() / 2.0]), shape.radius()
    elif isinstance(shape, Cylinder):
        length, radius = shape.length(), shape.radius()
        if length < 2.0 * radius:
            half, radius = np.zeros(3), length / 2.0
        else:
            half = np.array([0.0, 0.0, length / 2.0 - radius])
    elif isinstance(shape, Box):
        extents = np.array([shape.width(), shape.depth(), shape.height()]) / 2.0
        axis = int(np.argmax(extents))
        radius = float(np.delete(extents, axis).min())
        half = np.zeros(3)
        half[axis] = max(extents[axis] - radius, 0.0)
    elif isinstance(shape, Ellipsoid):
        half, radius = np.zeros(3), min(shape.a(), shape.b(), shape.c())
    else:
        return None
    centre = X_FG.translation()
    axis_F = X_FG.rotation().multiply(half)
    return centre - axis_F, centre + axis_F, float(radius)


def segment_distances(
    p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray, *, parameters: bool = False
):
    """Distances between segments [p1, q1] and [p2, q2] (arrays (..., 3), broadcast together).

    The closest points of two segments (Ericson, *Real-Time Collision Detection*, 5.1.9),
    vectorized on the coordinates; a segment may be a point. With ``parameters``: (distances,
    s, t), the closest points being p1 + s (q1 - p1) and p2 + t (q2 - p2).
    """
    p1, q1, p2, q2 = (
        np.moveaxis(np.asarray(v, dtype=float), -1, 0) for v in np.broadcast_arrays(p1, q1, p2, q2)
    )
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2  # (3, ...) each

    def dot(u, v):
        return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]

    a, e, f, c, b = np.broadcast_arrays(
        dot(d1, d1), dot(d2, d2), dot(d2, r), dot(d1, r), dot(d1, d2)
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = a * e - b * b
        # s on the first segment for the lines' closest points (0 for parallel lines).
        s = np.where(denom > 1e-12 * a * e, (b * f - c * e) / denom, 0.0)
        np.maximum(np.minimum(s, 1.0, out=s), 0.0, out=s)
        t = np.where(e > 0.0, (b * s + f) / e, 0.0)
        # t outside [0, 1] (or the second segment a point): clamp t, take s anew for it.
        t_clamped = np.maximum(np.minimum(t, 1.0), 0.0)
        s_again = np.where(a > 0.0, (b * t_clamped - c) / a, 0.0)
        np.maximum(np.minimum(s_again, 1.0, out=s_again), 0.0, out=s_again)
        s = np.where((t == t_clamped) & (e > 0.0), s, s_again)
    t = t_clamped
    total = None
    for k in range(3):
        gap = r[k] + s * d1[k] - t * d2[k]
        gap *= gap
        total = gap if total is None else total + gap
    return (np.sqrt(total), s, t) if parameters else np.sqrt(total)


# Shape kinds of the closest-point and support functions below (their ``dims`` (..., 3)):
# a capsule or sphere (radius, half length along z, 0), a cylinder along z (radius, half
# length, 0), a box (half extents).
CAPSULE, CYLINDER, BOX = 0, 1, 2


def shape_kind(shape: Shape) -> tuple[int, np.ndarray] | None:
    """(kind, dims) of a shape in its own frame for :func:`closest_points` and :func:`support`;
    None for shapes they do not cover (ellipsoids, meshes, ...)."""
    if isinstance(shape, Sphere):
        return CAPSULE, np.array([shape.radius(), 0.0, 0.0])
    if isinstance(shape, Capsule):
        return CAPSULE, np.array([shape.radius(), shape.length() / 2.0, 0.0])
    if isinstance(shape, Cylinder):
        return CYLINDER, np.array([shape.radius(), shape.length() / 2.0, 0.0])
    if isinstance(shape, Box):
        return BOX, np.array([shape.width(), shape.depth(), shape.height()]) / 2.0
    return None


def closest_points(kind: np.ndarray, dims: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The points of each shape nearest to ``points`` (..., 3), all in the shapes' own frames
    (a point inside its shape is its own nearest point).

    Args:
        kind: per shape, CAPSULE, CYLINDER or BOX (...,).
        dims: per shape, its dims (..., 3) (see :func:`shape_kind`).
        points: one point per shape (..., 3).
    """
    kind, dims, points = (np.asarray(v) for v in (kind, dims, points))
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    r, h = dims[..., 0], dims[..., 1]
    # Capsule: the axis point, then out to the radius if the point is beyond it.
    axis_z = np.maximum(np.minimum(z, h), -h)
    gap = np.sqrt(x * x + y * y + (z - axis_z) ** 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(gap > r, r / gap, 1.0)
        capsule = np.stack([x * scale, y * scale, axis_z + (z - axis_z) * scale], axis=-1)
        # Cylinder: the radial part out to the radius, the axial part clamped.
        radial = np.sqrt(x * x + y * y)
        scale = np.where(radial > r, r / radial, 1.0)
    cylinder = np.stack([x * scale, y * scale, axis_z], axis=-1)
    box = np.maximum(np.minimum(points, dims), -dims)
    kind = kind[..., None]
    return np.where(kind == CAPSULE, capsule, np.where(kind == CYLINDER, cylinder, box))


def support(kind: np.ndarray, dims: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """max over each shape's points a of n . a, for unit directions n (..., 3) in the shapes'
    own frames (the shape centred at its frame's origin)."""
    kind, dims, n = (np.asarray(v) for v in (kind, dims, directions))
    r, h = dims[..., 0], dims[..., 1]
    along = h * np.abs(n[..., 2])
    capsule = along + r
    cylinder = along + r * np.sqrt(np.maximum(1.0 - n[..., 2] ** 2, 0.0))
    box = np.abs(n * dims).sum(axis=-1)
    return np.where(kind == CAPSULE, capsule, np.where(kind == CYLINDER, cylinder, box))


def witness_bounds(robot: tuple, upright: tuple, near: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds (K,) on the distances of K pairs of shapes, from witness points.

    The point c of the robot shape nearest to ``near`` (a point of the other shape, e.g. on its
    axis), then the point e of the other shape nearest to c: |e - c| is an upper bound (both
    points lie in their shapes). Along n = (e - c) / |e - c| the shapes' support functions give
    a lower bound: min over the other shape of n . b minus max over the robot shape of n . a
    (a separating slab, or at most the overlap along n). Where c and e coincide the shapes
    meet: upper 0, lower -inf.

    Args:
        robot: (kind (K,), dims (K, 3), R_WG (K, 3, 3), p_WG (K, 3)) of the robot shapes.
        upright: (kind, dims, centre (K, 3)) of the other shapes, their axes the world's.
        near: a point of each other shape (K, 3), world frame.
    """
    kind, dims, R, p = robot
    other_kind, other_dims, centre = upright
    d = near - p
    local = R[:, 0, :] * d[:, 0, None] + R[:, 1, :] * d[:, 1, None] + R[:, 2, :] * d[:, 2, None]
    a = closest_points(kind, dims, local)
    c = p + R[:, :, 0] * a[:, 0, None] + R[:, :, 1] * a[:, 1, None] + R[:, :, 2] * a[:, 2, None]
    e = centre + closest_points(other_kind, other_dims, c - centre)
    gap = e - c
    upper = np.sqrt((gap * gap).sum(axis=1))
    with np.errstate(divide="ignore", invalid="ignore"):
        n = gap / upper[:, None]
    low_other = (n * centre).sum(axis=1) - support(other_kind, other_dims, -n)
    high_robot = (n * p).sum(axis=1) + support(
        kind,
        dims,
        R[:, 0, :] * n[:, 0, None] + R[:, 1, :] * n[:, 1, None] + R[:, 2, :] * n[:, 2, None],
    )
    met = ~(upper > 0.0)
    return np.where(met, -np.inf, low_other - high_robot), np.where(met, 0.0, upper)
