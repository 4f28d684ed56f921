"""The rendered perception chain in the closed loop, and `barrierless perceive` on PNG frames."""

import csv
import subprocess
import sys

import cv2
import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump_typed

from barrierless.diagrams.simulate import simulate
from barrierless.scenario import default_camera
from barrierless.scenario_loading import load_scenario
from barrierless.systems.zones import Zone
from barrierless.verification.metrics import summarize


def test_operator_walking_into_red_stops_the_robot_through_the_camera():
    scenario = load_scenario("one_operator", scenario_text="{perception: rendered, duration: 4.5}")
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


@pytest.fixture(scope="module")
def recorded_frames(tmp_path_factory):
    from barrierless.verification.perception_eval import record_depth_frames

    # One operator walking in view (arrives at 1.23 s): the last 12 frames are a real sequence.
    scenario = load_scenario(
        "one_operator",
        scenario_text="{perception: rendered, duration: 1.2, operators: [{name: alice, "
        "start_time: 0.0, path: [{xy: [0.40, -1.90], speed: 1.0}, {xy: [0.25, -0.68]}]}]}",
    )
    recording = record_depth_frames(scenario)
    folder = tmp_path_factory.mktemp("frames")
    frames = recording.depth_mm[-12:]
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
    return folder, camera_file, len(frames)


def test_perceive_command(recorded_frames, tmp_path):
    folder, camera_file, num_frames = recorded_frames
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
    # Positions in the robot base frame: walking toward the base from -y at x 0.25-0.40 m;
    # standing heights (a 1.75 m person).
    xs, ys = np.array([float(r["x_m"]) for r in rows]), np.array([float(r["y_m"]) for r in rows])
    assert np.all((0.2 < xs) & (xs < 0.45)) and np.all((-1.95 < ys) & (ys < -0.6))
    assert np.all(np.diff(ys) > 0)
    assert all(abs(float(r["height_m"]) - 1.75) < 0.06 for r in rows)
    assert {r["zone"] for r in rows} <= {"red", "yellow", "green"}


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
