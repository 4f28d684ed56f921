"""Per-camera and fused perception metrics on hand-built frame-sets (pure functions), and one
short closed-loop evaluation of two rendered cameras."""

import numpy as np
import pytest
from test_fused_perception import TWO_CAMERAS  # the walker from the south camera into the north
from test_world_tracker import CELL  # the same two cameras, straight down, as footprints

from barrierless.scenario import WorldTrackerConfig
from barrierless.verification.fused_metrics import (
    FusedFrame,
    ZoneGeometry,
    camera_records,
    camera_tracks,
    fused_frame_from_json,
    fused_frame_to_json,
    fused_record,
    handover_metrics,
)
from barrierless.verification.perception_eval import evaluate_recordings
from barrierless.verification.zone_metrics import tracking_metrics, zone_pairs

DT = 1.0 / 30
GEOMETRY = ZoneGeometry(p_WBase_xy=np.zeros(2), S_a=0.8, S_b=1.55)


def _frame(t, people, seen, heads, tracks):
    """people: [(x, y)]; seen: per camera, per person, visible share; heads: rows [x, y,
    camera]; tracks: rows [id, x, y]."""
    n = len(people)
    return FusedFrame(
        time=t * DT,
        true_xy=np.array(people, dtype=float).reshape(n, 2),
        true_height=np.full(n, 1.75),
        true_uv=np.tile([320.0, 240.0], (len(seen), n, 1)),
        visible_fraction=np.array(seen, dtype=float).reshape(len(seen), n),
        radius_px=np.full((len(seen), n), 35.0),
        heads=np.array(
            [[x, y, 1.75, 1.0, c, 320.0, 240.0, 0.9, 1.0] for x, y, c in heads], dtype=float
        ).reshape(-1, 9),
        tracks=np.array(
            [[i, x, y, 1.75, 0.0, 0.0, 0.0, 0.0] for i, x, y in tracks], dtype=float
        ).reshape(-1, 8),
    )


def _walk_across(switch_at=None, frames=30):
    """One person walking along +y at x = 1.0 (yellow throughout), seen by camera 0 in frames 0-14, by both in 10-14 and by camera 1 from 15 on (hand-overs at
    10, join, and 15, leave); the fused track is id 0, or id 1 from ``switch_at``."""
    out = []
    for t in range(frames):
        p = (1.0, -0.6 + 0.04 * t)
        seen = [[1.0 if t < 15 else 0.0], [1.0 if t >= 10 else 0.0]]
        heads = [(*p, c) for c in (0, 1) if seen[c][0] > 0]
        track_id = 1 if switch_at is not None and t >= switch_at else 0
        out.append(_frame(t, [p], seen, heads, [(track_id, *p)]))
    return out


def test_the_fused_view_counts_a_head_in_view_of_any_camera_and_no_detections():
    frames = _walk_across()
    records = [fused_record(f, GEOMETRY) for f in frames]
    assert all(r.in_view.tolist() == [True] for r in records)
    assert all(len(r.detections) == 0 for r in records)
    # Distance 1.0-1.2 m from the base: yellow throughout, every pair right.
    assert {p for r in records for p in zone_pairs(r)} == {("yellow", "yellow")}
    # A frame where no camera sees the person gives no pair, and the track there is no ghost.
    hidden = _frame(0, [(1.0, 0.0)], [[0.0], [0.2]], [], [(0, 1.0, 0.0)])
    assert zone_pairs(fused_record(hidden, GEOMETRY)) == []


def test_each_camera_is_scored_on_the_heads_in_its_view_with_its_own_tracks():
    frames = _walk_across()
    # The walker starts at the edge of camera 0's view: min_hits as for any track (entry_min_hits
    # would report him at once: tests/test_world_tracker_entries.py).
    config = WorldTrackerConfig(entry_min_hits=2)
    first = camera_records(frames, 0, GEOMETRY, config=config, cell=CELL, period=DT)
    second = camera_records(frames, 1, GEOMETRY, config=config, cell=CELL, period=DT)
    assert sum(r.in_view.sum() for r in first) == 15
    assert sum(r.in_view.sum() for r in second) == 20
    # Camera 0's detections are its own heads' pixels (frames 0-14), none after.
    assert [len(r.detections) for r in first] == [1] * 15 + [0] * 15
    # Its own track is confirmed at its second frame (min_hits 2), coasts max_age frames after
    # its last head and is then deleted although it is inside the protective area (not held).
    counts = [len(r.track_ids) for r in first]
    assert counts[0] == 0 and counts[1:15] == [1] * 14
    assert counts[15 : 15 + config.max_age] == [1] * config.max_age
    assert counts[15 + config.max_age :] == [0] * (30 - 15 - config.max_age)
    # The coasting track follows a person out of camera 0's view: neither hit nor ghost.
    metrics = evaluate_recordings([first])
    assert metrics["pairs"] == 15 and metrics["confusion_matrix"]["rows_true_columns_predicted"][
        3
    ] == [0, 0, 0, 0]
    assert metrics["detector"]["recall"] == 1.0 and metrics["detector"]["precision"] == 1.0
    # One miss: the first frame, before the track is confirmed.
    assert metrics["zones"]["yellow"]["recall"] == pytest.approx(14 / 15)
    # The fused tracker would have held that track; the camera's own one is not held.
    with pytest.raises(ValueError, match="camera=2"):
        camera_tracks(frames, 2, config=config, cell=CELL, period=DT)


def test_a_camera_s_low_score_heads_feed_its_tracks_and_are_no_detections():
    # Camera 0 scores the walker 0.4 from frame 5 on: under the start score (0.5) those heads
    # are continuation-only, so they are not detections, but they keep his track matched.
    frames = _walk_across()
    for frame in frames[5:15]:
        frame.heads[frame.heads[:, 4] == 0, 7] = 0.4
    config = WorldTrackerConfig(continue_score=0.25)
    first = camera_records(
        frames, 0, GEOMETRY, config=config, cell=CELL, period=DT, start_score=0.5
    )
    assert [len(r.detections) for r in first] == [1] * 5 + [0] * 25
    tracks = camera_tracks(frames, 0, config=config, cell=CELL, period=DT, start_score=0.5)
    assert all(len(t) == 1 and t[0, 4] == 0.0 for t in tracks[1:15])  # matched, not predicted
    # Without continuation (start score 0) every head is a detection.
    plain = camera_records(frames, 0, GEOMETRY, config=config, cell=CELL, period=DT)
    assert [len(r.detections) for r in plain] == [1] * 15 + [0] * 15


def test_handover_counts_camera_set_changes_and_the_switches_near_them():
    steady = handover_metrics(_walk_across(), [fused_record(f, GEOMETRY) for f in _walk_across()])
    assert steady["handovers"] == 2 and steady["people_handed_over"] == 1
    assert steady["id_switches"] == 0 and steady["id_switches_at_handovers"] == 0

    at_handover = _walk_across(switch_at=13)
    result = handover_metrics(at_handover, [fused_record(f, GEOMETRY) for f in at_handover])
    assert result["id_switches"] == 1 and result["id_switches_at_handovers"] == 1
    assert result["switches"][0]["from"] == 0 and result["switches"][0]["to"] == 1

    # 30 frames after the last hand-over (15): outside a 10-frame window, inside a 20-frame one.
    late = _walk_across(switch_at=29 + 16, frames=60)
    records = [fused_record(f, GEOMETRY) for f in late]
    assert handover_metrics(late, records, window=10)["id_switches_at_handovers"] == 0
    assert handover_metrics(late, records, window=30)["id_switches_at_handovers"] == 1
    # The switch count agrees with motmetrics' (the reference), on every variant.
    for frames in (_walk_across(), at_handover, late):
        records = [fused_record(f, GEOMETRY) for f in frames]
        assert (
            handover_metrics(frames, records)["id_switches"]
            == tracking_metrics(records)["id_switches"]
        )


def test_fused_mota_and_idf1_on_a_ghost_and_a_switch():
    frames = _walk_across(switch_at=15)
    # A ghost for 3 frames far from anyone.
    for t in (20, 21, 22):
        frames[t].tracks = np.vstack([frames[t].tracks, [7, -1.0, -1.0, 1.75, 0, 0, 0, 0]])
    metrics = tracking_metrics([fused_record(f, GEOMETRY) for f in frames])
    # 30 objects: 3 false positives, 1 switch, no miss.
    assert metrics["mota"] == pytest.approx(1 - 4 / 30)
    assert metrics["id_switches"] == 1
    # IDF1: the best one-to-one identity match keeps 15 of 30 frames (id 1 from 15 on), the
    # ghost adds 3 unmatched hypotheses: 2 * 15 / (30 + 33).
    assert metrics["idf1"] == pytest.approx(2 * 15 / 63)


def test_a_fused_frame_survives_json():
    frame = _walk_across()[12]
    back = fused_frame_from_json(fused_frame_to_json(frame))
    for name in ("true_xy", "true_uv", "visible_fraction", "radius_px", "heads", "tracks"):
        np.testing.assert_array_equal(getattr(back, name), getattr(frame, name))
    assert back.time == frame.time
    with pytest.raises(ValueError):
        fused_frame_from_json({**fused_frame_to_json(frame), "heads": [[1.0, 2.0]]})


def test_closed_loop_evaluation_of_two_cameras_per_camera_and_fused():
    from barrierless.scenario_loading import load_scenario
    from barrierless.verification.fused_eval import (
        evaluate_fused_recordings,
        fused_markdown_table,
        record_fused_perception,
    )

    scenario = load_scenario(scenario_text=TWO_CAMERAS)
    frames = record_fused_perception(scenario)
    assert len(frames) == 90
    metrics = evaluate_fused_recordings([frames], scenario, [0])
    fused, south, north = metrics["fused"], metrics["cameras"]["south"], metrics["cameras"]["north"]
    # Every camera saw the walker in part of the run, the fused view in all of those frames.
    assert 0 < south["pairs"] < fused["pairs"] and 0 < north["pairs"] < fused["pairs"]
    assert fused["pairs"] <= south["pairs"] + north["pairs"]
    # He was handed over (the north camera joins, then the south one lets go) without a switch.
    handovers = metrics["handovers"]
    assert handovers["handovers"] >= 2 and handovers["id_switches_at_handovers"] == 0
    assert fused["tracking"]["id_switches"] == 0
    assert fused["tracking"]["mota"] >= 0.95 and fused["tracking"]["idf1"] >= 0.95
    assert fused["head_position_error_m"]["p95"] < 0.05
    # The fused detector entry pools the cameras' detections.
    pooled = south["detector"]["true_positives"] + north["detector"]["true_positives"]
    assert fused["detector"]["true_positives"] == pooled
    table = fused_markdown_table(metrics)
    views, allowance = table.split("Fused. With a position allowance")
    assert views.count("\n| ") == 3 and "| fused |" in views and "| north |" in views
    # The fused pairs with the 1, 2, 3 and 5 cm allowance follow the views.
    assert [line[:7] for line in allowance.splitlines() if line.startswith("| ")][1:] == [
        "| 1 cm ",
        "| 2 cm ",
        "| 3 cm ",
        "| 5 cm ",
    ]
    # With two recordings (the same one twice) the fused bounds with recordings as clusters
    # are given too; alike recordings leave them at the pooled ones.
    assert "recordings as clusters" not in table
    twice = evaluate_fused_recordings([frames, frames], scenario, [0, 1])
    assert "recordings as clusters" in fused_markdown_table(twice)
    clustered = twice["fused"]["zones_95_lower_bound_clustered"]
    pooled = twice["fused"]["zones_95_lower_bound"]
    for zone in ("green", "yellow", "red"):
        np.testing.assert_allclose(
            [clustered[zone]["precision"], clustered[zone]["recall"]],
            [pooled[zone]["precision"], pooled[zone]["recall"]],
        )
