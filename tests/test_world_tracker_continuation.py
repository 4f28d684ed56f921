"""The world tracker's low-score continuation (ByteTrack's second stage) on hand-built heads:
heads under the start score continue reported tracks and nothing else."""

import numpy as np
from test_world_tracker import CELL, DT  # two cameras straight down, side by side along y

from barrierless.scenario import WorldTrackerConfig
from barrierless.systems.head_fusion import fuse_heads
from barrierless.systems.world_tracker import (
    HEAD_COLUMNS,
    WorldTrackerState,
    reported_world_tracks,
    world_step,
)

CONFIG = WorldTrackerConfig(continue_score=0.25)
START = 0.5


def _head(x, y, score, camera=0):
    return [x, y, 1.75, 1.0, camera, 320.0, 240.0, score, 1.0]


def _run(frames, start_score=START):
    state = WorldTrackerState(slot_ids=np.full(4, -1, np.int64))
    history = []
    for heads in frames:
        heads = np.array(heads, dtype=float).reshape(-1, len(HEAD_COLUMNS))
        state = world_step(state, heads, DT, CONFIG, CELL, start_score)
        history.append(reported_world_tracks(state, CONFIG, CELL))
    return state, history


def _walk(scores, speed=0.5):
    """One person walking along +x from (0.3, 0.6) inside the protective area, one head a frame
    with the given scores; returns the frames and his true x per frame."""
    xs = 0.3 + speed * DT * np.arange(len(scores))
    return [[_head(x, 0.6, s)] for x, s in zip(xs, scores, strict=True)], xs


def test_a_person_scored_under_the_threshold_stays_followed_where_he_is():
    # Followed for 1 s at full scores, then 1.5 s at 0.3-0.49 (past max_age and beyond).
    rng = np.random.default_rng(0)
    scores = np.concatenate([np.full(30, 0.8), rng.uniform(0.3, 0.49, 45)])
    frames, xs = _walk(scores)
    _, on = _run(frames)
    for step in range(1, len(frames)):
        assert len(on[step]) == 1, step
        track = on[step][0]
        assert track[0] == 0 and track[4] == 0.0, step  # his id, matched (not predicted)
        np.testing.assert_allclose(track[1:3], [xs[step], 0.6], atol=1e-12)
    # Without the low heads (what the detector at its threshold gives) he is lost: held where
    # he was last seen while he walks on.
    _, off = _run([f if s >= START else [] for f, s in zip(frames, scores, strict=True)])
    assert off[-1][0, 4] == 1.0 and off[-1][0, 5] == 1.0  # predicted, held
    assert abs(off[-1][0, 1] - xs[-1]) > 0.5


def test_low_score_heads_never_start_a_track():
    state, history = _run([[_head(0.5, 0.5, 0.45), _head(-0.5, 0.2, 0.3)]] * 20)
    assert state.tracks == [] and all(len(t) == 0 for t in history)
    # The same heads as full ones (start score 0) do.
    _, full = _run([[_head(0.5, 0.5, 0.45), _head(-0.5, 0.2, 0.3)]] * 20, start_score=0.0)
    assert len(full[-1]) == 2


def test_low_score_heads_do_not_feed_a_tentative_track():
    # One full detection (a track not reported yet: min_hits 2), then low ones on it.
    frames = [[_head(0.5, 0.5, 0.9)]] + [[_head(0.5, 0.5, 0.4)]] * 10
    state, history = _run(frames)
    assert all(len(t) == 0 for t in history)
    assert all(t.hits == 1 for t in state.tracks)


def test_a_full_head_wins_over_a_low_one_and_low_ones_match_within_gating_only():
    # Followed, then lost (20 frames unseen: held), then a low head 0.5 m away (within the held
    # track's reach, beyond gating): not his; a low head 0.1 m from where he was lost: his.
    seen = [[_head(0.5, 0.5, 0.9)]] * 20
    away = [[_head(1.0, 0.5, 0.45)]] * 3
    _, history = _run(seen + [[]] * 20 + away)
    assert history[-1][0, 5] == 1.0  # still held at where he was lost
    np.testing.assert_allclose(history[-1][0, 1:3], [0.5, 0.5])
    _, history = _run(seen + [[]] * 20 + [[_head(0.6, 0.5, 0.45)]])
    assert history[-1][0, 4] == 0.0 and history[-1][0, 0] == 0
    np.testing.assert_allclose(history[-1][0, 1:3], [0.6, 0.5])
    # Two heads on a followed person's gate, one full and one low: the full one is matched.
    _, history = _run(seen + [[_head(0.55, 0.5, 0.45), _head(0.6, 0.5, 0.9)]])
    np.testing.assert_allclose(history[-1][0, 1:3], [0.6, 0.5])
    assert len(history[-1]) == 1


def test_a_low_head_merged_with_a_full_one_of_another_camera_is_full():
    # Two cameras see one new person: one scores him 0.4, the other 0.9: he starts a track,
    # placed by the full head.
    frames = [[_head(0.5, 0.5, 0.4, camera=0), _head(0.52, 0.5, 0.9, camera=1)]] * 3
    _, history = _run(frames)
    assert len(history[-1]) == 1
    np.testing.assert_allclose(history[-1][0, 1:3], [0.52, 0.5])


def test_a_group_is_placed_by_its_full_heads_and_by_a_low_one_only_alone():
    low = _head(0.6, 0.5, 0.4, camera=1)  # a continuation-only head, 0.1 m off
    (m,) = fuse_heads(np.array([_head(0.5, 0.5, 0.9), low]), 0.2, start_score=START)
    assert (m.x, m.y, m.cameras, m.score) == (0.5, 0.5, (0, 1), 0.9)
    (m,) = fuse_heads(np.array([low]), 0.2, start_score=START)
    assert (m.x, m.score) == (0.6, 0.4)
    # Every head places the group with the continuation off.
    (m,) = fuse_heads(np.array([_head(0.5, 0.5, 0.9), low]), 0.2)
    assert m.x == 0.55


def test_a_low_head_that_fits_no_head_shape_continues_nothing():
    # A followed person (or a carried box's false track) then seen only by low heads whose
    # depth fits no upright head: the track coasts and is held as without them.
    frames, xs = _walk(np.concatenate([np.full(30, 0.8), np.full(20, 0.4)]))
    for heads in frames[30:]:
        heads[0][8] = 0.0
    _, history = _run(frames)
    assert history[-1][0, 4] == 1.0 and history[-1][0, 5] == 1.0  # predicted, held
    # The same heads fitted as heads keep it matched.
    for heads in frames[30:]:
        heads[0][8] = 1.0
    _, history = _run(frames)
    assert history[-1][0, 4] == 0.0
