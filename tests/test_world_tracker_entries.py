"""The world tracker at the edge of the covered area, on hand-built heads: a person walking in is
reported from his first fitted head (``entry_min_hits``), anyone else after ``min_hits``."""

import dataclasses

import numpy as np
from test_world_tracker import CELL, CONFIG, _head, _run  # two cameras straight down

from barrierless.systems.world_tracker import at_edge

BEFORE = dataclasses.replace(CONFIG, entry_min_hits=CONFIG.min_hits)  # the rule before
ENTRY = dataclasses.replace(CONFIG, entry_min_hits=1)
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
