"""`barrierless evaluate zones` end to end with the simulation replaced by hand-built records:
pooling several recordings, the report files, resuming from the kept recordings, refusing
training seeds and bad counts."""

import json

import numpy as np
import pytest

from barrierless.apps import cli
from barrierless.scenario_loading import load_scenario
from barrierless.verification import perception_eval
from barrierless.verification.zone_metrics import FrameRecord


def _records(scenario):
    """One operator per frame, in red for the first half of the frames, yellow after; the last
    frame's track is a false red (the estimate just inside S_a)."""
    frames = int(round(scenario.duration * scenario.camera.fps))
    records = []
    for k in range(frames):
        zone = "red" if k < frames // 2 else "yellow"
        seen = "red" if k == frames - 1 else zone
        xy = np.array([[0.0, -0.7 if zone == "red" else -1.2]])
        records.append(
            FrameRecord(
                time=k / scenario.camera.fps,
                true_xy=xy,
                true_zone=[zone],
                in_view=np.array([True]),
                true_uv=np.array([[320.0, 240.0]]),
                visible_fraction=np.array([1.0]),
                radius_px=np.array([30.0]),
                detections=np.array([[320.0, 240.0, 0.9]]),
                track_ids=np.array([0]),
                track_xy=xy + 0.001,
                track_zone=[seen],
                track_predicted=np.array([False]),
            )
        )
    return records


# The paper's experiment runs on the one-camera cell (the default cell has five cameras).
ONE_CAMERA = ("--scenario", "one_camera")


def zones_argv(*options: str) -> list[str]:
    """`evaluate zones` on the one-camera cell with these options."""
    return ["evaluate", "zones", *ONE_CAMERA, *options]


@pytest.fixture
def fake_recorder(monkeypatch):
    calls = []

    def record(scenario, *, progress=False, family="training"):
        calls.append(
            scenario.random_seed if family == "training" else (family, scenario.random_seed)
        )
        return _records(scenario)

    monkeypatch.setattr(perception_eval, "record_perception", record)
    return calls


def test_pooled_recordings_are_reported_and_resumed(tmp_path, fake_recorder, capsys):
    out = tmp_path / "zones"
    argv = zones_argv("--frames", "20", "--seed", "300", "--recordings", "3")
    assert cli.main([*argv, "--out", str(out), "--quiet"]) == 0
    assert fake_recorder == [300, 301, 302]
    zones = json.loads((out / "zone_metrics.json").read_text())
    assert set(zones) == {"green", "yellow", "red"}
    assert set(zones["red"]) == {"accuracy", "precision", "recall", "f1"}
    # 3 recordings x (10 red + 10 yellow pairs, one yellow seen as red).
    assert zones["red"]["precision"] == pytest.approx(30 / 33)
    assert zones["yellow"]["recall"] == pytest.approx(27 / 30)
    metrics = json.loads((out / "perception_metrics.json").read_text())
    assert metrics["recordings"] == 3 and metrics["pairs"] == 60
    assert [r["seed"] for r in metrics["per_recording"]] == [300, 301, 302]
    assert 0.0 < metrics["zones_95_lower_bound"]["red"]["precision"] < 30 / 33
    # The three fake recordings are alike: with them as clusters, the bound is the pooled one.
    clustered = metrics["zones_95_lower_bound_clustered"]["red"]["precision"]
    assert clustered == pytest.approx(metrics["zones_95_lower_bound"]["red"]["precision"])
    assert (out / "confusion_matrix.png").stat().st_size > 0
    table = (out / "zone_table.md").read_text()
    assert "95 % lower bound |" in table and "recordings as clusters" in table
    # Beside the strict table, the same pairs with a position allowance at the boundaries.
    bands = [entry["band_m"] for entry in metrics["zones_with_allowance"]]
    assert bands == [0.01, 0.02, 0.03, 0.05] and "| 2 cm |" in table
    for entry in metrics["zones_with_allowance"]:
        assert entry["zones"]["red"]["precision"] >= zones["red"]["precision"]
    assert sorted(p.name for p in (out / "recordings").iterdir()) == [
        "seed_300.json",
        "seed_301.json",
        "seed_302.json",
    ]
    # A rerun reads the kept recordings; one more recording simulates only the new seed.
    assert cli.main([*argv[:-1], "4", "--out", str(out), "--quiet"]) == 0
    assert fake_recorder == [300, 301, 302, 303]
    assert json.loads((out / "perception_metrics.json").read_text())["recordings"] == 4
    # Other detector weights (the same file name, other bytes) make every recording stale.
    import shutil

    from barrierless.models import resolve_weights_path

    weights = tmp_path / "copy.pt"
    shutil.copyfile(resolve_weights_path("package://barrierless/head_detector.pt"), weights)
    retrained = f"{{perception_config: {{detector: {{weights: '{weights}'}}}}}}"
    copy_argv = [*argv[:-1], "1", "--scenario_text", retrained, "--out", str(out), "--quiet"]
    assert cli.main(copy_argv) == 0
    assert fake_recorder == [300, 301, 302, 303, 300]  # the path differs: a new scenario
    assert cli.main(copy_argv) == 0
    assert fake_recorder == [300, 301, 302, 303, 300]  # same path, same bytes: kept
    weights.write_bytes(weights.read_bytes() + b"\0")
    assert cli.main(copy_argv) == 0
    assert fake_recorder == [300, 301, 302, 303, 300, 300]  # same path, other bytes
    del fake_recorder[4:]
    # A kept recording of other settings (here: frames) or an unreadable one is recomputed.
    (out / "recordings" / "seed_301.json").write_text("{not json")
    argv = zones_argv("--frames", "10", "--seed", "300", "--recordings", "2")
    assert cli.main([*argv, "--out", str(out), "--quiet"]) == 0
    assert fake_recorder[4:] == [300, 301]
    assert "2 recording(s) (seeds 300..301, training family)" in capsys.readouterr().out


def test_heldout_family_is_recorded_apart(tmp_path, fake_recorder, capsys):
    out = tmp_path / "zones"
    argv = zones_argv("--frames", "20", "--seed", "300", "--out", str(out), "--quiet")
    assert cli.main([*argv, "--family", "heldout"]) == 0
    assert fake_recorder == [("heldout", 300)]
    assert (out / "recordings" / "heldout_seed_300.json").is_file()
    assert json.loads((out / "perception_metrics.json").read_text())["family"] == "heldout"
    assert "heldout family" in capsys.readouterr().out
    # The training family's recording of the same seed is another file, simulated anew.
    assert cli.main(argv) == 0
    assert fake_recorder == [("heldout", 300), 300]
    assert cli.main([*argv, "--family", "heldout"]) == 0
    assert fake_recorder == [("heldout", 300), 300]
    # The held-out bodies through the held-out errors: a third file.
    assert cli.main([*argv, "--family", "heldout_noise"]) == 0
    assert fake_recorder == [("heldout", 300), 300, ("heldout_noise", 300)]
    assert (out / "recordings" / "heldout_noise_seed_300.json").is_file()
    with pytest.raises(SystemExit):
        cli.main([*argv, "--family", "other"])


def test_training_seeds_and_bad_counts_are_refused(tmp_path, fake_recorder, capsys):
    out = str(tmp_path / "zones")
    # The shipped detector was trained on data seeds 1 and 2: seeds 0..2 include them.
    assert cli.main(zones_argv("--seed", "0", "--recordings", "3", "--out", out)) == 2
    assert "seed" in capsys.readouterr().err
    assert cli.main(["evaluate", "zones", "--recordings", "0", "--out", out]) == 2
    assert "recordings" in capsys.readouterr().err
    assert cli.main(["evaluate", "zones", "--frames", "0", "--out", out]) == 2
    assert "frames" in capsys.readouterr().err
    assert fake_recorder == []


def test_a_cell_with_several_cameras_is_evaluated_per_camera_and_fused(
    tmp_path, monkeypatch, capsys
):
    from barrierless.verification import fused_eval
    from barrierless.verification.fused_metrics import FusedFrame

    calls = []

    def record(scenario, *, progress=False, family="training"):
        # One person in yellow, seen by camera 0 in the first half, by camera 1 in the second;
        # one fused track (id 0), one head per frame of the camera that sees him.
        calls.append(scenario.random_seed)
        cameras = len(scenario.cameras)
        frames = int(round(scenario.duration * 30))
        out = []
        for k in range(frames):
            c = 0 if k < frames // 2 else 1
            visible = np.zeros((cameras, 1))
            visible[c] = 1.0
            out.append(
                FusedFrame(
                    time=k / 30,
                    true_xy=np.array([[1.0, -0.5]]),
                    true_height=np.array([1.75]),
                    true_uv=np.tile([320.0, 240.0], (cameras, 1, 1)),
                    visible_fraction=visible,
                    radius_px=np.full((cameras, 1), 35.0),
                    heads=np.array([[1.0, -0.5, 1.75, 1.0, c, 320.0, 240.0, 0.9, 1.0]]),
                    tracks=np.array([[0, 1.0, -0.5, 1.75, 0, 0, 0, 0]], dtype=float),
                )
            )
        return out

    monkeypatch.setattr(fused_eval, "record_fused_perception", record)
    out = tmp_path / "fused"
    argv = ["evaluate", "zones", "--scenario", "covered_cell", "--frames", "20", "--seed", "300"]
    argv += ["--recordings", "2", "--out", str(out), "--quiet"]
    assert cli.main(argv) == 0
    assert calls == [300, 301]
    metrics = json.loads((out / "fused_metrics.json").read_text())
    assert set(metrics["cameras"]) == {"east", "north_east", "north_west", "west", "south"}
    assert metrics["fused"]["pairs"] == 40 and metrics["cameras"]["east"]["pairs"] == 20
    assert metrics["cameras"]["south"]["pairs"] == 0
    assert len(metrics["fused"]["zones_with_allowance"]) == 4
    # Camera 0 lets go and camera 1 takes over in each recording, one identity throughout.
    assert metrics["handovers"]["handovers"] == 2
    assert metrics["handovers"]["id_switches_at_handovers"] == 0
    table = (out / "fused_table.md").read_text()
    views = table.split("Fused. With a position allowance")[0]
    assert views.count("\n| ") == 6 and "| fused | 40 |" in table and "| 2 cm |" in table
    assert (out / "zone_table.md").exists() and (out / "confusion_matrix.png").exists()
    assert "| fused | 40 |" in capsys.readouterr().out
    # Resumed from the kept recordings: nothing is simulated again.
    assert cli.main(argv) == 0 and calls == [300, 301]


def test_crossing_walks_cross_the_floor_and_keep_the_bodies_apart():
    from barrierless.verification.covered_walks import make_covered_evaluation_scenario
    from barrierless.verification.evaluation_scenarios import MIN_OPERATOR_GAP_M, walk_positions

    base = load_scenario("covered_cell")
    times = np.arange(0.0, 20.0, 0.05)
    for walks in ("halves", "crossing"):
        sides = []
        for seed in (460, 461, 462):
            scenario = make_covered_evaluation_scenario(
                seed=seed, frames=600, base=base, walks=walks
            )
            xy = [walk_positions(o, times) for o in scenario.operators]
            for i in range(len(xy)):
                sides.append({float(np.sign(p.xy[0])) for p in scenario.operators[i].path[1:-1]})
                for j in range(i):
                    gap = np.min(np.linalg.norm(xy[i] - xy[j], axis=1))
                    radii = scenario.operators[i].body_radius + scenario.operators[j].body_radius
                    assert gap >= radii + MIN_OPERATOR_GAP_M - 1e-9
        both = sum(len(s) == 2 for s in sides)
        # On halves every target of a walk lies on its own side (the exit round the table's end
        # stays on it); crossing walks visit both.
        assert both == 0 if walks == "halves" else both >= len(sides) - 1, (walks, sides)


def test_together_walks_keep_a_pair_close_and_apart_all_the_way():
    from barrierless.verification.covered_walks import (
        _PAIR_WALKING_GAP_M,
        TOGETHER_GAP_M,
        _clear_of_table,
        make_covered_evaluation_scenario,
    )
    from barrierless.verification.evaluation_scenarios import MIN_OPERATOR_GAP_M, walk_positions

    def arrivals(op):
        t, out = op.start_time, []
        for a, b in zip(op.path[:-1], op.path[1:], strict=True):
            t += a.pause + np.hypot(*np.subtract(b.xy, a.xy)) / a.speed
            out.append(t)
        return np.array(out)

    base = load_scenario("covered_cell")
    counts, directions, heights = [], [], []
    for seed in (460, 461, 462, 463):
        scenario = make_covered_evaluation_scenario(
            seed=seed, frames=600, base=base, walks="together"
        )
        ops = scenario.operators
        counts.append(len(ops))
        lead, own = ops[0], ops[1]
        # At every waypoint of the first the second stands the same drawn gap away, and both
        # get there at the same time (so they pause and walk on together).
        offsets = np.array([q.xy for q in own.path]) - np.array([p.xy for p in lead.path])
        gaps = np.hypot(*offsets.T) - lead.body_radius - own.body_radius
        assert np.ptp(gaps) < 1e-9 and TOGETHER_GAP_M[0] <= gaps[0] <= TOGETHER_GAP_M[1]
        assert [p.pause for p in own.path] == [p.pause for p in lead.path]
        assert arrivals(own) == pytest.approx(arrivals(lead), abs=1e-9)
        assert max(p.speed for p in own.path[:-1]) <= 2.0
        times = np.arange(0.0, scenario.duration, 0.05)
        xy = [walk_positions(o, times) for o in ops]
        apart = np.linalg.norm(xy[1] - xy[0], axis=1) - lead.body_radius - own.body_radius
        assert apart.min() >= MIN_OPERATOR_GAP_M - 1e-9 and apart.max() <= _PAIR_WALKING_GAP_M
        # Clear of the table wherever the first is (checked at points 5 cm apart: between two
        # a straight walk can cut the square's corner by a centimetre or two).
        clear = _clear_of_table(xy[0], lead.body_radius)
        assert _clear_of_table(xy[1][clear], own.body_radius - 0.02).all()
        directions.append(np.arctan2(offsets[1, 1], offsets[1, 0]))
        heights.append(abs(lead.height - own.height))
        for j in range(2, len(ops)):  # a third walks alone, clear of both
            for i in range(2):
                radii = ops[i].body_radius + ops[j].body_radius
                assert np.min(np.linalg.norm(xy[j] - xy[i], axis=1)) >= radii + MIN_OPERATOR_GAP_M
    assert min(counts) >= 2
    # Drawn, not fixed: the pairs stand in several directions and heights apart.
    assert np.ptp(directions) > 0.5 and max(heights) > 0.05


def test_crouching_walks_crouch_in_view_at_some_targets_and_walk_as_crossing_walks():
    from barrierless.diagrams.fused_perception import cell_geometry
    from barrierless.diagrams.safety_controller import robot_model
    from barrierless.diagrams.station import operator_paths
    from barrierless.verification.covered_walks import (
        CROUCH_PAUSE_S,
        CROUCH_TOP_M,
        _seen,
        make_covered_evaluation_scenario,
    )

    base = load_scenario("covered_cell")
    cell = cell_geometry(base, robot_model(base))
    crouches, targets = [], 0
    for seed in (460, 461, 462):
        scenario = make_covered_evaluation_scenario(
            seed=seed, frames=600, base=base, walks="crouching"
        )
        for op, path in zip(scenario.operators, operator_paths(scenario.operators), strict=True):
            targets += len(op.path) - 2
            for p in op.path:
                if p.crouch is None:
                    assert p.pause <= 1.0
                    continue
                top = op.height - p.crouch
                assert CROUCH_TOP_M[0] <= top <= CROUCH_TOP_M[1]
                assert CROUCH_PAUSE_S[0] <= p.pause <= CROUCH_PAUSE_S[1]
                assert _seen(cell, np.array([p.xy]), top)[0]  # some camera sees his head
                crouches.append(top)
            # The operator states follow: his head goes down to each crouch and back up.
            times = np.arange(0.0, scenario.duration, 0.05)
            heights = op.height - np.array([path.drop(t) for t in times])
            assert heights.max() == op.height
            if any(p.crouch for p in op.path):
                assert heights.min() == pytest.approx(
                    min(op.height - (p.crouch or 0) for p in op.path)
                )
    # Drawn at about 2 targets in 5 (not every one, not none), to several depths.
    assert 0.2 < len(crouches) / targets < 0.6 and np.ptp(crouches) > 0.1


def test_crossing_walks_need_a_cell_with_several_cameras(tmp_path, capsys):
    out = str(tmp_path / "zones")
    assert cli.main(zones_argv("--walks", "crossing", "--out", out)) == 2
    assert "walks='crossing'" in capsys.readouterr().err


def test_a_seed_whose_first_draw_is_blocked_is_drawn_again_whole():
    """Seed 509's third operator found no clear way in past the first one's walk back (the
    draw raised, a traceback from evaluate zones); now the whole set is drawn again and its
    bodies keep their gap. (A seed placed at the first pass draws exactly as before: the
    recordings kept for seeds 400-419 matched their scenarios after the change.)"""
    from barrierless.scenario import Operator, PathPoint
    from barrierless.verification.evaluation_scenarios import (
        MIN_OPERATOR_GAP_M,
        make_evaluation_scenario,
        place_operators,
        walk_positions,
    )

    scenario = make_evaluation_scenario(seed=509, frames=900)
    times = np.arange(0.0, scenario.duration, 0.05)
    xy = [walk_positions(o, times) for o in scenario.operators]
    assert len(xy) == 3
    for i in range(3):
        for j in range(i):
            gap = np.min(np.linalg.norm(xy[i] - xy[j], axis=1))
            radii = scenario.operators[i].body_radius + scenario.operators[j].body_radius
            assert gap >= radii + MIN_OPERATOR_GAP_M - 1e-9

    # Scripted draws: the second operator stands on the first twice (its two attempts), so the
    # pass fails; the second pass places both apart.
    script = iter([0.0, 0.1, 0.1, 0.0, 2.0])
    calls = []

    def draw(name, half, park, window):
        calls.append(name)
        return Operator(name=name, body_radius=0.2, path=[PathPoint(xy=[next(script), 0.0])])

    duties = [("left", (0, 0), (0, 1)), ("right", (0, 0), (0, 1))]
    placed = place_operators(duties, duration=1.0, attempts=2, seed=0, draw=draw)
    assert calls == ["op0", "op1", "op1", "op0", "op1"]
    assert [o.path[0].xy[0] for o in placed] == [0.0, 2.0]

    def blocked(name, half, park, window):
        return Operator(name=name, body_radius=0.2, path=[PathPoint(xy=[0.0, 0.0])])

    with pytest.raises(RuntimeError, match="seed 7: could not place 2 operators"):
        place_operators(duties, duration=1.0, attempts=2, seed=7, restarts=1, draw=blocked)


def test_a_seed_that_cannot_be_drawn_is_refused_by_name(tmp_path, monkeypatch, capsys):
    from barrierless.verification import evaluation_scenarios

    def undrawable(*, seed, frames, base=None):
        raise RuntimeError(f"seed {seed}: could not place 3 operators clear of one another")

    monkeypatch.setattr(evaluation_scenarios, "make_evaluation_scenario", undrawable)
    out = tmp_path / "zones"
    assert cli.main(zones_argv("--seed", "509", "--out", str(out), "--quiet")) == 2
    err = capsys.readouterr().err
    assert "command line: seed=509: its recording cannot be drawn" in err
    assert not out.exists()
