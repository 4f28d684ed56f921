"""Perception metrics on hand-built frames."""

import numpy as np
import pytest

from barrierless.verification.zone_metrics import (
    FrameRecord,
    ZoneGeometry,
    clustered_lower_bound,
    confusion_matrix,
    detection_metrics,
    ghost_causes,
    ghost_line,
    lower_confidence_bound,
    per_zone_metrics,
    position_error_split,
    position_errors,
    record_from_json,
    record_to_json,
    tracking_metrics,
    tracking_metrics_many,
    zone_clustered_bounds,
    zone_confidence_bounds,
    zone_pairs,
)


def frame(
    true_xy, true_zone, in_view, track_xy, track_zone, track_ids=None, detections=None, t=0.0
):
    true_xy = np.asarray(true_xy, float).reshape(-1, 2)
    track_xy = np.asarray(track_xy, float).reshape(-1, 2)
    n, m = len(true_xy), len(track_xy)
    return FrameRecord(
        time=t,
        true_xy=true_xy,
        true_zone=list(true_zone),
        in_view=np.asarray(in_view, bool),
        true_uv=true_xy * 100.0,  # a fake projection: 1 cm = 1 px
        visible_fraction=np.where(np.asarray(in_view, bool), 1.0, 0.0),
        radius_px=np.full(n, 30.0),
        detections=np.zeros((0, 3)) if detections is None else np.asarray(detections, float),
        track_ids=np.arange(m) if track_ids is None else np.asarray(track_ids),
        track_xy=track_xy,
        track_zone=list(track_zone),
        track_predicted=np.zeros(m, bool),
    )


def test_pairs_count_hits_misses_ghosts_and_skip_out_of_view():
    r = frame(
        true_xy=[[0.0, -0.7], [0.0, -1.2], [0.0, -2.5]],
        true_zone=["red", "yellow", "green"],
        in_view=[True, True, False],
        track_xy=[[0.02, -0.72], [0.0, -2.45], [0.5, -1.9]],  # red hit, out-of-view follower, ghost
        track_zone=["red", "green", "green"],
    )
    assert sorted(zone_pairs(r)) == sorted([("red", "red"), ("yellow", "none"), ("none", "green")])


def test_ghosts_split_into_second_tracks_on_a_person_and_the_rest():
    geometry = ZoneGeometry(p_WBase_xy=np.zeros(2), S_a=0.8, S_b=1.55)
    r = frame(
        true_xy=[[1.2, 0.0], [0.0, -2.5]],  # one in view, one out of view
        true_zone=["yellow", "green"],
        in_view=[True, False],
        # His own track; a box held out toward the robot (0.25 m nearer); a hand behind him
        # (0.3 m farther); the out-of-view person's own track; a phantom 1.4 m from anyone.
        track_xy=[[1.21, 0.0], [0.95, 0.0], [1.5, 0.0], [0.0, -2.2], [2.2, 1.0]],
        track_zone=["yellow", "yellow", "yellow", "green", "green"],
    )
    # A second track on a person out of view, 0.4 m nearer the base than his head.
    r2 = frame(
        true_xy=[[0.0, -2.5]],
        true_zone=["green"],
        in_view=[False],
        track_xy=[[0.0, -2.45], [0.0, -2.1]],
        track_zone=["green", "green"],
    )
    empty = frame(
        true_xy=[], true_zone=[], in_view=[], track_xy=[[1.0, 1.0]], track_zone=["yellow"]
    )
    empty.track_predicted[:] = True  # it coasts
    g = ghost_causes([r, r2, empty], geometry)
    assert g == {
        "ghost_pairs": 3 + 1 + 1,  # r: box, hand, phantom; r2's second track; empty's
        "on_a_person": 2 + 1,
        "elsewhere": 1 + 1,
        "elsewhere_unseen": 1,  # empty's
        "on_a_person_nearer_the_robot": 1 + 1,  # the box; r2's
    }
    assert sum(1 for t, _ in zone_pairs(r) if t == "none") == 3  # the same ghosts as rule 4
    assert "nearer" not in ghost_line(ghost_causes([r], None))
    assert ghost_line(g).startswith("ghost pairs: 5, of them 3 on a person")
    assert ghost_line(g).endswith(
        "2 elsewhere (1 of them held or coasting, not seen in that frame)"
    )


def test_per_zone_metrics_one_vs_rest():
    pairs = [("green", "green")] * 8 + [("green", "none")] * 2 + [("yellow", "yellow")] * 5
    pairs += [("yellow", "red")] + [("red", "red")] * 4 + [("none", "red")]
    m = per_zone_metrics(confusion_matrix(pairs))
    assert m["green"]["recall"] == pytest.approx(0.8) and m["green"]["precision"] == 1.0
    assert m["red"]["precision"] == pytest.approx(4 / 6) and m["red"]["recall"] == 1.0
    assert m["yellow"]["recall"] == pytest.approx(5 / 6)
    assert m["red"]["accuracy"] == pytest.approx((4 + 15) / 21)
    assert m["green"]["f1"] == pytest.approx(2 * 0.8 / 1.8)


def test_detection_metrics_ignore_partly_visible_heads():
    r = frame(
        true_xy=[[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]],
        true_zone=["green"] * 3,
        in_view=[True, True, False],
        track_xy=np.zeros((0, 2)),
        track_zone=[],
        detections=[[101.0, 99.0, 0.9], [300.0, 302.0, 0.8], [500.0, 500.0, 0.7]],
    )
    r.visible_fraction = np.array([1.0, 1.0, 0.2])
    d = detection_metrics([r])
    # head 0 found, head 1 missed, head 2 partly visible (ignored), one detection at nothing.
    assert (d["true_positives"], d["false_negatives"], d["false_positives"]) == (1, 1, 1)


def test_position_errors_and_tracking():
    frames = []
    for k in range(10):
        x = 0.1 * k
        ids = [7, 8] if k < 5 else [8, 7]  # an identity swap half-way
        frames.append(
            frame(
                true_xy=[[x, -1.0], [x, -1.6]],
                true_zone=["yellow", "green"],
                in_view=[True, True],
                track_xy=[[x + 0.03, -1.0], [x, -1.56]],
                track_zone=["yellow", "green"],
                track_ids=ids,
                t=k / 30,
            )
        )
    errors = position_errors(frames)
    assert len(errors) == 20 and errors.max() == pytest.approx(0.04)
    t = tracking_metrics(frames)
    assert t["mota"] < 1.0 and t["id_switches"] == 2
    perfect = tracking_metrics(frames[:5])
    assert perfect["mota"] == pytest.approx(1.0) and perfect["idf1"] == pytest.approx(1.0)


def test_tracking_over_several_recordings_keeps_their_identities_apart():
    # Object 0 of each recording is a different person, followed by track 0 and track 5: pooled
    # as recordings, nobody switched; run as one recording, object 0 seems to change tracks.
    first = [
        frame([[0.1 * k, -1.0]], ["yellow"], [True], [[0.1 * k, -1.0]], ["yellow"], [0])
        for k in range(6)
    ]
    second = [
        frame([[0.1 * k, -1.8]], ["green"], [True], [[0.1 * k, -1.8]], ["green"], [5])
        for k in range(4)
    ]
    pooled = tracking_metrics_many([first, second])
    assert pooled["frames"] == 10 and pooled["id_switches"] == 0
    assert pooled["mota"] == pytest.approx(1.0) and pooled["idf1"] == pytest.approx(1.0)
    assert tracking_metrics(first + second)["id_switches"] == 1


def test_lower_confidence_bounds_are_clopper_pearson():
    # No failure in n trials: the bound solves p^n = 5 %, 99.0 % for n = 298 (the "rule of three").
    assert lower_confidence_bound(298, 298) == pytest.approx(0.05 ** (1 / 298), rel=1e-9)
    assert lower_confidence_bound(298, 298) == pytest.approx(0.99, abs=5e-4)
    assert lower_confidence_bound(0, 10) == 0.0
    assert np.isnan(lower_confidence_bound(0, 0))
    assert lower_confidence_bound(95, 100) < 0.95 < lower_confidence_bound(990, 1000) + 0.05
    pairs = [("red", "red")] * 298 + [("yellow", "yellow")] * 50 + [("yellow", "red")] * 2
    bounds = zone_confidence_bounds(confusion_matrix(pairs))
    assert bounds["red"]["recall"] == pytest.approx(0.99, abs=5e-4)
    assert bounds["red"]["precision"] == pytest.approx(lower_confidence_bound(298, 300))
    assert bounds["green"]["precision"] != bounds["green"]["precision"]  # nan: no green pairs


def test_clustered_bounds_reduce_to_the_pooled_one_without_spread_and_to_the_clusters_with_it():
    # Every cluster at the same rate: nothing says its trials are correlated.
    assert clustered_lower_bound([90, 180, 45], [100, 200, 50]) == pytest.approx(
        lower_confidence_bound(315, 350)
    )
    assert clustered_lower_bound([50, 70], [50, 70]) == pytest.approx(
        lower_confidence_bound(120, 120)
    )
    # Clusters wholly right or wholly wrong: 20 clusters of 1,000 trials are 20 trials.
    clustered = clustered_lower_bound([1000] * 19 + [0], [1000] * 20)
    assert clustered == pytest.approx(lower_confidence_bound(19, 20), abs=0.03)
    assert lower_confidence_bound(19000, 20000) - clustered > 0.15
    assert clustered_lower_bound([0, 0, 0], [10, 20, 5]) == 0.0
    # Fewer than two clusters with trials: no spread to estimate.
    assert np.isnan(clustered_lower_bound([5], [10]))
    assert np.isnan(clustered_lower_bound([5, 0], [10, 0]))
    with pytest.raises(ValueError, match="successes <= trials"):
        clustered_lower_bound([11, 3], [10, 5])


def test_clustered_bounds_hold_their_confidence_where_pooled_frames_do_not():
    """Recordings whose rates differ (beta-binomial clusters: a person's constant head offset
    makes a recording's frames alike): the pooled Clopper-Pearson bound lies above the true
    rate far more often than 5 %; the clustered bound close to its 5 %."""
    rng = np.random.default_rng(20261217)
    true_rate, correlation, runs = 0.99, 0.02, 300
    spread = (1 - correlation) / correlation
    covered_pooled = covered_clustered = 0
    for _ in range(runs):
        rates = rng.beta(true_rate * spread, (1 - true_rate) * spread, size=20)
        trials = rng.integers(300, 1500, size=20)
        successes = rng.binomial(trials, rates)
        covered_pooled += lower_confidence_bound(int(successes.sum()), int(trials.sum())) <= 0.99
        covered_clustered += clustered_lower_bound(successes, trials) <= 0.99
    # Measured: pooled 0.62, clustered 0.91 (Korn-Graubard undercovers a little with 20
    # clusters at a rate this close to 1; independent trials give both about 0.97).
    assert covered_pooled / runs < 0.75
    assert covered_clustered / runs > 0.82


def test_zone_clustered_bounds_take_each_matrix_as_a_cluster():
    good = confusion_matrix([("red", "red")] * 100 + [("yellow", "yellow")] * 100)
    bad = confusion_matrix(
        [("red", "red")] * 80 + [("red", "yellow")] * 20 + [("yellow", "yellow")] * 100
    )
    bounds = zone_clustered_bounds([good, bad, good, good])
    matrix = good * 3 + bad
    pooled = zone_confidence_bounds(matrix)
    assert bounds["red"]["recall"] < pooled["red"]["recall"]
    assert bounds["red"]["recall"] == pytest.approx(
        clustered_lower_bound([100, 80, 100, 100], [100, 100, 100, 100])
    )
    # Yellow's precision: 120 predicted in the bad recording (20 of them red).
    assert bounds["yellow"]["precision"] == pytest.approx(
        clustered_lower_bound([100] * 4, [100, 120, 100, 100])
    )
    assert bounds["green"]["recall"] != bounds["green"]["recall"]  # nan: no green pairs


def test_records_survive_a_json_round_trip():
    import json

    r = frame(
        true_xy=[[0.0, -0.7], [0.3, -1.2]],
        true_zone=["red", "yellow"],
        in_view=[True, False],
        track_xy=[[0.02, -0.72]],
        track_zone=["red"],
        track_ids=[4],
        detections=[[101.0, 99.0, 0.9]],
        t=0.5,
    )
    empty = frame(np.zeros((0, 2)), [], [], np.zeros((0, 2)), [], t=1.0)
    for record in (r, empty):
        back = record_from_json(json.loads(json.dumps(record_to_json(record))))
        assert back.time == record.time and back.true_zone == record.true_zone
        for name in ("true_xy", "in_view", "true_uv", "detections", "track_ids", "track_xy"):
            value = getattr(back, name)
            assert value.shape == getattr(record, name).shape
            np.testing.assert_array_equal(value, getattr(record, name))
        assert zone_pairs(back) == zone_pairs(record)
    with pytest.raises(KeyError):
        record_from_json({"time": 0.0})
    # Heights: kept when recorded; a recording made before they were reads them as None.
    r.true_height, r.track_height = np.array([1.62, 1.80]), np.array([1.64])
    data = json.loads(json.dumps(record_to_json(r)))
    back = record_from_json(data)
    np.testing.assert_array_equal(back.true_height, r.true_height)
    np.testing.assert_array_equal(back.track_height, r.track_height)
    del data["true_height"], data["track_height"]
    old = record_from_json(data)
    assert old.true_height is None and old.track_height is None


def test_the_head_error_splits_into_an_offset_per_person_and_its_spread():
    """Person 0 is seen 2 cm east of the truth every frame; person 1 alternates 1 mm north and
    south of it: offsets 2 cm and 0, spreads 0 and 1 mm."""
    frames = []
    for k in range(4):
        truth = [[1.0 + 0.1 * k, 0.0], [-1.0, 0.5]]
        dy = 0.001 if k % 2 else -0.001
        seen = [[1.02 + 0.1 * k, 0.0], [-1.0, 0.5 + dy]]
        frames.append(frame(truth, ["yellow"] * 2, [True, True], seen, ["yellow"] * 2))
    split = position_error_split([frames])
    assert split["people"] == 2
    assert split["offset_max"] == pytest.approx(0.02)
    assert split["offset_mean"] == pytest.approx(0.01)
    assert split["spread_mean"] == pytest.approx(0.0005)
    # Per recording: the same operator index in another recording is another person.
    assert position_error_split([frames, frames])["people"] == 4
    assert position_error_split([[]])["people"] == 0


GEOMETRY = ZoneGeometry(p_WBase_xy=np.array([0.0, 0.0]), S_a=0.8, S_b=1.55)


def _seen_at(true_d, seen_d, *, ghost=False, miss=False, geometry=GEOMETRY):
    """A frame of one person at distance true_d from the base (on -y), tracked at seen_d, its
    zones by ``geometry``; optionally a ghost track far from everyone, or no track."""
    true_xy, seen_xy = [0.0, -true_d], [0.0, -seen_d]
    tracks = [] if miss else [seen_xy]
    if ghost:
        tracks.append([3.0, 3.0])
    return frame(
        true_xy=[true_xy],
        true_zone=geometry.zones(np.array([true_xy])),
        in_view=[True],
        track_xy=np.array(tracks).reshape(-1, 2),
        track_zone=geometry.zones(np.array(tracks).reshape(-1, 2)),
    )


def test_allowance_forgives_a_neighbouring_zone_only_within_its_band():
    inside_red = _seen_at(0.792, 0.808)  # 0.8 cm inside S_a, seen 0.8 cm outside it
    assert zone_pairs(inside_red) == [("red", "yellow")]
    assert zone_pairs(inside_red, (GEOMETRY, 0.02)) == [("red", "red")]
    assert zone_pairs(inside_red, (GEOMETRY, 0.005)) == [("red", "yellow")]
    # Seen across S_b near it: the same; a yellow person 3 cm from S_a seen red: not forgiven.
    assert zone_pairs(_seen_at(1.556, 1.544), (GEOMETRY, 0.02)) == [("green", "green")]
    assert zone_pairs(_seen_at(0.83, 0.79), (GEOMETRY, 0.02)) == [("yellow", "red")]
    # An error larger than the band is not forgiven, however near the boundary the truth is.
    assert zone_pairs(_seen_at(0.795, 1.25), (GEOMETRY, 0.01)) == [("red", "yellow")]
    assert zone_pairs(_seen_at(0.79, 0.815), (GEOMETRY, 0.02)) == [("red", "yellow")]
    # Two zones apart is never a boundary confusion, whatever the band (a narrow yellow zone,
    # so that the track still matches the person).
    narrow = ZoneGeometry(p_WBase_xy=np.zeros(2), S_a=0.8, S_b=0.9)
    assert zone_pairs(_seen_at(0.79, 0.95, geometry=narrow), (narrow, 1.0)) == [("red", "green")]


def test_allowance_leaves_misses_and_ghosts_as_they_are():
    assert zone_pairs(_seen_at(0.79, 0.79, miss=True), (GEOMETRY, 0.05)) == [("red", "none")]
    pairs = zone_pairs(_seen_at(0.79, 0.81, ghost=True), (GEOMETRY, 0.05))
    assert sorted(pairs) == sorted([("red", "red"), ("none", "green")])


def test_evaluation_reports_the_allowance_tables_beside_the_strict_one():
    from barrierless.verification.perception_eval import evaluate_recordings, markdown_table

    recordings = [
        [_seen_at(0.796, 0.804), _seen_at(0.5, 0.5), _seen_at(1.2, 1.2)],
        [_seen_at(0.785, 0.801), _seen_at(1.556, 1.544), _seen_at(2.0, 2.0, ghost=True)],
    ]
    strict = evaluate_recordings(recordings)
    metrics = evaluate_recordings(recordings, geometry=GEOMETRY)
    assert "zones_with_allowance" not in strict
    assert metrics["zones"] == strict["zones"]  # the strict table is unchanged
    assert strict["zones"]["red"]["recall"] == pytest.approx(1 / 3)
    by_band = {entry["band_m"]: entry for entry in metrics["zones_with_allowance"]}
    assert set(by_band) == {0.01, 0.02, 0.03, 0.05}
    # 1 cm forgives the person 0.4 cm inside S_a seen 0.4 cm outside it; 2 cm also the one 1.5
    # cm inside S_a seen 1.6 cm farther out and the one 0.6 cm outside S_b seen 1.2 cm nearer.
    assert by_band[0.01]["zones"]["red"]["recall"] == pytest.approx(2 / 3)
    assert by_band[0.01]["zones"]["green"]["recall"] == pytest.approx(1 / 2)
    assert by_band[0.02]["zones"]["red"]["recall"] == 1.0
    assert by_band[0.02]["zones"]["green"]["recall"] == 1.0
    assert by_band[0.05]["zones"]["green"]["precision"] == pytest.approx(2 / 3)  # the ghost
    assert "zones_95_lower_bound_clustered" in by_band[0.02]
    table = markdown_table(metrics)
    assert "| 1 cm |" in table and "| 5 cm |" in table


def test_error_listing_gives_each_missed_run_and_ghost_track():
    from barrierless.verification.error_listing import error_listing, error_listing_markdown

    a, b = [1.2, 0.0], [0.0, -1.2]
    far = [[9.0, 9.0]]

    def f(in_view, tracks, ids=(), zones=None, predicted=()):
        r = frame(
            [a, b],
            ["yellow", "yellow"],
            in_view,
            tracks or np.zeros((0, 2)),
            zones or ["yellow"] * len(tracks),
            track_ids=list(ids) or None,
        )
        r.track_predicted[list(predicted)] = True
        return r

    frames = [
        f([True, False], []),  # a missed from the first frame on (an entry)
        f([True, True], [b], ids=[2]),  # a still missed; b seen
        f([True, True], [a], ids=[1]),  # a seen; b missed, though seen the frame before
        f([False, True], [b, [0.0, -0.9]], ids=[2, 9]),  # a ghost 0.3 m from b
        f([False, True], [b, [2.0, 2.0]], ids=[2, 9], zones=["yellow", "green"], predicted=[1]),
        f([True, True], [b] + far, ids=[2, 9], zones=["yellow", "green"]),  # a walks back in
    ]
    # A person followed 3, 1 and 3 cm off, seen green in the first and last (confusions).
    off = [
        frame([a], ["yellow"], [True], [[x, 0.0]], [zone])
        for x, zone in ((1.23, "green"), (1.21, "yellow"), (1.23, "green"))
    ]
    listing = error_listing([frames, off], [7, 8])
    runs = [
        (r["person"], r["first_frame"], r["last_frame"], r["frames"], r["entry"])
        for r in listing["missed_runs"]
    ]
    assert runs == [(0, 0, 1, 2, True), (1, 2, 2, 1, False), (0, 5, 5, 1, True)]
    assert listing["missed_runs"][1]["nearest_person_m"] == pytest.approx(np.hypot(1.2, 1.2))
    assert listing["missed_runs"][1]["zones"] == {"green": 0, "yellow": 1, "red": 0}
    (ghost,) = listing["ghost_tracks"]
    assert (ghost["seed"], ghost["track_id"], ghost["first_frame"], ghost["last_frame"]) == (
        7,
        9,
        3,
        5,
    )
    assert (ghost["frames"], ghost["on_a_person"], ghost["unseen"]) == (3, 1, 1)
    assert ghost["zones"] == {"green": 2, "yellow": 1, "red": 0}
    assert listing["summary"] == {
        "missed_pairs": 4,
        "missed_runs": 3,
        "missed_pairs_at_entry": 3,
        "missed_runs_at_entry": 2,
        "ghost_pairs": 3,
        "ghost_tracks": 1,
        "confused_pairs": 2,
        "confused_people": 1,
    }
    (confused,) = listing["confused_people"]
    assert (confused["seed"], confused["person"], confused["followed_frames"]) == (8, 0, 3)
    assert confused["kinds"] == {"yellow seen green": 2}
    assert confused["offset_m"] == pytest.approx(0.07 / 3)  # over every followed frame
    assert confused["largest_error_confused_m"] == pytest.approx(0.03)
    text = error_listing_markdown(listing)
    assert "| 7 | 1 | 2-2 | 0.00 | 1 | yellow 1 | no | 1.70 m |" in text
    assert "| 7 | 9 | 3-5 | 0.00 | 3 | green 2, yellow 1 | 1 | 1 |" in text
    assert "| 8 | 0 | 3 | 2 | yellow seen green 2 | 2.33 cm | 3.00 cm |" in text
    # The same ghosts and misses as the zone table counts.
    pairs = [p for r in frames for p in zone_pairs(r)]
    assert sum(t == "none" for t, _ in pairs) == 3 and sum(s == "none" for _, s in pairs) == 4


def test_postures_split_pairs_into_standing_moving_and_down():
    from barrierless.verification.posture_metrics import posture_line, posture_split

    # Person 0 stands at 1.80 m, goes down to 1.10 m over two frames, stays down (missed in
    # the second frame down), and person 1 stands throughout at 1.60 m; person 2 is out of
    # view (never counted).
    heights = [[1.80, 1.60, 1.7], [1.45, 1.60, 1.7], [1.10, 1.60, 1.7], [1.10, 1.60, 1.7]]
    records = []
    for k, h in enumerate(heights):
        tracks = [[0.01, -1.0], [1.0, -1.0]] if k != 3 else [[1.0, -1.0]]
        r = frame(
            true_xy=[[0.0, -1.0], [1.0, -1.0], [3.0, 3.0]],
            true_zone=["yellow", "yellow", "green"],
            in_view=[True, True, False],
            track_xy=tracks,
            track_zone=["yellow"] * len(tracks),
            t=k / 30,
        )
        r.true_height = np.array(h)
        r.track_height = np.array(h[: len(tracks)]) + 0.03 if k != 3 else np.array([1.63])
        records.append(r)
    split = posture_split([records])
    assert {k: (v["pairs"], v["found"]) for k, v in split.items()} == {
        "standing": (5, 5),  # person 0 in frame 0, person 1 in all four
        "moving": (2, 2),  # person 0 in frames 1 and 2 (his height changed)
        "down": (1, 0),  # person 0 in frame 3, missed
    }
    assert split["moving"]["horizontal_p95_m"] == pytest.approx(0.01)
    assert split["standing"]["height_error_mean_m"] == pytest.approx(0.03)
    assert "down 0 of 1 found (0.00 %)" in posture_line(split)
    # Without true heights, no split; nobody going down or up, no line.
    records[0].true_height = None
    assert posture_split([records]) is None
    assert posture_line(posture_split([records[1:2]])) == ""
