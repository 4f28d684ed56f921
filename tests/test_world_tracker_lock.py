"""The world tracker's arithmetic, held to what it computed before it was rewritten on floats.

``tests/data/world_steps.npz`` (``tests/data/record_world_steps.py``, first recorded at 1788385
with filterpy's 4 x 4 Kalman steps and numpy's fusion, re-recorded when tracks lost outside the
protective area came to be kept dormant: the reported tracks and slots unchanged): the heads of
five verification trials of the five- and six-camera cells and four synthetic sequences with
every kind of bad read and people hidden from every camera (held, revived, deleted), and every
step's result. The tracks must be the same tracks (ids, hits, misses, flags, slots: exactly) at
the same places (to 1e-9 m: the two implementations round differently, not more).
"""

import dataclasses
import pathlib

import numpy as np
import pytest
from filterpy.kalman import predict as kf_predict
from filterpy.kalman import update as kf_update
from pydrake.math import RigidTransform

from barrierless.scenario import WorldTrackerConfig
from barrierless.systems import covered_area, world_filter, world_tracker
from barrierless.systems.tracker import motion_model

DATA = np.load(pathlib.Path(__file__).parent / "data" / "world_steps.npz")
DT = 1.0 / 30


def _unpack(key: str, n: int) -> list[np.ndarray]:
    rows, counts = DATA[f"s{n}_{key}"], DATA[f"s{n}_{key}_counts"]
    return np.split(rows, np.cumsum(counts)[:-1])


def _setup(n: int) -> tuple[WorldTrackerConfig, covered_area.CellGeometry]:
    # Settings added since the recording (at the end) keep their defaults; continue_score acts
    # only with a start score, which these steps (the surrogate chain's) do not pass.
    values = DATA[f"s{n}_config"].tolist()
    fields = dataclasses.fields(WorldTrackerConfig)[: len(values)]
    config = WorldTrackerConfig(
        **{f.name: type(f.default)(v) for f, v in zip(fields, values, strict=True)}
    )
    # The steps were recorded before the entry rules (a track that walked in waited for
    # min_hits) and with as many matches as possible first.
    config = dataclasses.replace(
        config, entry_min_hits=config.min_hits, entry_border_cut=False, followed_nearest=False
    )
    bx, by, radius, speed, head_radius = DATA[f"s{n}_cell"].tolist()
    footprints = tuple(
        covered_area.CameraFootprint(
            K=row[:9].reshape(3, 3),
            X_WC=RigidTransform(row[9:25].reshape(4, 4)),
            width=int(row[25]),
            height=int(row[26]),
            border_px=tuple(int(b) for b in row[27:31]),
        )
        for row in DATA[f"s{n}_footprints"]
    )
    cell = covered_area.CellGeometry(
        p_WBase_xy=np.array([bx, by]),
        protective_radius=radius,
        human_speed=speed,
        head_radius=head_radius,
        footprints=footprints,
    )
    return config, cell


@pytest.mark.parametrize("nearest", [False, True], ids=["most_matches", "followed_nearest"])
@pytest.mark.parametrize("n", range(len(DATA["names"])), ids=DATA["names"].tolist())
def test_world_steps_are_the_recorded_ones(n, nearest):
    """Recorded with as many matches as possible first; the followed tracks matched nearest
    first give the same steps on these sequences."""
    config, cell = _setup(n)
    config = dataclasses.replace(config, followed_nearest=nearest)
    state = world_tracker.WorldTrackerState(slot_ids=DATA[f"s{n}_initial_slots"].astype(np.int64))
    heads, tracks, internals = (_unpack(k, n) for k in ("heads", "tracks", "internals"))
    slots = DATA[f"s{n}_slots"]
    for step, frame in enumerate(heads):
        state = world_tracker.world_step(state, frame, DT, config, cell)
        reported = world_tracker.reported_world_tracks(state, config, cell)
        expected = tracks[step]
        assert reported.shape == expected.shape, step
        # id, predicted, held exactly; x, y, height, vx, vy to rounding.
        np.testing.assert_array_equal(reported[:, [0, 4, 5]], expected[:, [0, 4, 5]])
        np.testing.assert_allclose(
            reported[:, [1, 2, 3, 6, 7]],
            expected[:, [1, 2, 3, 6, 7]],
            rtol=0,
            atol=1e-9,
            err_msg=f"step {step}",
        )
        np.testing.assert_array_equal(state.slot_ids, slots[step])
        live = np.array(
            [
                [t.id, t.hits, t.time_since_update, t.head_hits, float(t.entered)]
                + [float(t.dormant)]
                + list(t.mean)
                + list(t.covariance.ravel())
                for t in state.tracks
            ]
        ).reshape(-1, 26)
        np.testing.assert_array_equal(live[:, :6], internals[step][:, :6])
        np.testing.assert_allclose(live[:, 6:10], internals[step][:, 6:10], rtol=0, atol=1e-9)
        np.testing.assert_allclose(live[:, 10:], internals[step][:, 10:], rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("n", range(len(DATA["names"])), ids=DATA["names"].tolist())
def test_the_entry_rule_only_adds_walked_in_tracks_in_their_first_matched_frames(n):
    """With ``entry_min_hits`` 1 the tracks are the recorded ones (ids, hits, flags, filters:
    the rule decides only what is reported), and the reported tracks are the recorded ones
    plus tracks that started at the edge, matched in this frame, not yet ``min_hits``."""
    recorded, cell = _setup(n)
    config = dataclasses.replace(recorded, entry_min_hits=1)
    state = world_tracker.WorldTrackerState(slot_ids=DATA[f"s{n}_initial_slots"].astype(np.int64))
    heads, tracks, internals = (_unpack(k, n) for k in ("heads", "tracks", "internals"))
    added = 0
    for step, frame in enumerate(heads):
        state = world_tracker.world_step(state, frame, DT, config, cell)
        reported = world_tracker.reported_world_tracks(state, config, cell)
        live = np.array(
            [
                [t.id, t.hits, t.time_since_update, t.head_hits, float(t.entered)]
                for t in state.tracks
            ]
        ).reshape(-1, 5)
        np.testing.assert_array_equal(live, internals[step][:, :5], err_msg=f"step {step}")
        extra = set(reported[:, 0].astype(int)) - set(tracks[step][:, 0].astype(int))
        assert set(tracks[step][:, 0].astype(int)) <= set(reported[:, 0].astype(int)), step
        for t in state.tracks:
            if t.id in extra:
                assert t.entered and t.time_since_update == 0, step
                assert t.head_hits < recorded.min_hits, step
        added += len(extra)
    if n == 0:
        assert added > 0  # the first trial has people walking in: the rule is exercised


def test_the_kalman_steps_are_filterpys_four_by_four_ones():
    """Random covariance blocks, gains from tiny to large: the per-axis steps against
    filterpy's predict and update (Joseph form) on the (4, 4) covariance."""
    rng = np.random.default_rng(7)
    config = WorldTrackerConfig()
    F, Q = motion_model(DT, config.acceleration_sigma)
    R = config.measurement_sigma**2 * np.eye(2)
    H = np.hstack([np.eye(2), np.zeros((2, 2))])
    q = world_filter.process_noise(DT, config.acceleration_sigma)
    for _ in range(500):
        a, c = 10.0 ** rng.uniform(-6, 1, 2)
        b = rng.uniform(-0.9, 0.9) * np.sqrt(a * c)
        track = world_filter.WorldTrack(id=0, x=tuple(rng.normal(0, 1, 4)), p=(a, b, c))
        mean, covariance = kf_predict(track.mean, track.covariance, F, Q)
        predicted = world_filter.predict(track, DT, q)
        np.testing.assert_allclose(predicted.mean, mean, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(predicted.covariance, covariance, rtol=1e-12, atol=1e-18)
        z = rng.normal(0, 1, 2)
        mean, covariance = kf_update(mean, covariance, z, R, H)
        x, p = world_filter.update(predicted.x, predicted.p, *z, R[0, 0])
        updated = predicted._replace(x=x, p=p)
        np.testing.assert_allclose(updated.mean, mean, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(updated.covariance, covariance, rtol=1e-9, atol=1e-16)
