"""What the cameras of a cell cover, as the world tracker asks it: where each camera gives
depth (:class:`CameraFootprint`), whether a head lies at the edge of the covered area
(:func:`at_edge`: where a new person may come in) and whether a head's image crosses its
camera's valid-depth border (:func:`cut_by_border`: a fit that border refused says nothing
about the head). Plain numpy on a few points per frame-set.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.math import RigidTransform

from barrierless.systems.position_estimator import NOMINAL_HEIGHT

# Directions of the samples around a measurement that the edge test checks.
_EDGE_DIRECTIONS = np.array(
    [[np.cos(a), np.sin(a)] for a in np.linspace(0.0, 2 * np.pi, 8, endpoint=False)]
)


@dataclasses.dataclass(frozen=True)
class CameraFootprint:
    """Where one camera gives depth: what the edge test needs.

    Attributes:
        K: (3, 3) intrinsics.
        X_WC: the depth frame's pose in the world.
        width, height: image size, px.
        border_px: [left, right, top, bottom] band without depth, px.
    """

    K: np.ndarray
    X_WC: RigidTransform
    width: int
    height: int
    border_px: tuple[int, int, int, int]

    def sees(self, p_W: np.ndarray) -> np.ndarray:
        """(N,) whether each world point (N, 3) projects inside the valid depth area."""
        p_C = self.X_WC.inverse().multiply(np.asarray(p_W, dtype=float).reshape(-1, 3).T)
        z = p_C[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.K[0, 0] * p_C[0] / z + self.K[0, 2]
            v = self.K[1, 1] * p_C[1] / z + self.K[1, 2]
        left, right, top, bottom = self.border_px
        return (
            (z > 0)
            & (u >= left)
            & (u <= self.width - 1 - right)
            & (v >= top)
            & (v <= self.height - 1 - bottom)
        )


@dataclasses.dataclass(frozen=True)
class CellGeometry:
    """What the world tracker knows of the cell.

    Attributes:
        p_WBase_xy: the robot base, m.
        protective_radius: the protective area's radius around the base, m.
        human_speed: v_h, m/s (how far a lost person may have walked).
        head_radius: the head sphere radius, m (a crown height -> the head centre).
        footprints: the cameras' footprints (the edge test).
    """

    p_WBase_xy: np.ndarray
    protective_radius: float
    human_speed: float
    head_radius: float
    footprints: tuple[CameraFootprint, ...]


def at_edge(xy: np.ndarray, height: float, cell: CellGeometry, margin: float) -> bool:
    """Whether a head at ``xy`` lies within ``margin`` of a point no camera sees (or outside the
    protective area): where a new person may come in."""
    xy = np.asarray(xy, dtype=float)
    if np.linalg.norm(xy - cell.p_WBase_xy) > cell.protective_radius:
        return True
    z = (NOMINAL_HEIGHT if not np.isfinite(height) else height) - cell.head_radius
    samples = np.vstack([xy, xy + margin * _EDGE_DIRECTIONS])
    points = np.column_stack([samples, np.full(len(samples), z)])
    seen = np.zeros(len(points), bool)
    for footprint in cell.footprints:
        seen |= footprint.sees(points)
    return not bool(seen.all())


def cut_by_border(rows: np.ndarray, cell: CellGeometry) -> bool:
    """Whether every head of ``rows`` (world heads, columns x, y, height, measured, camera, u, v,
    ...: :data:`barrierless.systems.head_fusion.HEAD_COLUMNS`) is cut by its camera's
    valid-depth border: the disc of radius ``fx * head_radius / z`` around its image point
    (u, v), z the depth of its centre (``head_radius`` under its crown), crosses the band
    without depth. False for no rows."""
    rows = np.asarray(rows, dtype=float).reshape(-1, 9)
    if len(rows) == 0:
        return False
    for x, y, crown, _, camera, u, v, *_ in rows.tolist():
        footprint = cell.footprints[int(camera)]
        centre = np.array([x, y, crown - cell.head_radius])
        z = footprint.X_WC.inverse().multiply(centre)[2]
        if not z > 0:
            return False
        radius = footprint.K[0, 0] * cell.head_radius / z
        left, right, top, bottom = footprint.border_px
        inside = (
            u - radius >= left
            and u + radius <= footprint.width - 1 - right
            and v - radius >= top
            and v + radius <= footprint.height - 1 - bottom
        )
        if inside:
            return False
    return True
