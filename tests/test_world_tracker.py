"""The world tracker on hand-built heads: fusion, hand-over, and the lost-track rule."""

import copy
import dataclasses

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from barrierless.scenario import WorldTrackerConfig
from barrierless.systems.covered_area import CameraFootprint, CellGeometry, at_edge
from barrierless.systems.world_tracker import (
    HEAD_COLUMNS,
    WorldTrackerState,
    fuse_heads,
    holds,
    reported_world_tracks,
    world_step,
)

DT = 1.0 / 30
CONFIG = WorldTrackerConfig()
# Frames a track that started inside the covered area must be followed before it may be held.
FOLLOWED = int(np.ceil(CONFIG.interior_hold_after / DT))
K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])


def _footprint(x, y):
    # Straight down from 3.45 m: +z of the camera is world -z.
    X_WC = RigidTransform(RollPitchYaw(np.pi, 0, 0), [x, y, 3.45])
    return CameraFootprint(K=K, X_WC=X_WC, width=640, height=480, border_px=(8, 8, 4, 4))


# Two cameras side by side along y (u along world x): y in [-1.38, 0.18] and [-0.18, 1.38]
# at 1.75 m, x in [-1.03, 1.03].
CELL = CellGeometry(
    p_WBase_xy=np.zeros(2),
    protective_radius=1.55,
    human_speed=1.6,
    head_radius=0.11,
    footprints=(_footprint(0.0, -0.6), _footprint(0.0, 0.6)),
)


def _head(x, y, camera, height=1.75, measured=True, head_shaped=True):
    return [x, y, height, float(measured), camera, 320.0, 240.0, 0.9, float(head_shaped)]


def _run(frames, state=None, config=CONFIG, cell=CELL):
    state = state or WorldTrackerState(slot_ids=np.full(4, -1, np.int64))
    history = []
    for heads in frames:
        state = world_step(state, np.array(heads).reshape(-1, len(HEAD_COLUMNS)), DT, config, cell)
        history.append(reported_world_tracks(state, config, cell))
    return state, history


def test_one_person_seen_by_two_cameras_is_one_track():
    frames = [[_head(0.5, 0.0, 0), _head(0.52, 0.01, 1)] for _ in range(10)]
    _, history = _run(frames)
    assert all(len(t) == 1 for t in history[1:]), [len(t) for t in history]
    np.testing.assert_allclose(history[-1][0, 1:3], [0.51, 0.005], atol=1e-9)


def test_two_people_seen_by_two_cameras_are_two_tracks():
    frames = [
        [_head(0.5, 0.0, 0), _head(0.51, 0.0, 1), _head(0.5, 0.45, 0), _head(0.5, 0.46, 1)]
        for _ in range(6)
    ]
    _, history = _run(frames)
    assert len(history[-1]) == 2


def test_two_heads_of_one_camera_are_never_merged():
    groups = fuse_heads(np.array([_head(0.5, 0.0, 0), _head(0.6, 0.0, 0)]), merge_radius=0.2)
    assert len(groups) == 2


def test_a_person_walking_from_one_view_into_the_next_keeps_the_identity():
    frames = []
    for k in range(80):
        y = -1.2 + 1.2 * k * DT  # 1.2 m/s along +y
        heads = []
        if y <= 0.15:
            heads.append(_head(0.9, y, 0))
        if y >= -0.15:
            heads.append(_head(0.9, y + 0.005, 1))
        frames.append(heads)
    _, history = _run(frames)
    ids = {int(i) for tracks in history[1:] for i in tracks[:, 0]}
    assert ids == {0}, ids
    assert all(len(t) == 1 for t in history[1:])


def test_a_short_gap_between_two_views_is_bridged_by_coasting():
    # No head is seen for y in (0.1, 0.4) (0.25 s at 1.2 m/s, under max_age): the track coasts
    # on its prediction and the next camera's first detection is matched to it.
    cell = dataclasses.replace(CELL, footprints=(_footprint(0, -0.75), _footprint(0, 0.95)))
    frames = []
    for k in range(70):
        y = -1.0 + 1.2 * k * DT
        frames.append([_head(0.6, y, 0 if y < 0.1 else 1)] if not 0.1 <= y <= 0.4 else [])
    _, history = _run(frames, cell=cell)
    ids = {int(i) for tracks in history[1:] for i in tracks[:, 0]}
    assert ids == {0}, ids


def _distance(tracks):
    return np.hypot(tracks[:, 1], tracks[:, 2])


@pytest.mark.parametrize("walk", [(0.0, -1.5), (0.0, 1.5), (1.5, 0.0)])
def test_a_track_lost_inside_the_area_keeps_its_zone_or_a_more_cautious_one(walk):
    # Followed standing, then walking at 1.5 m/s in some direction, then never seen again
    # (occluded).
    velocity = np.array(walk)
    start = np.array([0.2, -1.0])
    standing = [[_head(*start, 0)] for _ in range(FOLLOWED)]
    seen = standing + [[_head(*(start + velocity * k * DT), 0)] for k in range(10)]
    state, history = _run(seen)
    last_distance = _distance(history[-1])[0]
    lost_frames = int(CONFIG.lost_timeout / DT)
    state, lost = _run([[]] * (lost_frames + 2), state=state)
    held = lost[:lost_frames]
    assert all(len(t) == 1 and t[0, 0] == 0 for t in held)
    assert max(_distance(t)[0] for t in held) <= last_distance + 1e-12
    assert all(t[0, 4] == 1.0 for t in held)  # predicted
    assert len(lost[-1]) == 0, "deleted once the timeout has passed"


def test_a_track_lost_outside_the_area_is_deleted_after_max_age():
    seen = [[_head(1.9, 0.0, 0)] for _ in range(5)]
    state, _ = _run(seen)
    _, lost = _run([[]] * (CONFIG.max_age + 1), state=state)
    assert len(lost[CONFIG.max_age - 1]) == 1 and len(lost[-1]) == 0


def test_a_held_track_is_revived_inside_the_area_but_a_head_at_the_edge_is_a_new_person():
    seen = [[_head(0.6, -0.3, 0)] for _ in range(FOLLOWED)]
    state, _ = _run(seen)
    state, _ = _run([[]] * 30, state=state)  # 1 s lost: held
    # 0.5 m away, well inside the views: the same person.
    _, revived = _run([[_head(0.6, 0.2, 1)]] * 2, state=state)
    assert set(revived[-1][:, 0].astype(int)) == {0}
    # 0.5 m away but at the edge of what the cameras see (x = 1.05 is the border): a newcomer,
    # and the held track stays.
    edge_xy = (1.0, -0.6)
    assert at_edge(np.array(edge_xy), 1.75, CELL, CONFIG.entry_margin)
    assert not at_edge(np.array([0.6, 0.2]), 1.75, CELL, CONFIG.entry_margin)
    state_far, _ = _run([[_head(0.5, -0.4, 0)] for _ in range(FOLLOWED)])
    state_far, _ = _run([[]] * 30, state=state_far)
    _, newcomer = _run([[_head(*edge_xy, 0)]] * 2, state=state_far)
    assert set(newcomer[-1][:, 0].astype(int)) == {0, 1}


def test_a_brief_track_started_inside_is_not_held_but_one_that_walked_in_is():
    """A false positive inside the covered area (a raised hand, a carried box: a few frames)
    is reported while seen and dropped after max_age when lost; a person who walked in past
    the edge is held however briefly he was seen, and one followed inside for
    interior_hold_after is held too."""
    brief = [[_head(0.6, -0.3, 0)] for _ in range(3)]
    state, seen = _run(brief)
    assert len(seen[-1]) == 1 and not state.tracks[0].entered
    assert not holds(state.tracks[0], CONFIG, DT)
    _, lost = _run([[]] * (CONFIG.max_age + 1), state=state)
    assert len(lost[CONFIG.max_age - 1]) == 1 and len(lost[-1]) == 0
    # Walking in from beyond the camera's edge (y = -1.38 at 1.64 m), 3 frames seen.
    walked_in = [[_head(0.3, -1.3 + 1.5 * k * DT, 0)] for k in range(3)]
    state, _ = _run(walked_in)
    assert state.tracks[0].entered and holds(state.tracks[0], CONFIG, DT)
    _, lost = _run([[]] * 30, state=state)
    assert len(lost[-1]) == 1 and lost[-1][0, 5] == 1.0  # held
    # Started inside, followed for interior_hold_after: held.
    state, _ = _run([[_head(0.6, -0.3, 0)] for _ in range(FOLLOWED)])
    assert not state.tracks[0].entered and holds(state.tracks[0], CONFIG, DT)
    _, lost = _run([[]] * 30, state=state)
    assert len(lost[-1]) == 1


def test_bad_heads_are_refused():
    with pytest.raises(ValueError, match="heads must have shape"):
        world_step(WorldTrackerState(), np.zeros((1, 3)), DT, CONFIG, CELL)
    with pytest.raises(ValueError, match="dt=0"):
        world_step(WorldTrackerState(), np.zeros((0, len(HEAD_COLUMNS))), 0, CONFIG, CELL)


def test_a_detection_that_is_never_head_shaped_never_becomes_a_person():
    """A carried box 0.5 m in front of a person, fired on by one camera in every frame: its
    crown is read, its shape is no head's. The person is one track, the box none."""
    frames = [
        [_head(0.4 + 0.01 * t, 0.0, 0), _head(0.9 + 0.01 * t, 0.2, 0, 1.45, head_shaped=False)]
        for t in range(60)
    ]
    _, history = _run(frames)
    assert all(len(t) == 1 for t in history[CONFIG.min_hits :]), [len(t) for t in history]
    assert abs(history[-1][0, 1] - (0.4 + 0.59)) < 1e-9


def test_min_hits_head_shaped_matches_confirm_a_track_and_a_head_without_depth_counts():
    # A head first seen at an image border (its fit refused), then fitted twice: reported from
    # the second fitted frame on, its later refused frames included.
    refused = [[_head(0.5, 0.0, 0, head_shaped=False)] for _ in range(10)]
    fitted = [[_head(0.5, 0.0, 0)]]
    _, history = _run(refused + fitted + refused[:3] + fitted + refused)
    assert [len(t) for t in history] == [0] * 14 + [1] * 11
    # A box whose fit is accepted once in a while: fitted once in these 9 frames, never
    # reported. (A longer carry with a second accepted fit would be: the rule is a count.)
    box = [[_head(0.5, 0.0, 0, head_shaped=k % 5 == 4)] for k in range(9)]
    _, history = _run(box)
    assert [len(t) for t in history] == [0] * 9
    # No depth at all (a dark head the Kinect cannot read): nothing says it is not a head.
    unread = [[_head(0.5, 0.0, 0, measured=False, head_shaped=False)] for _ in range(10)]
    _, history = _run(unread)
    assert len(history[-1]) == 1


def test_a_group_is_placed_at_its_head_shaped_heads():
    # Camera 1's fit was refused (a head cut by its image border): its crown-start position
    # is 6 cm off; camera 0 fitted the head.
    (m,) = fuse_heads(
        np.array([_head(-0.40, 0.90, 0), _head(-0.34, 0.91, 1, 1.56, head_shaped=False)]), 0.2
    )
    np.testing.assert_allclose(m.xy, [-0.40, 0.90])
    assert m.height == pytest.approx((1.75 + 1.56) / 2) and not m.not_head_shaped
    assert m.read == (0, 1)  # both crowns were read


def test_a_followed_person_keeps_his_measurement_against_a_duplicate_started_beside_him():
    """One camera fires twice on one person for a frame (a second detection 12 cm off, no
    depth: it counts as a head); the next frame's one head lies nearer the duplicate's start
    than the person's track. The person's track takes it: no identity switch, and the
    duplicate is never reported."""
    steady = [[_head(0.5, 0.0, 0)] for _ in range(5)]
    twice = [[_head(0.5, 0.0, 0), _head(0.62, 0.0, 0, measured=False, head_shaped=False)]]
    after = [[_head(0.58, 0.0, 0)] for _ in range(15)]
    _, history = _run(steady + twice + after)
    ids = {int(i) for tracks in history for i in tracks[:, 0]}
    assert ids == {0}, ids


def test_world_step_never_changes_the_state_it_is_given():
    """WorldTrackerState is shared by Context clones (its __deepcopy__ returns itself), which
    is sound only while world_step builds a new state and leaves the old one as it was."""
    state, _ = _run([[_head(0.5, 0.0, 0), _head(0.5, 0.5, 1)] for _ in range(FOLLOWED)])
    snapshot = [
        (t.id, t.mean.copy(), t.covariance.copy(), t.seen_xy.copy(), t.hits, t.time_since_update)
        for t in state.tracks
    ]
    slots, n_tracks = state.slot_ids.copy(), len(state.tracks)
    for heads in ([_head(0.55, 0.02, 0)], [], [_head(0.9, -0.9, 0)]):
        world_step(state, np.array(heads).reshape(-1, len(HEAD_COLUMNS)), DT, CONFIG, CELL)
    assert len(state.tracks) == n_tracks and np.array_equal(state.slot_ids, slots)
    for t, (i, mean, cov, seen, hits, missed) in zip(state.tracks, snapshot, strict=True):
        assert (t.id, t.hits, t.time_since_update) == (i, hits, missed)
        assert np.array_equal(t.mean, mean) and np.array_equal(t.covariance, cov)
        assert np.array_equal(t.seen_xy, seen)
    assert copy.deepcopy(state) is state


def test_a_person_lost_outside_the_protective_area_keeps_his_id_when_seen_again_there():
    """Lost outside the protective area, a track is not reported after max_age missed frames
    (the rule as before) but kept, unreported, for lost_timeout: seen again within gating of
    where he was lost, the person is his old track again, reported at once. A detection
    anywhere else does not revive it, and after lost_timeout it is gone."""
    outside = (1.0, 1.2)  # 1.56 m from the base: outside the 1.55 m protective radius, in view
    assert np.hypot(*outside) > CELL.protective_radius
    seen = [[_head(*outside, 1)] for _ in range(FOLLOWED)]
    lost = CONFIG.max_age + 5
    state, history = _run(seen + [[]] * lost)
    assert [len(t) for t in history[FOLLOWED:]] == [1] * CONFIG.max_age + [0] * 5
    assert [t.id for t in state.tracks] == [0] and state.tracks[0].dormant
    assert int(state.slot_ids[0]) == -1  # its slot is free while it is not reported
    _, again = _run([[_head(outside[0] + 0.05, outside[1], 1)]] * 2, state=state)
    assert [t[:, 0].tolist() for t in again] == [[0.0], [0.0]]
    # Elsewhere (inside, 1 m away): a new person, reported after min_hits as any.
    _, other = _run([[_head(0.3, 0.4, 1)]] * 2, state=state)
    assert [t[:, 0].tolist() for t in other] == [[], [1.0]]
    # Past lost_timeout: a new track.
    gone = int(np.ceil(CONFIG.lost_timeout / DT)) + 1 - lost
    state, _ = _run([[]] * gone, state=state)
    assert not state.tracks
