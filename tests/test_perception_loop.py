"""The rendered perception chain in the closed loop, and `barrierless perceive` on PNG frames."""

import csv
import pathlib
import subprocess
import sys

import cv2
import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump_typed

from barrierless.diagrams.simulate import simulate
from barrierless.scenario import default_camera, scenario_ssm
from barrierless.scenario_loading import load_scenario
from barrierless.systems.zones import Zone
from barrierless.verification.metrics import summarize


def test_operator_walking_into_red_stops_the_robot_through_the_camera():
    scenario = load_scenario(
        "one_operator", scenario_text="{perception: rendered, cameras: [], duration: 4.5}"
    )
    log = simulate(scenario=scenario)
    summary = summarize(log)
    # The camera chain saw the operator come in, and the robot stopped for red.
    assert summary["closest_zone_sequence"][:3] == ["green", "yellow", "red"]
    assert summary["stops"] >= 1
    in_red = log.closest[:, 1] == Zone.RED
    red_since = np.zeros(len(log.times))
    for k in range(1, len(log.times)):
        red_since[k] = red_since[k - 1] + log.scenario.rates.log_period if in_red[k] else 0.0
    settled = red_since > scenario.ssm.stop_time + scenario.rates.control_period
    assert settled.any()
    assert np.abs(log.arm_v[settled]).max() < 0.01
    # The estimate follows the true head within a few centimetres while standing in red.
    seen = log.seen_states[settled][:, 0]
    truth = log.operator_states[settled][:, 0]
    assert np.all(seen[:, 3] == 1.0)
    assert np.linalg.norm(seen[:, 0:2] - truth[:, 0:2], axis=1).max() < 0.05


def test_the_camera_follows_a_crouching_operator_down_and_keeps_the_robot_stopped():
    """crouching_operator through the one camera (which sees the table's -y edge where he
    crouches): from 3.3 s to 7.0 s his head top stays 0.75 m down, at 1.05 m."""
    scenario = load_scenario(
        "crouching_operator",
        scenario_text="{cameras: [], coverage: {allow_blind_regions: true}, duration: 7.5}",
    )
    log = simulate(scenario=scenario)
    truth, seen = log.operator_states[:, 0], log.seen_states[:, 0]
    down = truth[:, 2] < 1.80 - 0.7
    assert down.sum() * scenario.rates.log_period > 3.0
    # Seen in every sample while down, in red, the head's height followed down to within 8 cm.
    assert np.all(seen[down, 3] == 1.0)
    assert np.all(log.closest[down, 1] == Zone.RED)
    assert np.abs(seen[down, 2] - truth[down, 2]).max() < 0.08
    assert np.linalg.norm(seen[down, 0:2] - truth[down, 0:2], axis=1).max() < 0.05
    # The arm stands still beside him.
    settled = down & (log.times > log.times[down][0] + scenario.ssm.stop_time)
    assert np.abs(log.arm_v[settled]).max() < 0.01


# The walker of `recorded_frames`, in the world frame (= the robot base frame in x, y: the base
# stands at the world origin): from START at WALK_SPEED straight to END, then standing there.
START, END, WALK_SPEED = np.array([0.40, -1.90]), np.array([0.25, -0.68]), 1.0
NUM_KEPT = 12


def _true_head_xy(t: float) -> np.ndarray:
    """The walker's head centre at time t, worked out from the path (not from the simulator)."""
    length = np.linalg.norm(END - START)
    return START + min(WALK_SPEED * t, length) * (END - START) / length


@pytest.fixture(scope="module")
def recorded_frames(tmp_path_factory):
    from barrierless.verification.perception_eval import record_depth_frames

    # One operator walking in view; arrives at END at 1.23 s and stands there (red) until 1.3 s.
    # The last 12 frames (0.90-1.27 s) are a real sequence through yellow into red.
    scenario = load_scenario(
        "one_operator",
        scenario_text="{perception: rendered, cameras: [], duration: 1.3, operators: [{name: alice, "
        f"start_time: 0.0, path: [{{xy: {START.tolist()}, speed: {WALK_SPEED}}}, "
        f"{{xy: {END.tolist()}}}]}}]}}",
    )
    recording = record_depth_frames(scenario)
    folder = tmp_path_factory.mktemp("frames")
    frames = recording.depth_mm[-NUM_KEPT:]
    # Frame k of the recording was captured at k / fps (capture_offset 0).
    first = len(recording.depth_mm) - NUM_KEPT
    capture_times = [(first + k) / scenario.camera.fps for k in range(NUM_KEPT)]
    for k, depth in enumerate(frames):
        cv2.imwrite(str(folder / f"frame_{k:04d}.png"), depth)
    (folder / "frame_0012.png").write_bytes(b"not a png")
    cv2.imwrite(str(folder / "frame_0013.png"), (frames[0] // 20).astype(np.uint8))
    cv2.imwrite(str(folder / "frame_0014.png"), frames[0][:240, :320].copy())
    camera = default_camera()
    # The camera file gives the pose in the robot base frame (the base is 0.75 m above the floor).
    camera.X_PB.translation = camera.X_PB.translation - np.array([0.0, 0.0, 0.75])
    camera.X_PB.base_frame = "ur3::base_link"
    camera_file = folder / "camera.yaml"
    camera_file.write_text(yaml_dump_typed(camera))
    return folder, camera_file, capture_times


def test_perceive_command(recorded_frames, tmp_path):
    folder, camera_file, capture_times = recorded_frames
    num_frames = len(capture_times)
    out = tmp_path / "perceived"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "barrierless.apps",
            "perceive",
            "--frames",
            str(folder),
            "--camera",
            str(camera_file),
            "--out",
            str(out),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr
    assert f"{num_frames} of {num_frames + 3} frames processed, 3 skipped" in run.stdout
    assert "frame_0012.png): unreadable" in run.stderr
    assert "frame_0013.png): dtype uint8" in run.stderr
    assert "frame_0014.png): size 320x240" in run.stderr
    with open(out / "tracks.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["frame", "track_id", "x_m", "y_m", "height_m", "zone", "predicted"]
    # min_hits = 2: the walker is reported from the second frame on, as one track.
    assert [int(r["frame"]) for r in rows] == list(range(1, num_frames))
    assert len({r["track_id"] for r in rows}) == 1
    # Each reported head matches the walker's true head at its frame's capture time, in the
    # robot base frame: within 2 cm (observed <= 8 mm: the operator's pose is refreshed every
    # 8 ms, 8 mm at 1 m/s, plus the estimator's error); standing height 1.75 m within 2 cm.
    frames = np.array([int(r["frame"]) for r in rows])
    xy = np.array([[float(r["x_m"]), float(r["y_m"])] for r in rows])
    truth = np.array([_true_head_xy(capture_times[k]) for k in frames])
    error = np.linalg.norm(xy - truth, axis=1)
    assert error.max() < 0.02, dict(zip(frames.tolist(), error.round(4).tolist(), strict=True))
    assert all(abs(float(r["height_m"]) - 1.75) < 0.02 for r in rows)
    # The printed zone is the zone of the true head's distance from the base, worked out here
    # from the paper's boundaries (S_a = 799.43 mm, S_b = S_a + 750 mm), on every frame whose
    # true distance lies farther than the position tolerance from a boundary.
    S_a, S_b = 0.79943, 1.54943
    d_true = np.linalg.norm(truth, axis=1)
    clear = (np.abs(d_true - S_a) > 0.02) & (np.abs(d_true - S_b) > 0.02)
    expected = np.where(d_true <= S_a, "red", np.where(d_true <= S_b, "yellow", "green"))
    printed = np.array([r["zone"] for r in rows])
    assert printed[clear].tolist() == expected[clear].tolist()
    # The check covers both sides of S_a: yellow frames walking in, red frames at the table.
    assert {"yellow", "red"} <= set(expected[clear].tolist())
    # And on every row the printed zone is the zone of the printed position (x, y printed to
    # 0.1 mm: rows within 1 mm of a boundary are left out), so a misplaced base or boundary
    # shows on the frames near S_a too.
    d_printed = np.linalg.norm(xy, axis=1)
    sure = (np.abs(d_printed - S_a) > 1e-3) & (np.abs(d_printed - S_b) > 1e-3)
    of_printed = np.where(d_printed <= S_a, "red", np.where(d_printed <= S_b, "yellow", "green"))
    assert sure.sum() >= num_frames - 2
    assert printed[sure].tolist() == of_printed[sure].tolist()


def test_perceive_bad_camera_file(tmp_path):
    bad = tmp_path / "camera.yaml"
    bad.write_text("width: 640\nhieght: 480\n")
    (tmp_path / "frames").mkdir()
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "barrierless.apps",
            "perceive",
            "--frames",
            str(tmp_path / "frames"),
            "--camera",
            str(bad),
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 2 and "camera.yaml" in run.stderr and "Traceback" not in run.stderr


def test_perceive_continues_a_track_on_low_scores(recorded_frames, tmp_path, monkeypatch):
    """`perceive` with tracker.continue_score: the detector runs down to it and a reported track
    is fed by detections under the detector's threshold; without it the track coasts out."""
    import dataclasses

    from barrierless.apps import perceive
    from barrierless.scenario import TrackerConfig
    from barrierless.systems.head_detector import HeadDetectorModel

    folder, camera_file, capture_times = recorded_frames
    real = HeadDetectorModel.load("package://barrierless/head_detector.pt")
    asked = []

    class Fading(HeadDetectorModel):
        """The real detections, scored 0.9 for three frames and 0.35 after."""

        def __init__(self):  # no weights of its own
            pass

        def detect(self, depth, threshold):
            asked.append(threshold)
            found = real.detect(depth, 0.2)[:1].copy()
            found[:, 2] = 0.9 if len(asked) <= 3 else 0.35
            return found[found[:, 2] >= threshold]

    monkeypatch.setattr(HeadDetectorModel, "load", staticmethod(lambda *a, **k: Fading()))
    scenario = load_scenario("one_camera")
    rows = {}
    for name, continue_score in (("off", 0.0), ("on", 0.25)):
        asked.clear()
        config = dataclasses.replace(
            scenario.perception_config,
            tracker=TrackerConfig(max_age=3, continue_score=continue_score),
        )
        summary = perceive.perceive_folder(
            frames_dir=folder,
            camera_file=camera_file,
            out_dir=tmp_path / name,
            ssm=scenario_ssm(scenario),
            config=config,
            progress=False,
        )
        assert set(asked) == {0.25 if continue_score else 0.5}
        with open(summary["tracks_csv"]) as f:
            rows[name] = [(int(r["frame"]), r["predicted"]) for r in csv.DictReader(f)]
    n = len(capture_times)
    # Reported from the second frame; fed by detections to the end only with continuation.
    assert rows["on"] == [(k, "0") for k in range(1, n)]
    assert rows["off"] == [(1, "0"), (2, "0"), (3, "1"), (4, "1"), (5, "1")]


def test_an_interrupted_perceive_keeps_the_earlier_tracks_file(
    recorded_frames, tmp_path, monkeypatch
):
    """Ctrl-C in the middle of the frames: no tracks.csv part that looks whole, and the file of
    an earlier run in the same folder is left as it was."""
    from barrierless.apps import perceive

    folder, camera_file, _ = recorded_frames
    scenario = load_scenario("one_camera")
    kwargs = dict(
        frames_dir=folder,
        camera_file=camera_file,
        out_dir=tmp_path / "out",
        ssm=scenario_ssm(scenario),
        config=scenario.perception_config,
        progress=False,
    )
    summary = perceive.perceive_folder(**kwargs)
    before = pathlib.Path(summary["tracks_csv"]).read_bytes()
    assert before.count(b"\n") > 2
    real, calls = perceive.OfflineChain.process, []

    def interrupted(self, *args, **kw):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(self, *args, **kw)

    monkeypatch.setattr(perceive.OfflineChain, "process", interrupted)
    with pytest.raises(KeyboardInterrupt):
        perceive.perceive_folder(**kwargs)
    assert (tmp_path / "out" / "tracks.csv").read_bytes() == before
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["tracks.csv"]


def test_a_killed_runs_partial_file_is_never_taken_for_the_tracks(tmp_path):
    """A SIGKILL leaves tracks.csv.partial behind: a later run that reads no frame must not
    rename it into tracks.csv."""
    from barrierless.apps import perceive

    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "f0.png").write_bytes(b"not a png")
    camera_file = tmp_path / "camera.yaml"
    camera_file.write_text(yaml_dump_typed(default_camera()))
    out = tmp_path / "out"
    out.mkdir()
    (out / "tracks.csv.partial").write_text("frame,track_id\n0,7\n")
    scenario = load_scenario("one_camera")
    summary = perceive.perceive_folder(
        frames_dir=frames,
        camera_file=camera_file,
        out_dir=out,
        ssm=scenario_ssm(scenario),
        config=scenario.perception_config,
        progress=False,
    )
    assert summary["tracks_csv"] is None and not (out / "tracks.csv").exists()
