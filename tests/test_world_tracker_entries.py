"""The world tracker at the edge of the covered area, on hand-built heads: a person walking in is
reported from his first fitted head (``entry_min_hits``; with ``entry_border_cut`` also from a
head whose fit the image border refused), anyone else after ``min_hits``."""

import dataclasses

import numpy as np
from test_world_tracker import CELL, CONFIG, DT, K, _head, _run  # two cameras straight down

from barrierless.systems.covered_area import at_edge, cut_by_border
from barrierless.systems.world_tracker import (
    HEAD_COLUMNS,
    WorldTrackerState,
    reported_world_tracks,
    world_step,
)

BEFORE = dataclasses.replace(CONFIG, entry_min_hits=CONFIG.min_hits, entry_border_cut=False)
ENTRY = dataclasses.replace(CONFIG, entry_min_hits=1, entry_border_cut=False)
# Camera 0 sees x in [-1.03, 1.03] at 1.75 m: a head at x = 1.0 lies at the edge of the
# covered area, one at x = 0.3 inside it.
EDGE, INSIDE = (1.0, -0.6), (0.3, -0.6)


def _counts(frames, config):
    return [len(t) for t in _run(frames, config=config)[1]]


def test_the_heads_used_here_lie_where_the_docstring_says():
    assert at_edge(np.array(EDGE), 1.75, CELL, CONFIG.entry_margin)
    assert not at_edge(np.array(INSIDE), 1.75, CELL, CONFIG.entry_margin)


def test_a_person_walking_in_is_reported_at_his_first_fitted_head():
    walk_in = [[_head(*EDGE, 0)] for _ in range(3)]
    assert _counts(walk_in, BEFORE) == [0, 1, 1]
    assert _counts(walk_in, ENTRY) == [1, 1, 1]
    # Inside the covered area a new head is a detector's doubt as much as a person: min_hits.
    inside = [[_head(*INSIDE, 0)] for _ in range(3)]
    assert _counts(inside, ENTRY) == [0, 1, 1]


def test_an_entry_seen_once_is_not_coasted_and_one_seen_min_hits_times_is():
    # Seen once: reported in that frame only; seen again: reported, then coasted as any track.
    once = [[_head(*EDGE, 0)], [], [], [_head(*EDGE, 0)], [_head(*EDGE, 0)], [], []]
    assert _counts(once, ENTRY) == [1, 0, 0, 1, 1, 1, 1]
    state, _ = _run([[_head(*EDGE, 0)]] + [[]] * (CONFIG.max_age + 2), config=ENTRY)
    assert not state.tracks  # never held: one sighting is not a person to hold


def test_a_refused_fit_is_no_head_hit_at_the_edge_either():
    # An entry whose first head the depth called a box waits for a fitted one.
    box_first = [[_head(*EDGE, 0, head_shaped=False)], [_head(*EDGE, 0)], [_head(*EDGE, 0)]]
    assert _counts(box_first, ENTRY) == [0, 1, 1]


BORDER = dataclasses.replace(ENTRY, entry_border_cut=True)


def _seen_head(x, y, camera, head_shaped=True, height=1.75):
    # A head at its image point in ``camera`` (the rows above put every head at the centre).
    centre = CELL.footprints[camera].X_WC.inverse().multiply(np.array([x, y, height - 0.11]))
    u, v = (K[:2, :2] @ (centre[:2] / centre[2]) + K[:2, 2]).tolist()
    return [x, y, height, 1.0, camera, u, v, 0.9, float(head_shaped)]


def test_cut_by_border_asks_whether_the_heads_image_crosses_the_band_without_depth():
    # At x = 1.0 the head's image (radius 32 px) reaches past column 631 of camera 0.
    assert cut_by_border(np.array([_seen_head(*EDGE, 0)]), CELL)
    assert not cut_by_border(np.array([_seen_head(*INSIDE, 0)]), CELL)
    # Every head of a measurement must be cut: one camera's whole view says what the head is.
    both = np.array([_seen_head(*EDGE, 0), _seen_head(*INSIDE, 0)])
    assert not cut_by_border(both, CELL)
    assert not cut_by_border(np.zeros((0, 9)), CELL)


def test_with_entry_border_cut_a_fit_the_border_refused_reports_an_entry_in_its_frames_only():
    box_first = [[_seen_head(*EDGE, 0, head_shaped=False)], [_head(*EDGE, 0)], [_head(*EDGE, 0)]]
    assert _counts(box_first, ENTRY) == [0, 1, 1]
    assert _counts(box_first, BORDER) == [1, 1, 1]
    # Refused border reads alone: reported while matched, never min_hits (never coasted).
    refused = [[_seen_head(*EDGE, 0, head_shaped=False)]] * 4 + [[]] * 2
    assert _counts(refused, BORDER) == [1, 1, 1, 1, 0, 0]
    state, _ = _run(refused[:4], config=BORDER)
    (track,) = state.tracks
    assert (track.head_hits, track.border_hits) == (0, 4)


def test_a_refused_fit_away_from_the_border_or_inside_the_covered_area_counts_for_nothing():
    # A refused fit on a head the border does not cut: what a carried box gives.
    box = [[_seen_head(0.95, -0.6, 0, head_shaped=False)]] * 3
    assert not cut_by_border(np.array(box[0]), CELL)
    assert at_edge(np.array([0.95, -0.6]), 1.75, CELL, CONFIG.entry_margin)
    assert _counts(box, BORDER) == [0, 0, 0]
    # Camera 0's border cuts a head at y = 0.15, which camera 1 sees whole: not an entry.
    cut_inside = [[_seen_head(0.3, 0.15, 0, head_shaped=False)]] * 3
    assert cut_by_border(np.array(cut_inside[0]), CELL)
    assert not at_edge(np.array([0.3, 0.15]), 1.75, CELL, CONFIG.entry_margin)
    assert _counts(cut_inside, BORDER) == [0, 0, 0]


def test_entry_border_cut_decides_only_what_is_reported():
    """The same tracks (ids, hits, misses, head hits) with the rule and without: a walk-in
    whose first reads the border cut, a second person inside, misses between."""
    frames = (
        [[_seen_head(*EDGE, 0, head_shaped=False), _head(*INSIDE, 1)]] * 2
        + [[_head(0.97, -0.6, 0)], []]
        + [[_head(0.9, -0.6, 0), _seen_head(0.3, 0.15, 0, head_shaped=False)]] * 3
    )
    tracks = []
    for config in (ENTRY, BORDER):
        state, _ = _run(frames, config=config)
        tracks.append([(t.id, t.hits, t.time_since_update, t.head_hits) for t in state.tracks])
    assert tracks[0] == tracks[1]
    assert state.tracks[0].border_hits == 2


UNCONTINUED = dataclasses.replace(CONFIG, entry_continuation=False)
CONTINUED = dataclasses.replace(CONFIG, entry_continuation=True)


def _scored(frames, config, start_score=0.5):
    """Reported track counts per frame, with low-score continuation (heads under
    ``start_score`` that fitted a head only continue tracks)."""
    state = WorldTrackerState(slot_ids=np.full(4, -1, np.int64))
    counts = []
    for heads in frames:
        heads = np.array(heads, dtype=float).reshape(-1, len(HEAD_COLUMNS))
        state = world_step(state, heads, DT, config, CELL, start_score)
        counts.append(len(reported_world_tracks(state, config, CELL)))
    return counts


def _low(x, y, camera, score=0.4):
    return [x, y, 1.75, 1.0, camera, 320.0, 240.0, score, 1.0]


def test_with_entry_continuation_a_low_fitted_head_continues_a_walk_in_reported_last_frame():
    # A walk-in's first head is full (reported: entry_min_hits), his second scores 0.4.
    frames = [[_head(*EDGE, 0)], [_low(*EDGE, 0)], [_head(*EDGE, 0)]]
    assert _scored(frames, UNCONTINUED) == [1, 0, 1]
    assert _scored(frames, CONTINUED) == [1, 1, 1]
    # Missed a frame in between: no longer reported, not continued.
    gap = [[_head(*EDGE, 0)], [], [_low(*EDGE, 0)], [_low(*EDGE, 0)]]
    assert _scored(gap, CONTINUED) == [1, 0, 0, 0]
    # Inside the covered area a track not yet reported is never continued.
    inside = [[_head(*INSIDE, 0)]] + [[_low(*INSIDE, 0)]] * 3
    assert _scored(inside, CONTINUED) == [0, 0, 0, 0]
