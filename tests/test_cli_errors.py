"""Bad command-line input ends in one line naming the option (or file, field) and the value, exit
status 2, before any work is done: output paths, seeds, detector weights, camera and joints files,
search settings. (Scenario fields: tests/test_scenario.py; run folders: tests/test_verify_engine.py.)"""

import os

import numpy as np
import pytest

from barrierless.apps import cli

VERIFY = [
    "verify",
    "--scenario",
    "one_operator",
    "--perception",
    "ground_truth",
    "--arm",
    "kinematic",
    "--duration",
    "0.5",
    "--trials",
    "1",
    "--quiet",
]


def _error(capsys, argv: list[str]) -> str:
    """The one-line error of a refused command (exit status 2)."""
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("barrierless: error: ") and "\n" not in err, err
    return err


@pytest.fixture
def a_file(tmp_path):
    path = tmp_path / "a_file"
    path.write_text("not a folder\n")
    return path


def test_output_paths_are_checked_before_the_work(tmp_path, a_file, capsys):
    simulate = ["simulate", "--scenario", "one_operator", "--duration", "0.5", "--no-replay"]
    err = _error(capsys, [*simulate, "--quiet", "--out", str(a_file)])
    assert "--out=" in err and "is a file, not a folder" in err
    err = _error(capsys, [*simulate, "--quiet", "--out", str(a_file / "below")])
    assert "cannot be created" in err
    # A verification run refused for its folder leaves nothing behind.
    assert "is a file" in _error(capsys, [*VERIFY, "--out", str(a_file)])
    for argv in (
        ["architecture", "--out", str(a_file)],
        ["coverage", "--out", str(a_file)],
        ["evaluate", "zones", "--frames", "5", "--out", str(a_file)],
    ):
        assert "is a file, not a folder" in _error(capsys, argv)
    # train-detector: a weights file that is a folder, a report folder that is a file, a weights
    # file whose folder cannot be made: refused before training, not after.
    train = ["train-detector", "--frames", "2", "--val-frames", "2", "--epochs", "1", "--quiet"]
    assert "is a folder, not a file" in _error(capsys, [*train, "--out", str(tmp_path)])
    err = _error(capsys, [*train, "--out", str(tmp_path / "w.pt"), "--report", str(a_file)])
    assert "--report=" in err and "is a file" in err
    err = _error(capsys, [*train, "--out", str(a_file / "w.pt")])
    assert "its folder" in err and "is a file" in err
    assert not (tmp_path / "w.pt").exists()


def test_negative_seeds_are_refused_and_leave_no_run_behind(tmp_path, capsys):
    out = tmp_path / "run"
    assert "--seed=-1: must be an integer in [0, 2^53]" in _error(
        capsys, [*VERIFY, "--seed", "-1", "--out", str(out)]
    )
    assert not (out / "run.json").exists()
    for argv in (
        ["falsify", "--scenario", "worst_case_approach", "--out", str(out), "--seed", "-2"],
        ["size-zones", "--scenario", "worst_case_approach", "--out", str(out), "--seed", "-2"],
        ["evaluate", "zones", "--frames", "5", "--seed", "-2", "--out", str(out)],
        ["train-detector", "--seed", "-2", "--out", str(tmp_path / "w.pt"), "--frames", "2"],
        ["validate-detector", "--seed", "-2"],
    ):
        assert "--seed=-2" in _error(capsys, argv), argv


def test_detector_weights_are_checked_in_every_command_that_runs_the_cnn(tmp_path, capsys):
    missing = tmp_path / "nosuch.pt"
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(np.random.default_rng(0).bytes(100))
    for weights, problem in ((missing, "no such file"), (garbage, "could not be read")):
        text = f"{{perception_config: {{detector: {{weights: '{weights}'}}}}}}"
        out = tmp_path / "run"
        rendered = "{perception: rendered, " + text[1:]
        for argv in (
            ["simulate", "--scenario", "one_operator", "--out", str(out), "--scenario_text", rendered],
            [*VERIFY[:4], "rendered", *VERIFY[5:], "--out", str(out), "--scenario_text", text],
            ["evaluate", "timing", "--perception", "rendered", "--out", str(out),
             "--scenario_text", text],
        ):  # fmt: skip
            err = _error(capsys, argv)
            assert "perception_config.detector.weights" in err and problem in err, err
        assert not (out / "run.json").exists()
        err = _error(capsys, ["validate-detector", "--weights", str(weights)])
        assert "weights=" in err and problem in err
    assert "threads=0" in _error(capsys, ["validate-detector", "--threads", "0"])


def test_weights_that_are_no_torch_file_or_a_url_are_named_for_what_they_are(tmp_path, capsys):
    text_file = tmp_path / "notes.pt"
    text_file.write_text("hello\n")
    simulate = ["simulate", "--scenario", "one_operator", "--out", str(tmp_path / "run")]
    cases = (
        (str(text_file), "not a torch file (torch.save writes a zip archive; this file begins"),
        (f"file://{text_file}", "not a torch file"),
        (f"file://{tmp_path / 'nosuch.pt'}", f"no such file ({tmp_path / 'nosuch.pt'})"),
        ("file://relative/w.pt", "a file URL needs an absolute path"),
        ("https://example.com/w.pt", "nothing is downloaded"),
    )
    for weights, problem in cases:
        text = (
            f"{{perception: rendered, perception_config: {{detector: {{weights: '{weights}'}}}}}}"
        )
        err = _error(capsys, [*simulate, "--scenario_text", text])
        assert "perception_config.detector.weights" in err and problem in err, err
    err = _error(capsys, ["validate-detector", "--weights", str(text_file)])
    assert "not a torch file" in err, err


def test_a_folder_given_as_the_scenario_is_called_a_folder(tmp_path, capsys):
    err = _error(capsys, ["simulate", "--scenario", str(tmp_path), "--out", str(tmp_path / "r")])
    assert "is a folder, not a scenario file" in err, err


def test_search_settings_are_checked_before_the_cell_is_built(tmp_path, capsys):
    out = str(tmp_path / "out")
    falsify = ["falsify", "--scenario", "worst_case_approach", "--out", out]
    err = _error(capsys, [*falsify, "--population", "2", "--elite", "5"])
    assert "elite=5: must be <= --population (2)" in err
    size = ["size-zones", "--scenario", "worst_case_approach", "--out", out]
    assert "--high=inf" in _error(capsys, [*size, "--high", "inf"])
    assert "--grid=0.0" in _error(capsys, ["coverage", "--grid", "0", "--out", out])
    assert "--heights" in _error(capsys, ["coverage", "--heights", "1", "inf", "0.1", "--out", out])
    # A grid coarser than a head could step over a blind place (it passed blind cells), and a
    # grid or a height count too fine to hold in memory is refused before any work.
    coverage = ["coverage", "--scenario", "one_camera", "--out", out]
    assert "grid=3.0: must be at most the head radius" in _error(capsys, [*coverage, "--grid", "3"])
    assert "must be at least 0.005 m" in _error(capsys, [*coverage, "--grid", "1e-5"])
    heights = [*coverage, "--heights", "1", "2.9", "0.005"]
    assert "more than 200 heights" in _error(capsys, heights)
    in_mm = _error(capsys, [*coverage, "--heights", "1000", "1950", "50"])
    assert "--heights=[1000.0, 1950.0, 50.0]: need 0 < LOW <= HIGH <= 3" in in_mm
    zones = ["zones", "--scenario", "one_camera", "--scenario_text"]
    err = _error(capsys, [*zones, "{coverage: {grid_step: 3}}"])
    assert "coverage.grid_step=3.0: must be at most the head radius" in err
    assert not (tmp_path / "out").exists()
    err = _error(capsys, [*VERIFY, "--out", out, "--scheduler", "notanaddress"])
    assert "scheduler='notanaddress'" in err


@pytest.fixture
def perceive_inputs(tmp_path):
    """A folder of one depth frame (a floor 2.7 m under the camera) and its camera file."""
    import cv2

    frames = tmp_path / "frames"
    frames.mkdir()
    cv2.imwrite(str(frames / "f000.png"), np.full((480, 640), 2700, np.uint16))
    camera = tmp_path / "camera.yaml"
    camera.write_text(
        "width: 640\nheight: 480\nfocal: !FocalLength {x: 525.0, y: 525.0}\n"
        "X_PB:\n  translation: [0, 0, 2.7]\n  rotation: !Rpy {deg: [180, 0, 0]}\nfps: 30\n"
    )
    return frames, camera


def test_perceive_refuses_bad_camera_and_joints_files(tmp_path, capsys, perceive_inputs):
    frames, camera = perceive_inputs
    argv = ["perceive", "--frames", str(frames), "--out", str(tmp_path / "out"), "--quiet"]
    assert cli.main([*argv, "--camera", str(camera)]) == 0  # the good file runs
    capsys.readouterr()
    for text, problem in (
        ("width: [640\n", "while parsing"),
        ("X_PB: 7\n", "a field holds 7 where a mapping belongs"),
        ("width: -5\n", "camera.width=-5: must be an integer > 0"),
        ("fps: 0\n", "camera.fps=0.0: must be in (0, 1000]"),
    ):
        bad = tmp_path / "bad_camera.yaml"
        bad.write_text(text)
        err = _error(capsys, [*argv, "--camera", str(bad)])
        assert "bad_camera.yaml" in err and problem in err, err
    joints = tmp_path / "joints.csv"
    joints.write_bytes(b"\xff\xfe\x00")
    err = _error(capsys, [*argv, "--camera", str(camera), "--joints", str(joints)])
    assert "joints=" in err and "is not a text file" in err
    for height in ("-0.1", "nan"):
        err = _error(capsys, [*argv, "--camera", str(camera), "--base-height", height])
        assert f"base-height={float(height)}: must be a number >= 0" in err, err


def test_perceive_names_a_camera_or_joints_file_it_may_not_read(tmp_path, capsys, monkeypatch):
    """Unreadable files (permission denied; stood in for, as the tests may run as root) are
    named with their field, exit status 2 (an Errno line with exit status 1 before)."""
    import pathlib

    from barrierless.apps import perceive

    frames = tmp_path / "frames"
    frames.mkdir()
    camera, joints = tmp_path / "camera.yaml", tmp_path / "joints.csv"
    camera.write_text("width: 640\n")
    joints.write_text("file,q0,q1,q2,q3,q4,q5\n")
    argv = ["perceive", "--frames", str(frames), "--out", str(tmp_path / "out"), "--quiet"]
    with monkeypatch.context() as m:
        m.setattr(perceive.os, "access", lambda path, mode: pathlib.Path(path) != camera)
        err = _error(capsys, [*argv, "--camera", str(camera)])
    assert "camera=" in err and "cannot be read (permission denied)" in err
    real_read = pathlib.Path.read_text

    def denied(self, *args, **kwargs):
        if self == joints:
            raise PermissionError(13, "Permission denied")
        return real_read(self, *args, **kwargs)

    monkeypatch.setattr(pathlib.Path, "read_text", denied)
    with pytest.raises(perceive.ScenarioError, match="joints=.*cannot be read .Permission denied"):
        perceive.read_joints_csv(joints, ["f0.png"])


def test_fit_surrogate_refuses_recordings_without_frames(tmp_path, capsys):
    (tmp_path / "runs" / "recordings").mkdir(parents=True)
    (tmp_path / "runs" / "recordings" / "a.json").write_text("[]")
    out = tmp_path / "statistics.json"
    err = _error(
        capsys, ["fit-surrogate", "--recordings", str(tmp_path / "runs"), "--out", str(out)]
    )
    assert "nothing to fit" in err
    assert not out.exists()


def test_fit_surrogate_refuses_recordings_of_another_camera(tmp_path, capsys):
    import json

    from barrierless.scenario_loading import load_scenario, scenario_to_yaml

    small = "{cameras: [], camera: {width: 320, height: 240}}"
    text = scenario_to_yaml(load_scenario("one_operator", scenario_text=small))
    (tmp_path / "runs" / "recordings").mkdir(parents=True)
    recording = tmp_path / "runs" / "recordings" / "a.json"
    recording.write_text(json.dumps({"scenario": text, "records": []}))
    # A second file whose frames are damaged: the camera is refused on the first file read,
    # before the others' frames are (they are not reached).
    (tmp_path / "runs" / "recordings" / "b.json").write_text(json.dumps({"records": [{}]}))
    out = tmp_path / "statistics.json"
    argv = ["fit-surrogate", "--recordings", str(tmp_path / "runs"), "--out", str(out)]
    err = _error(capsys, [*argv, "--scenario", "one_camera"])
    assert f"{recording}: was recorded with 1 camera(s), the first 320 x 240 px" in err, err
    assert "gives 640 x 480 px" in err and "scenario.yaml" in err
    # With the scenario they were made with, the check passes (and nothing is left to fit).
    made_with = tmp_path / "made_with.yaml"
    made_with.write_text(text)
    err = _error(capsys, [*argv, "--scenario", str(made_with)])
    assert "b.json: not an evaluate-zones recording" in err, err
    (tmp_path / "runs" / "recordings" / "b.json").unlink()
    assert "nothing to fit" in _error(capsys, [*argv, "--scenario", str(made_with)])
    assert not out.exists()


def test_a_corrupt_training_checkpoint_is_named(tmp_path, capsys):
    checkpoint = tmp_path / "checkpoint.pt"
    checkpoint.write_bytes(np.random.default_rng(1).bytes(64))
    argv = ["train-detector", "--frames", "2", "--val-frames", "2", "--epochs", "1", "--quiet"]
    argv += ["--out", str(tmp_path / "w.pt"), "--report", str(tmp_path / "report")]
    err = _error(capsys, [*argv, "--checkpoint", str(checkpoint)])
    assert "checkpoint=" in err and "could not be read" in err
    assert not (tmp_path / "w.pt").exists()


def test_broken_scenario_yaml_is_one_line(tmp_path, capsys):
    err = _error(capsys, ["zones", "--scenario_text", "{duration: [1,"])
    assert "not valid YAML" in err
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\xff\xfe\x00")
    assert "is not UTF-8 text" in _error(capsys, ["zones", "--scenario", str(binary)])


def test_a_key_given_twice_is_refused(capsys):
    err = _error(capsys, ["zones", "--scenario_text", "{duration: 5, mode: static, duration: 9}"])
    assert "key 'duration' given twice" in err


def test_verify_refuses_results_without_their_run_and_a_chunk_of_zero(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "trials.jsonl").write_text('{"index": 0}\n')
    err = _error(capsys, [*VERIFY, "--out", str(out)])
    assert "holds trial results but no run.json" in err
    assert not (out / "run.json").exists()
    assert "chunk=0" in _error(capsys, [*VERIFY, "--out", str(tmp_path / "b"), "--chunk", "0"])


def test_perceive_refuses_a_folder_of_unreadable_frames(tmp_path, capsys):
    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "f000.png").write_bytes(b"not a png")
    camera = tmp_path / "camera.yaml"
    camera.write_text("width: 640\nheight: 480\nfps: 30\n")
    argv = ["perceive", "--frames", str(frames), "--camera", str(camera), "--quiet"]
    assert cli.main([*argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "skipped frame 0" in err and "none of its 1 frames could be read" in err
    assert not (tmp_path / "out").exists()  # no empty tracks.csv left behind


def test_a_run_whose_scenario_does_not_load_is_blamed_on_its_run_json(tmp_path, capsys):
    import json

    out = tmp_path / "run"
    out.mkdir()
    record = {"key": "k", "scenario_yaml": "duration: -1\n", "seed": 1, "duration_s": 1.0}
    (out / "run.json").write_text(json.dumps(record))
    err = _error(capsys, ["verify", "--replay", str(out), "0"])
    assert "run.json: scenario_yaml: duration=-1.0" in err, err


def test_options_a_command_would_ignore_are_refused(tmp_path, capsys):
    out = str(tmp_path / "out")
    timing = ["evaluate", "timing", "--out", out]
    assert "--frames=100: an option of `evaluate zones`" in _error(
        capsys, [*timing, "--frames", "100"]
    )
    assert "--family='heldout'" in _error(capsys, [*timing, "--family", "heldout"])
    zones = ["evaluate", "zones", "--out", out]
    err = _error(capsys, [*zones, "--people", "1"])
    assert "--people='1': an option of `evaluate timing`, not of zones" in err
    replay = ["verify", "--replay", out, "0"]
    err = _error(capsys, [*replay, "--trials", "5"])
    assert "--trials=5: not used with --replay" in err, err
    assert "--scenario_text='{}'" in _error(capsys, [*replay, "--scenario_text", "{}"])
    compare = ["verify", "--compare", out, out]
    assert "--seed=3: not used with --compare" in _error(capsys, [*compare, "--seed", "3"])
    assert "not with --replay" in _error(capsys, [*replay, "--compare", out, out])
    err = _error(capsys, [*VERIFY, "--out", out, "--no-replay-html"])
    assert "--no-replay-html=True: only with --replay" in err
    assert not (tmp_path / "out").exists()


def test_threads_without_a_cnn_is_said_to_do_nothing(tmp_path, capsys):
    import argparse
    import dataclasses

    from barrierless.apps.commands_common import prepare_detector
    from barrierless.scenario_loading import load_scenario

    scenario = load_scenario("one_operator")
    geometric = dataclasses.replace(
        scenario.perception_config,
        detector=dataclasses.replace(scenario.perception_config.detector, kind="geometric"),
    )
    scenario = dataclasses.replace(scenario, perception_config=geometric)
    for threads, said in ((2, True), (1, False), (None, False)):
        args = argparse.Namespace(threads=threads, scenario="one_operator", scenario_text="")
        prepare_detector(args, scenario)
        err = capsys.readouterr().err
        assert ("--threads 2 has no effect: this scenario's detector is 'geometric'" in err) == said
    # simulate with ground truth says so too, before it simulates (a verification run folder
    # as --out is refused after the note, so nothing runs).
    (tmp_path / "run.json").write_text("{}")
    argv = ["simulate", "--scenario", "one_operator", "--threads", "2", "--out", str(tmp_path)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "note: --threads 2 has no effect: this scenario's perception is 'ground_truth'" in err
    assert "holds a verification run" in err
    # evaluate timing too (a file as --out is refused after the note).
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    argv = ["evaluate", "timing", "--perception", "surrogate", "--threads", "2"]
    assert cli.main([*argv, "--out", str(a_file)]) == 2
    err = capsys.readouterr().err
    assert "note: --threads 2 has no effect: this run's perception is 'surrogate'" in err, err
    assert "is a file, not a folder" in err


def test_simulate_checks_threads_whatever_the_perception(tmp_path, capsys):
    argv = ["simulate", "--scenario", "one_operator", "--threads", "0", "--out", str(tmp_path)]
    assert "threads=0: must be in [1, " in _error(capsys, argv)


def test_surrogate_statistics_that_do_not_load_are_refused_before_a_run_folder(tmp_path, capsys):
    bad = tmp_path / "statistics.json"
    bad.write_text('{"x": 1}')
    text = f"{{perception: surrogate, perception_config: {{surrogate: '{bad}'}}}}"
    simulate = ["simulate", "--scenario", "one_operator", "--duration", "0.5", "--quiet"]
    err = _error(capsys, [*simulate, "--out", str(tmp_path / "sim"), "--scenario_text", text])
    assert "perception_config.surrogate=" in err and "unknown fields" in err
    out = tmp_path / "run"
    verify = [*VERIFY[:4], "surrogate", *VERIFY[5:]]
    err = _error(capsys, [*verify, "--out", str(out), "--scenario_text", text])
    assert "perception_config.surrogate=" in err
    assert not out.exists()


def test_a_directives_file_that_is_not_model_directives_is_refused(tmp_path, capsys):
    bad = tmp_path / "bad.dmd.yaml"
    bad.write_text("directives: 7\n")
    text = f"{{directives_file: 'file://{bad}'}}"
    err = _error(capsys, ["zones", "--scenario_text", text])
    assert "directives_file=" in err and "not model directives" in err


def test_a_directives_file_whose_models_are_missing_is_refused(tmp_path, capsys):
    """Valid directives whose added model (or included directives file) does not exist: the
    directives file and the entry are named, before the cell is built."""
    missing = tmp_path / "gone.urdf"
    bad = tmp_path / "bad.dmd.yaml"
    bad.write_text(f"directives:\n- add_model:\n    name: x\n    file: file://{missing}\n")
    err = _error(capsys, ["zones", "--scenario_text", f"{{directives_file: 'file://{bad}'}}"])
    assert f"{bad}: directives[0].add_model.file='file://{missing}'" in err
    assert "no such file" in err
    outer = tmp_path / "outer.dmd.yaml"
    outer.write_text(
        "directives:\n- add_model:\n    name: floor\n    file: package://barrierless/floor.urdf\n"
        f"- add_directives:\n    file: file://{bad}\n"
    )
    err = _error(capsys, ["zones", "--scenario_text", f"{{directives_file: 'file://{outer}'}}"])
    assert f"{bad}: directives[0].add_model.file=" in err
    junk = tmp_path / "junk.dmd.yaml"
    junk.write_text("directives: 7\n")
    outer.write_text(f"directives:\n- add_directives:\n    file: file://{junk}\n")
    err = _error(capsys, ["zones", "--scenario_text", f"{{directives_file: 'file://{outer}'}}"])
    assert f"{outer}: directives[0].add_directives.file=" in err and "not model directives" in err
    plain = tmp_path / "plain.dmd.yaml"
    plain.write_text("directives:\n- add_model:\n    name: x\n    file: models/ur3.urdf\n")
    err = _error(capsys, ["zones", "--scenario_text", f"{{directives_file: 'file://{plain}'}}"])
    assert "directives[0].add_model.file='models/ur3.urdf'" in err and "URL" in err


def test_numbers_too_large_to_run_are_refused_before_the_work(tmp_path, capsys):
    """Seeds past 2^53, thread counts past the machine, trial and recording counts that would
    fill memory: one line each, nothing written (they were tracebacks, a segmentation fault at
    --threads 100000, and a MemoryError after run.json was written)."""
    out = tmp_path / "run"
    big = str(2**53 + 1)
    for argv in (
        ["evaluate", "zones", "--frames", "5", "--seed", big, "--out", str(out)],
        ["train-detector", "--seed", "9" * 23, "--out", str(tmp_path / "w.pt"), "--frames", "2"],
        [*VERIFY, "--seed", big, "--out", str(out)],
    ):
        assert "must be an integer in [0, 2^53]" in _error(capsys, argv), argv
    # Recording k's seed is SEED + k: the last one is checked too.
    argv = ["evaluate", "zones", "--seed", str(2**53), "--recordings", "2", "--out", str(out)]
    assert "--seed + --recordings - 1=" in _error(capsys, argv)
    for argv in (
        ["validate-detector", "--threads", "100000"],
        ["perceive", "--frames", str(tmp_path), "--camera", "c.yaml", "--threads", "100000"]
        + ["--out", str(out)],
        ["simulate", "--scenario", "one_operator", "--threads", "100000", "--out", str(out)],
    ):
        assert "threads=100000: must be in [1, " in _error(capsys, argv), argv
    err = _error(capsys, [*VERIFY[:-3], "--trials", str(10**12), "--quiet", "--out", str(out)])
    assert "trials=1000000000000: must be in [1, 10,000,000]" in err
    err = _error(capsys, ["evaluate", "zones", "--recordings", str(10**8), "--out", str(out)])
    assert "recordings=100000000: must be in [1, 10000]" in err
    assert not out.exists()


def test_run_folders_of_another_kind_are_not_overwritten(tmp_path, capsys):
    """--resume needs a run to go on with; verify does not write into a simulate report, nor
    simulate into a verification run (each would replace the other's scenario.yaml)."""
    empty = tmp_path / "empty"
    err = _error(capsys, [*VERIFY, "--resume", "--out", str(empty)])
    assert "resume=True: the folder holds no verification run (run.json)" in err
    assert not (empty / "run.json").exists()
    report = tmp_path / "report"
    report.mkdir()
    (report / "summary.json").write_text("{}\n")
    (report / "scenario.yaml").write_text("mine\n")
    assert "holds a simulate report (summary.json)" in _error(
        capsys, [*VERIFY, "--out", str(report)]
    )
    assert (report / "scenario.yaml").read_text() == "mine\n"
    assert sorted(p.name for p in report.iterdir()) == ["scenario.yaml", "summary.json"]
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text("{}\n")
    simulate = ["simulate", "--scenario", "one_operator", "--duration", "0.5", "--no-replay"]
    err = _error(capsys, [*simulate, "--quiet", "--out", str(run)])
    assert "holds a verification run (run.json)" in err
    assert sorted(p.name for p in run.iterdir()) == ["run.json"]


def test_a_closed_output_pipe_ends_the_command_quietly():
    """`barrierless ... | head`: the reader going away is no error of the command (exit 141,
    as a shell reports SIGPIPE, and nothing on stderr; an `[Errno 32] Broken pipe` error
    with exit status 1 before)."""
    import os
    import subprocess
    import sys

    for unbuffered in ("1", None):  # stdout into a pipe is block-buffered unless told not to be
        env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
        if unbuffered:
            env["PYTHONUNBUFFERED"] = unbuffered
        read_end, write_end = os.pipe()
        os.close(read_end)
        try:
            run = subprocess.run(
                [sys.executable, "-m", "barrierless.apps", "zones"],
                stdout=write_end,
                stderr=subprocess.PIPE,
                text=True,
                timeout=120,
                env=env,
            )
        finally:
            os.close(write_end)
        assert run.returncode == 141 and run.stderr == "", (unbuffered, run.returncode, run.stderr)


def test_a_failing_graphviz_is_one_line_naming_it(tmp_path, capsys, monkeypatch):
    fake = tmp_path / "bin" / "dot"
    fake.parent.mkdir()
    fake.write_text("#!/bin/sh\necho 'Error: a broken install' >&2\nexit 3\n")
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{fake.parent}:{os.environ['PATH']}")
    assert cli.main(["architecture", "--out", str(tmp_path / "arch")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0, err
    assert err.endswith("could not draw architecture.png: Error: a broken install"), err
    assert (tmp_path / "arch" / "architecture.dot").is_file()  # the text is written first


def test_sizes_past_what_a_run_can_hold_and_unit_slips_are_refused(tmp_path, capsys):
    """Values that passed before and then crashed (out of memory), ran for ever or gave a
    report about nothing: the second audit's list."""
    out = str(tmp_path / "out")
    for argv, expected in (
        (["simulate", "--scenario", "one_operator", "--duration", "1e-9"], "[0.008, 86400]"),
        (["simulate", "--scenario", "one_operator", "--duration", "inf"], "[0.008, 86400]"),
        ([*VERIFY, "--workers", "100000"], "workers=100000: must be in [1, "),
        ([*VERIFY, "--duration", "1e-9"], "duration=1e-09: must be a number of seconds in"),
        ([*VERIFY, "--scheduler", "tcp://127.0.0.1:1", "--workers", "2"], "--scheduler"),
        (["size-zones", "--tolerance", "0.0025"], "tolerance=0.0025: must be >= 0.003 m"),
        (["size-zones", "--high", "500"], "--high=500.0: ssm="),
        (["size-zones", "--workers", "0"], "workers=0: must be in [1, "),
        (["falsify", "--population", "1000000000", "--elite", "1"], "must be in [1, 10000]"),
        (["evaluate", "timing", "--people", "1,1"], "names a head count twice"),
        (["evaluate", "timing", "--changes", "1000000000"], "even and in [2, 10000]"),
        (["evaluate", "timing", "--threads", "0"], "threads=0: must be in [1, "),
        (["evaluate", "zones", "--frames", "1000000000"], "frames=1000000000: must be in [1, "),
        (["train-detector", "--heldout-frames", "-5"], "heldout-frames=-5: must be >= 0"),
        (["train-detector", "--frames", "10000000"], "GiB as depth images alone"),
        (["validate-detector", "--heldout-frames", "10000000"], "as depth and label images"),
        (["train-detector", "--heldout-frames", "10000000"], "as depth and label images"),
    ):
        err = _error(
            capsys, [*argv, "--out" if argv[0] != "validate-detector" else "--report", out]
        )
        assert expected in err, (argv, err)
    assert not (tmp_path / "out").exists()


def test_zones_warns_when_the_red_zone_lies_inside_the_reach(capsys):
    assert cli.main(["zones", "--scenario_text", "{ssm: {stop_time: 0.04}}"]) == 0
    assert "WARNING: S_a lies 529.4 mm inside the robot's reach" in capsys.readouterr().out
    assert cli.main(["zones"]) == 0
    assert "WARNING" not in capsys.readouterr().out


def test_falsify_will_not_write_into_a_verification_run(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text("{}")
    argv = ["falsify", "--scenario", "worst_case_approach", "--out", str(run)]
    assert "holds a verification run (run.json)" in _error(capsys, argv)


def test_perceive_names_a_file_given_as_the_frames_and_joints_in_degrees(
    tmp_path, capsys, perceive_inputs
):
    frames, camera = perceive_inputs
    argv = ["perceive", "--out", str(tmp_path / "out"), "--quiet", "--camera", str(camera)]
    assert "frames=" in (err := _error(capsys, [*argv, "--frames", str(camera)]))
    assert "is a file, not a folder" in err
    joints = tmp_path / "joints.csv"
    joints.write_text("file,q0,q1,q2,q3,q4,q5\nf000.png,180,-90,90,-90,-90,0\n")
    err = _error(capsys, [*argv, "--frames", str(frames), "--joints", str(joints)])
    assert "q0='180': is past one turn (6.28 rad, the arm's joint limit)" in err, err


def test_the_scenario_help_names_every_shipped_scenario(capsys):
    with pytest.raises(SystemExit):
        cli.main(["simulate", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    shipped = sorted(p.stem for p in (cli.MODELS_DIR / "scenarios").glob("*.yaml"))
    assert "crouching_operator" in shipped
    for name in shipped:
        assert name in text, name
