"""Fusing the world-frame heads of every camera of one instant into one measurement per person.

The world tracker's first step (:mod:`barrierless.systems.world_tracker`): a head of one camera
joins the nearest group within ``merge_radius`` that holds no head of that camera yet; the most
confident heads found the groups. A group is one :class:`Measurement`. Plain Python on floats
(a frame-set has a few heads).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

# Columns of the world heads array (M, 9) of all cameras of one instant. ``measured``: the depth
# gave the head's crown; ``head_shaped``: that depth also fitted an upright head ellipsoid (a
# measured head that is not head-shaped is a crown read off something flat or boxy).
HEAD_COLUMNS = ("x", "y", "height", "measured", "camera", "u", "v", "score", "head_shaped")


class Measurement(NamedTuple):
    """One person's heads of one instant (:func:`fuse_heads`).

    Attributes:
        x, y: where the best reads put it (head-shaped fits, else crowns, else rays), m.
        height: mean crown height of the heads whose depth was read (NaN if none), m.
        measured: some camera's depth gave its crown.
        not_head_shaped: some camera read its crown and none fitted a head shape to it.
        cameras: the cameras that saw it (a sorted tuple).
        rows: its rows in the heads array, sorted.
        score: the best detector score of its heads.
        read: the rows whose depth gave its crown (of the heads that place it), sorted.
    """

    x: float
    y: float
    height: float
    measured: bool
    not_head_shaped: bool
    cameras: tuple[int, ...]
    rows: tuple[int, ...]
    score: float = 1.0
    read: tuple[int, ...] = ()

    @property
    def xy(self) -> np.ndarray:
        """(2,) [x, y], m."""
        return np.array([self.x, self.y])


def _mean(values: list[float]) -> float:
    # In order, as numpy's mean of a few values (Python's sum() compensates from 3.12 on).
    total = 0.0
    for value in values:
        total += value
    return total / len(values)


def as_heads(heads: np.ndarray) -> np.ndarray:
    """``heads`` as a float (M, 9) array of :data:`HEAD_COLUMNS`; raises ValueError, quoting
    the shape, for another shape or non-finite positions."""
    array = np.asarray(heads, dtype=float)
    if array.size == 0:
        return np.zeros((0, len(HEAD_COLUMNS)))
    if array.ndim != 2 or array.shape[1] != len(HEAD_COLUMNS):
        raise ValueError(f"heads must have shape (M, {len(HEAD_COLUMNS)}); got {array.shape!r}")
    if not np.all(np.isfinite(array[:, :2])):
        raise ValueError(f"heads must have finite positions; got {array[:, :2]!r}")
    return array


def fuse_heads(
    heads: np.ndarray, merge_radius: float, start_score: float = 0.0
) -> list[Measurement]:
    """Groups the heads of all cameras of one instant into one measurement per person.

    Args:
        heads: (M, 9) rows of :data:`HEAD_COLUMNS`.
        merge_radius: heads of different cameras closer than this are one person, m.
        start_score: heads scoring under this (continuation-only) join groups but place a
            group only when none of its heads scores at least this (0: every head places).

    Returns:
        One :class:`Measurement` per group, in the order the groups were founded.
    """
    rows = as_heads(heads).tolist()
    # The most confident heads found the groups first; ties keep the input order.
    order = sorted(range(len(rows)), key=lambda i: -rows[i][7])
    groups: list[list[int]] = []
    cameras_of: list[set[float]] = []
    for i in order:
        x, y, camera = rows[i][0], rows[i][1], rows[i][4]
        best, best_distance = -1, merge_radius
        for g, members in enumerate(groups):
            if camera in cameras_of[g]:
                continue
            dx = _mean([rows[j][0] for j in members]) - x
            dy = _mean([rows[j][1] for j in members]) - y
            distance = math.sqrt(dx * dx + dy * dy)
            if distance <= best_distance:
                best, best_distance = g, distance
        if best < 0:
            groups.append([i])
            cameras_of.append({camera})
        else:
            groups[best].append(i)
            cameras_of[best].add(camera)
    measurements = []
    for members in groups:
        members = sorted(members)
        # Placed and judged by its full heads where it has one (a continuation-only head beside
        # them may be a shoulder or a glimpse at an image border); its cameras are all of them.
        placing = [j for j in members if rows[j][7] >= start_score] or members
        read = [j for j in placing if rows[j][3] > 0.5]
        shaped = [j for j in read if rows[j][8] > 0.5]
        # Placed where the best reads put it: head-shaped fits, else crowns, else rays.
        used = shaped if shaped else read if read else placing
        measurements.append(
            Measurement(
                x=_mean([rows[j][0] for j in used]),
                y=_mean([rows[j][1] for j in used]),
                height=_mean([rows[j][2] for j in read]) if read else math.nan,
                measured=bool(read),
                not_head_shaped=bool(read) and not shaped,
                cameras=tuple(sorted({int(rows[j][4]) for j in members})),
                rows=tuple(members),
                score=max(rows[j][7] for j in members),
                read=tuple(read),
            )
        )
    return measurements
