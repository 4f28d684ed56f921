"""The world tracker's association where tracks compete (``followed_nearest``), on hand-built
heads: a person's track keeps his measurement against a second track beside him."""

import dataclasses

import numpy as np
from test_world_tracker import CONFIG, _head, _run  # two cameras straight down

MOST = dataclasses.replace(CONFIG, followed_nearest=False)  # as many matches as possible first
NEAREST = dataclasses.replace(CONFIG, followed_nearest=True)


def _row(x, y, camera, score, head_shaped=True):
    return [x, y, 1.75, 1.0, camera, 320.0, 240.0, score, float(head_shaped)]


def _person_and_thing():
    """A person stands at (0.5, 0); camera 1 takes a thing 0.22 m from his head for a head for
    3 frames (a second track, reported). Then the thing's head (0.17 m off) joins the person's
    measurement, and camera 0 reads a crown off a box 0.18 m from him: the thing's track can
    reach only the person's measurement, the person's track both."""
    steady = [[_head(0.5, 0.0, 0)]] * 5
    thing = [[_head(0.5, 0.0, 0), _row(0.5, 0.22, 1, 0.6)]] * 3
    merged = [
        [_row(0.5, 0.0, 0, 0.9), _row(0.65, -0.1, 0, 0.6, False), _row(0.5, 0.17, 1, 0.55, False)]
    ]
    return steady + thing + merged + [[_head(0.5, 0.0, 0)]] * 2


def _person_track(history):
    # The id of the reported track nearest the person, per frame from the fifth.
    return [int(t[np.argmin(np.hypot(t[:, 1] - 0.5, t[:, 2])), 0]) for t in history[4:]]


def test_as_many_matches_as_possible_first_gives_the_person_to_the_track_beside_him():
    _, history = _run(_person_and_thing(), config=MOST)
    assert len(history[7]) == 2  # the thing's track is reported
    assert _person_track(history)[-3:] == [1, 1, 1]  # an identity switch


def test_followed_tracks_nearest_first_keep_the_person_on_his_track():
    _, history = _run(_person_and_thing(), config=NEAREST)
    assert len(history[7]) == 2
    assert set(_person_track(history)) == {0}
    np.testing.assert_allclose(history[8][0, 1:3], [0.5, 0.0])  # matched to his own head


def test_followed_nearest_changes_nothing_where_tracks_do_not_compete():
    frames = [[_head(0.5 + 0.02 * n, 0.0, 0), _head(-0.5, 0.4, 1)] for n in range(12)]
    for config in (MOST, NEAREST):
        _, history = _run(frames, config=config)
        np.testing.assert_array_equal(history[-1][:, 0], [0, 1])
    a = _run(frames, config=MOST)[1]
    b = _run(frames, config=NEAREST)[1]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
