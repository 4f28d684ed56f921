"""SORT tracker: identities through a crossing and missed frames, deletion, min_hits, gating,
low-score continuation, and the Drake system against the pure-numpy core."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from barrierless.scenario import TrackerConfig
from barrierless.systems.tracker import (
    SortTracker,
    TrackerState,
    associate,
    continuation_thresholds,
    reported_tracks,
    sort_step,
)

PERIOD = 1.0 / 32.0
# 1.6 m/s at 1.7 m range with fx = 525 px: about 500 px/s, 16 px per 1/32 s frame.
SPEED_PX = 16.0


def _run(detections_per_frame, config, state=None):
    """Runs sort_step over the frames; returns the reported tracks of every frame."""
    state = TrackerState() if state is None else state
    reports = []
    for detections in detections_per_frame:
        state = sort_step(state, detections, PERIOD, config)
        reports.append(reported_tracks(state, config))
    return state, reports


def _crossing_truth(num_frames=32, lateral_offset=10.0):
    """Heads A (left to right) and B (right to left), 10 px apart across, meeting mid-image."""
    k = np.arange(num_frames)[:, None]
    a = np.hstack([64.0 + SPEED_PX * k, np.full_like(k, 240.0, dtype=float)])
    b = np.hstack([560.0 - SPEED_PX * k, np.full_like(k, 240.0 + lateral_offset, dtype=float)])
    return a, b


def _id_nearest(report, uv):
    d = np.linalg.norm(report[:, 1:3] - uv, axis=1)
    return int(report[np.argmin(d), 0])


def test_crossing_keeps_one_identity_per_head():
    config = TrackerConfig()
    rng = np.random.default_rng(7)
    a, b = _crossing_truth()
    frames = []
    for k in range(len(a)):
        detections = np.array([[*a[k], 0.9], [*b[k], 0.8]])
        detections[:, :2] += rng.normal(0.0, 1.0, size=(2, 2))
        frames.append(detections[rng.permutation(2)])  # the order carries no identity
    state, reports = _run(frames, config)

    ids_a, ids_b = set(), set()
    for k, report in enumerate(reports):
        if k + 1 < config.min_hits:
            assert len(report) == 0
            continue
        assert len(report) == 2 and not report[:, 5].any()
        ids_a.add(_id_nearest(report, a[k]))
        ids_b.add(_id_nearest(report, b[k]))
    assert len(ids_a) == 1 and len(ids_b) == 1 and ids_a != ids_b
    assert state.next_id == 2  # no track was ever re-created
    # The crossing is hard: matching the last positions (no velocity) would swap the heads at
    # the frame where they pass each other (15 -> 16).
    last = np.vstack([a[15], b[15]])
    following = np.vstack([a[16], b[16]])
    assert associate(last, following, config.gating_px) == [(0, 1), (1, 0)]
    # The velocity estimates are the walking speeds (+u for A, -u for B).
    final = {int(row[0]): row for row in reports[-1]}
    assert final[ids_a.pop()][3] == pytest.approx(SPEED_PX / PERIOD, rel=0.05)
    assert final[ids_b.pop()][3] == pytest.approx(-SPEED_PX / PERIOD, rel=0.05)


def test_track_coasts_through_five_missed_frames_and_keeps_its_id():
    config = TrackerConfig()
    a, _ = _crossing_truth(num_frames=20)
    frames = [np.array([[*a[k], 0.9]]) for k in range(20)]
    for k in range(8, 13):
        frames[k] = np.zeros((0, 3))
    state, reports = _run(frames, config)
    for k in range(8, 13):
        assert len(reports[k]) == 1
        assert reports[k][0, 0] == 0 and reports[k][0, 5] == 1.0  # coasting, still reported
        np.testing.assert_allclose(reports[k][0, 1:3], a[k], atol=3.0)  # on its prediction
    for k in range(13, 20):
        assert len(reports[k]) == 1 and reports[k][0, 0] == 0 and reports[k][0, 5] == 0.0
    assert state.next_id == 1


def test_matched_track_reports_its_detection_without_the_filters_lag():
    # A head walks at 1.6 m/s, stops dead, then walks back: the constant-velocity filter's
    # posterior overshoots the stop and lags the turn by pixels; the reported pixel of a matched
    # track is its detection, so it follows the head exactly. A coasting frame reports the
    # filter's prediction and is flagged.
    config = TrackerConfig()
    u = np.concatenate([64.0 + SPEED_PX * np.arange(16), np.full(6, 64.0 + SPEED_PX * 15)])
    u = np.concatenate([u, u[-1] - SPEED_PX * np.arange(1, 9)])
    frames = [np.array([[x, 240.0, 0.9]]) for x in u]
    frames[-1] = np.zeros((0, 3))  # the last frame misses the head
    state = TrackerState()
    lags = []
    for k, detections in enumerate(frames):
        state = sort_step(state, detections, PERIOD, config)
        report = reported_tracks(state, config)
        if k + 1 < config.min_hits:
            continue
        assert len(report) == 1
        (track,) = state.tracks
        if k + 1 < len(frames):
            assert report[0, 5] == 0.0
            np.testing.assert_allclose(report[0, 1:3], [u[k], 240.0], atol=1e-12)
            lags.append(abs(track.mean[0] - u[k]))
        else:
            assert report[0, 5] == 1.0
            np.testing.assert_allclose(report[0, 1:3], track.mean[:2], atol=1e-12)
    assert max(lags) > 3.0  # the filter alone would have been pixels off after the stop


def test_track_is_deleted_after_more_than_max_age_misses():
    config = TrackerConfig(max_age=3)
    frames = [np.array([[100.0, 100.0, 1.0]])] * 3 + [np.zeros((0, 3))] * 4
    state = TrackerState()
    for detections in frames[:6]:
        state = sort_step(state, detections, PERIOD, config)
    assert [t.time_since_update for t in state.tracks] == [3]  # max_age misses: still coasting
    state = sort_step(state, frames[6], PERIOD, config)
    assert state.tracks == []
    # A head that comes back afterwards is a new identity.
    state = sort_step(state, np.array([[100.0, 100.0, 1.0]]), PERIOD, config)
    assert [t.id for t in state.tracks] == [1]


def test_min_hits_delays_reporting():
    config = TrackerConfig(min_hits=3)
    frames = [np.array([[100.0 + SPEED_PX * k, 100.0, 1.0]]) for k in range(5)]
    _, reports = _run(frames, config)
    assert [len(r) for r in reports] == [0, 0, 1, 1, 1]
    # A single spurious detection is never reported.
    _, reports = _run([np.array([[50.0, 50.0, 1.0]]), np.zeros((0, 3))], TrackerConfig())
    assert [len(r) for r in reports] == [0, 0]


def _run_low(frames, config, start_score):
    state = TrackerState()
    reports = []
    for detections in frames:
        state = sort_step(state, detections, PERIOD, config, start_score=start_score)
        reports.append(reported_tracks(state, config))
    return state, reports


def test_low_scores_keep_a_reported_track_fed_past_max_age():
    config = TrackerConfig(max_age=3, min_hits=2, continue_score=0.25)
    walking = [np.array([[100.0 + SPEED_PX * k, 100.0, 0.8]]) for k in range(4)]
    # The person stops; the detector scores them 0.3-0.45 for twice max_age frames.
    standing = [np.array([[164.0, 100.0, 0.3 + 0.02 * (k % 8)]]) for k in range(8)]
    frames = walking + standing
    _, off = _run_low(frames, config, start_score=0.0)  # every detection a full one
    _, cut = _run(
        [f[f[:, 2] >= 0.5] if len(f) else f for f in frames], config
    )  # the detector's threshold alone
    _, on = _run_low(frames, config, start_score=0.5)
    assert [r[:, 0].tolist() for r in on] == [[]] + [[0.0]] * 11
    assert all(r[0, 5] == 0.0 for r in on[1:])  # fed by detections, not coasting
    np.testing.assert_array_equal(on[-1][0, 1:3], [164.0, 100.0])
    assert [len(r) for r in cut] == [0, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0]  # coasted out
    assert [r[:, 0].tolist() for r in off] == [r[:, 0].tolist() for r in on]


def test_low_scores_never_start_or_confirm_a_track():
    config = TrackerConfig(min_hits=2, continue_score=0.25)
    low = [np.array([[300.0, 200.0, 0.4]])] * 5
    state, reports = _run_low(low, config, start_score=0.5)
    assert state.tracks == [] and all(len(r) == 0 for r in reports)
    # A tentative track (one full hit) is not confirmed by low-score detections.
    frames = [np.array([[300.0, 200.0, 0.9]])] + low
    state, reports = _run_low(frames, config, start_score=0.5)
    assert all(len(r) == 0 for r in reports)
    assert [t.hits for t in state.tracks] == [1] and state.tracks[0].time_since_update == 5


def test_a_full_detection_is_matched_before_a_low_one():
    config = TrackerConfig(min_hits=1, continue_score=0.25)
    state, _ = _run_low([np.array([[100.0, 100.0, 0.9]])] * 3, config, start_score=0.5)
    # A low one nearer the track and a full one within the gate: the full one feeds it.
    frame = np.array([[101.0, 100.0, 0.3], [130.0, 100.0, 0.7]])
    state = sort_step(state, frame, PERIOD, config, start_score=0.5)
    assert [(t.id, t.score) for t in state.tracks] == [(0, 0.7)]
    # Two tracks, one full detection: the unmatched one takes the low one.
    state, _ = _run_low(
        [np.array([[100.0, 100.0, 0.9], [400.0, 100.0, 0.9]])] * 3, config, start_score=0.5
    )
    frame = np.array([[100.0, 100.0, 0.9], [402.0, 100.0, 0.3]])
    state = sort_step(state, frame, PERIOD, config, start_score=0.5)
    assert [(t.id, t.time_since_update, t.score) for t in state.tracks] == [
        (0, 0, 0.9),
        (1, 0, 0.3),
    ]


def test_continuation_thresholds():
    assert continuation_thresholds(0.5, TrackerConfig(continue_score=0.0)) == (0.5, 0.0)
    assert continuation_thresholds(0.5, TrackerConfig(continue_score=0.25)) == (0.25, 0.5)
    assert TrackerConfig().continue_score == 0.25  # on by default (README: measured)


def test_gating_prevents_far_match():
    config = TrackerConfig(gating_px=60.0)
    static = [np.array([[100.0, 100.0, 1.0]])] * 5
    state, _ = _run(static, config)
    near = sort_step(state, np.array([[100.0 + 55.0, 100.0, 1.0]]), PERIOD, config)
    assert [(t.id, t.time_since_update) for t in near.tracks] == [(0, 0)]
    far = sort_step(state, np.array([[100.0 + 65.0, 100.0, 1.0]]), PERIOD, config)
    assert [(t.id, t.time_since_update) for t in far.tracks] == [(0, 1), (1, 0)]


def test_sort_step_does_not_mutate_its_input():
    config = TrackerConfig()
    state, _ = _run([np.array([[100.0 + SPEED_PX * k, 100.0, 1.0]]) for k in range(3)], config)
    before = [(t.mean.copy(), t.covariance.copy(), t.hits) for t in state.tracks]
    sort_step(state, np.array([[150.0, 100.0, 1.0]]), PERIOD, config)
    for track, (mean, covariance, hits) in zip(state.tracks, before, strict=True):
        np.testing.assert_array_equal(track.mean, mean)
        np.testing.assert_array_equal(track.covariance, covariance)
        assert track.hits == hits


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="dt=0.0"):
        sort_step(TrackerState(), np.zeros((0, 3)), 0.0, TrackerConfig())
    with pytest.raises(ValueError, match=r"shape \(2, 2\)"):
        sort_step(TrackerState(), np.zeros((2, 2)), PERIOD, TrackerConfig())
    with pytest.raises(ValueError, match="min_hits=0"):
        SortTracker(config=TrackerConfig(min_hits=0), period=PERIOD)
    with pytest.raises(ValueError, match="period=-1"):
        SortTracker(config=TrackerConfig(), period=-1)
    with pytest.raises(ValueError, match="continue_score=1.5"):
        SortTracker(config=TrackerConfig(continue_score=1.5), period=PERIOD)
    with pytest.raises(ValueError, match="start_score=2"):
        SortTracker(config=TrackerConfig(), period=PERIOD, start_score=2)


def test_system_in_simulator_reproduces_sort_step_and_clones_are_independent():
    config = TrackerConfig()
    tracker = SortTracker(config=config, period=PERIOD)
    assert tracker.get_input_port(0).get_name() == "detections"
    assert tracker.get_output_port(0).get_name() == "tracks"
    a, b = _crossing_truth(num_frames=12)
    frames = [np.array([[*a[k], 0.9], [*b[k], 0.8]]) for k in range(12)]
    frames[5] = frames[5][:1]  # B missed once
    _, expected = _run(frames, config)

    simulator = Simulator(tracker)
    context = simulator.get_mutable_context()
    detections_port = tracker.GetInputPort("detections")
    tracks_port = tracker.GetOutputPort("tracks")
    clone = None
    for k, detections in enumerate(frames):
        detections_port.FixValue(context, detections)
        # The update at k * PERIOD reads frame k; sample the output between updates.
        simulator.AdvanceTo((k + 0.5) * PERIOD)
        np.testing.assert_array_equal(tracks_port.Eval(context), expected[k])
        if k == 6:
            clone = context.Clone()
            frozen = tracks_port.Eval(clone).copy()
            frozen_means = [t.mean.copy() for t in tracker.get_tracker_state(clone).tracks]
    assert tracks_port.Eval(context)[0, 1] > frozen[0, 1] + 4 * SPEED_PX  # the original moved on
    np.testing.assert_array_equal(tracks_port.Eval(clone), frozen)  # the clone did not
    cloned_means = [t.mean for t in tracker.get_tracker_state(clone).tracks]
    assert len(cloned_means) == len(frozen_means)
    for cloned, frozen_mean in zip(cloned_means, frozen_means, strict=True):
        np.testing.assert_array_equal(cloned, frozen_mean)
    # Advancing the clone from there gives what the original gave.
    clone_simulator = Simulator(tracker, clone)
    detections_port.FixValue(clone, frames[7])
    clone_simulator.AdvanceTo(7.5 * PERIOD)
    np.testing.assert_array_equal(tracks_port.Eval(clone), expected[7])
