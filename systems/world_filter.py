"""The world tracker's tracks and their Kalman filter, on floats.

A track's filter is constant velocity over ``[x, y, vx, vy]`` (m, m/s) with white-noise
acceleration, and observes ``[x, y]`` with the same noise on each axis. The motion model, the
measurement and a new track's covariance (:func:`initial_covariance`) treat x and y alike and
apart, so the (4, 4) covariance is one (2, 2) block ``[[position, position-velocity],
[position-velocity, velocity]]`` shared by both axes: a track keeps its three numbers
(:attr:`WorldTrack.p`). :func:`predict` and :func:`update` are filterpy's ``predict`` and
``update`` (Joseph form) on that block; tests/test_world_tracker_lock.py holds them to
filterpy's (4, 4) steps. Plain Python: on a frame-set's few tracks numpy's and filterpy's
per-call costs were most of the work.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class WorldTrack(NamedTuple):
    """One tracked person of :mod:`barrierless.systems.world_tracker` (immutable: its
    ``world_step`` makes new ones).

    Attributes:
        id: the track's identity (never re-used within one WorldTrackerState's history).
        x: Kalman state mean (x, y, vx, vy), m and m/s (:attr:`mean` as an array).
        p: Kalman covariance of each axis (position variance, position-velocity covariance,
            velocity variance), the same for x and y (:attr:`covariance` as the (4, 4) array).
        hits: frames in which the track was matched (the creating one counts).
        time_since_update: consecutive frames without a match.
        height: last measured crown height, m (NaN: never measured).
        seen: (x, y) where the track was last matched, m (:attr:`seen_xy` as an array).
        cameras: cameras that saw it in its latest matched frame (a sorted tuple of indices).
        head_hits: matches that were not a measured head whose depth fitted no head shape
            (the world tracker's ``is_confirmed``).
        entered: it started at the edge of the covered area (the world tracker's ``at_edge``),
            where a person walks in; one that started inside may be a false positive
            (its ``holds``).
        dormant: it was lost outside the protective area more than ``max_age`` frames ago:
            kept, not reported, so that the person seen again where he was lost is this track
            again (the world tracker's lost-track rule).
        border_hits: matches whose every head read fitted no head shape while the head's image
            crossed its camera's valid-depth border (counted with ``entry_border_cut`` only;
            the world tracker's ``is_confirmed``).
    """

    id: int
    x: tuple[float, float, float, float]
    p: tuple[float, float, float]
    hits: int = 1
    time_since_update: int = 0
    height: float = float("nan")
    seen: tuple[float, float] | None = None
    cameras: tuple[int, ...] = ()
    head_hits: int = 1
    entered: bool = True
    dormant: bool = False
    border_hits: int = 0

    @property
    def mean(self) -> np.ndarray:
        """(4,) [x, y, vx, vy]."""
        return np.array(self.x)

    @property
    def covariance(self) -> np.ndarray:
        """(4, 4) over [x, y, vx, vy]."""
        a, b, c = self.p
        return np.array([[a, 0, b, 0], [0, a, 0, b], [b, 0, c, 0], [0, b, 0, c]], dtype=float)

    @property
    def seen_xy(self) -> np.ndarray | None:
        """(2,) where it was last matched, m."""
        return None if self.seen is None else np.array(self.seen)


def predict(track: WorldTrack, dt: float, q: tuple[float, float, float]) -> WorldTrack:
    """The constant-velocity prediction: x' = F x, P' = F P F^T + Q, per axis."""
    x, y, vx, vy = track.x
    a, b, c = track.p
    b_dt = b + dt * c
    return track._replace(
        x=(x + dt * vx, y + dt * vy, vx, vy),
        p=(a + dt * b + dt * b_dt + q[0], b_dt + q[1], c + q[2]),
        time_since_update=track.time_since_update + 1,
    )


def update(
    mean: tuple[float, float, float, float],
    p: tuple[float, float, float],
    zx: float,
    zy: float,
    r: float,
) -> tuple[tuple[float, float, float, float], tuple[float, float, float]]:
    """filterpy's update (Joseph form, P = (I - KH) P (I - KH)^T + K R K^T) on one axis's
    (2, 2) block, the same for both axes: measurement [x, y], noise variance r."""
    x, y, vx, vy = mean
    a, b, c = p
    s = a + r
    kp, kv = a / s, b / s
    ex, ey = zx - x, zy - y
    one = 1.0 - kp
    return (
        (x + kp * ex, y + kp * ey, vx + kv * ex, vy + kv * ey),
        (
            one * a * one + kp * r * kp,
            one * (b - kv * a) + kp * r * kv,
            (kv * a - b) * kv + (c - kv * b) + kv * r * kv,
        ),
    )


def process_noise(dt: float, acceleration_sigma: float) -> tuple[float, float, float]:
    """Q of one axis, sigma_a^2 [[dt^4/4, dt^3/2], [dt^3/2, dt^2]], as (Q_pp, Q_pv, Q_vv)."""
    variance = acceleration_sigma**2
    return (variance * (dt**4 / 4), variance * (dt**3 / 2), variance * dt**2)


def initial_covariance(
    measurement_sigma: float, gating: float, dt: float
) -> tuple[float, float, float]:
    """A new track's (2, 2) block: its position as good as a measurement, its velocity anything
    the gate lets through in one frame."""
    return (measurement_sigma**2, 0.0, (gating / dt) ** 2)
