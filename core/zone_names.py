"""The safety zones of the static SSM layout: their values, names and the distance rule.

The one definition of the zones, at the bottom layer: the zone classifier, the supervisor,
the metrics and the reports all read them from here.
"""

from __future__ import annotations

import enum

import numpy as np


class Zone(enum.IntEnum):
    """Safety zones of the static SSM layout; NONE marks an empty operator slot."""

    NONE = -1
    GREEN = 0
    YELLOW = 1
    RED = 2


# The zones' names, from the outermost in, as reports and summary.json write them.
ZONE_ORDER: tuple[str, ...] = ("green", "yellow", "red")
ZONE_NAMES: dict[int, str] = {
    int(Zone.GREEN): "green",
    int(Zone.YELLOW): "yellow",
    int(Zone.RED): "red",
}


def classify_distances(distances: np.ndarray, *, S_a: float, S_b: float) -> np.ndarray:
    """Zones of horizontal distances: red d <= S_a, yellow S_a < d <= S_b, green d > S_b.

    Args:
        distances: horizontal distances from the robot base, metres (NaN = empty slot).
        S_a: red-zone radius, metres.
        S_b: outer radius of the yellow zone, metres.

    Returns:
        Integer zones (Zone values), NONE for NaN distances.
    """
    d = np.asarray(distances, dtype=float)
    zones = np.full(d.shape, int(Zone.GREEN))
    zones[d <= S_b] = int(Zone.YELLOW)
    zones[d <= S_a] = int(Zone.RED)
    zones[np.isnan(d)] = int(Zone.NONE)
    return zones
