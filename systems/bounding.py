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


def segment_distances(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Distances between segments [p1, q1] and [p2, q2] (arrays (..., 3), broadcast together).

    The closest points of two segments (Ericson, *Real-Time Collision Detection*, 5.1.9),
    vectorized on the coordinates; a segment may be a point.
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
    return np.sqrt(total)
