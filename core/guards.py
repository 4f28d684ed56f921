"""Guards (fences, walls): floor geometry that operators' paths may not cross.

Pure 2-D geometry on the guards' foot polylines, for the scenario validator, the coverage check
and the samplers.
"""

from __future__ import annotations

import numpy as np


def distance_to_rectangle(p_xy: np.ndarray, rect: tuple) -> np.ndarray:
    """Horizontal distance from points (..., 2) to a rectangle (x_min, x_max, y_min, y_max); 0 inside it."""
    p = np.asarray(p_xy, dtype=float)
    x_min, x_max, y_min, y_max = rect
    dx = np.maximum(np.maximum(x_min - p[..., 0], p[..., 0] - x_max), 0.0)
    dy = np.maximum(np.maximum(y_min - p[..., 1], p[..., 1] - y_max), 0.0)
    return np.hypot(dx, dy)


def guard_segments(guards) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """(start, end, guard index) of every straight piece of every guard's polyline."""
    pieces = []
    for k, guard in enumerate(guards):
        points = np.asarray(guard.points, dtype=float).reshape(-1, 2)
        for a, b in zip(points[:-1], points[1:], strict=True):
            pieces.append((a, b, k))
    return pieces


def _orientation(p, q, r) -> float:
    return float((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))


def segments_cross(p1, p2, q1, q2) -> bool:
    """Whether the closed segments p1-p2 and q1-q2 share a point."""
    p1, p2, q1, q2 = (np.asarray(v, dtype=float) for v in (p1, p2, q1, q2))
    d1, d2 = _orientation(q1, q2, p1), _orientation(q1, q2, p2)
    d3, d4 = _orientation(p1, p2, q1), _orientation(p1, p2, q2)
    if ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)) and d1 and d2 and d3 and d4:
        return True

    def on(a, b, c, d) -> bool:
        return (
            d == 0
            and min(a[0], b[0]) - 1e-12 <= c[0] <= max(a[0], b[0]) + 1e-12
            and (min(a[1], b[1]) - 1e-12 <= c[1] <= max(a[1], b[1]) + 1e-12)
        )

    return on(q1, q2, p1, d1) or on(q1, q2, p2, d2) or on(p1, p2, q1, d3) or on(p1, p2, q2, d4)


def first_crossing(path_xy, guards) -> tuple[int, int] | None:
    """(path segment index, guard index) of the first guard a walk crosses, or None."""
    pieces = guard_segments(guards)
    path = np.asarray(path_xy, dtype=float).reshape(-1, 2)
    for i, (a, b) in enumerate(zip(path[:-1], path[1:], strict=True)):
        for start, end, k in pieces:
            if segments_cross(a, b, start, end):
                return i, k
    return None


def distance_to_segments(points: np.ndarray, guards) -> np.ndarray:
    """(N,) distance of each point (N, 2) to the nearest guard piece (inf without guards)."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    best = np.full(len(points), np.inf)
    for start, end, _ in guard_segments(guards):
        d = end - start
        length2 = float(d @ d)
        t = np.zeros(len(points)) if length2 == 0 else np.clip((points - start) @ d / length2, 0, 1)
        best = np.minimum(best, np.linalg.norm(points - (start + t[:, None] * d), axis=1))
    return best
