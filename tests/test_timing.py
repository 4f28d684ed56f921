"""The timing experiment: every stage measured, the stages add up, each within its bound."""

import json
import subprocess
import sys

import numpy as np
import pytest

from barrierless.diagrams.simulate import simulate
from barrierless.scenario_loading import load_scenario
from barrierless.verification.timing import measure_timing, timing_scenario

BASE = "{perception: surrogate, cameras: [], coverage: {allow_blind_regions: true}}"


@pytest.fixture(scope="module")
def measured():
    base = load_scenario(None, scenario_text=BASE)
    scenario = timing_scenario(base, people=1, changes=2)
    log = simulate(scenario=scenario)
    camera = scenario.camera
    return scenario, measure_timing(
        log,
        capture_period=1.0 / camera.fps,
        capture_offset=camera.capture_offset,
    )


def test_every_change_is_timed_and_its_stages_add_up(measured):
    _, results = measured
    assert len(results["reaction"]) >= 2 and len(results["stop"]) == 2
    for kind, rows in results.items():
        for row in rows:
            stages = (
                row["capture_wait_s"] + row["processing_s"] + row["supervisor_s"] + row["robot_s"]
            )
            assert stages == pytest.approx(row["total_from_true_crossing_s"], abs=1e-9), kind
            assert np.isfinite(row["total_from_true_crossing_s"]), row


def test_each_stage_is_within_what_the_design_allows(measured):
    scenario, results = measured
    period = 1.0 / scenario.camera.fps
    log_period = scenario.rates.log_period
    latency = scenario.perception_config.processing_latency
    control = scenario.rates.control_period
    for rows in results.values():
        for row in rows:
            # A frame early at most (position noise at the boundary), a frame late at most.
            assert -period <= row["capture_wait_s"] <= period + log_period
            # The surrogate reports processing_latency after each capture (log resolution).
            assert row["processing_s"] == pytest.approx(latency, abs=2 * log_period)
            assert 0 <= row["supervisor_s"] <= control + 2 * log_period
    for row in results["reaction"]:
        # The trajectory source reads the supervisor one cycle later.
        assert 0 < row["robot_s"] <= control + 2 * log_period
    for row in results["stop"]:
        assert 0 < row["robot_s"] <= scenario.ssm.stop_time


def test_evaluate_timing_writes_the_table_and_json(tmp_path):
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "barrierless.apps",
            "evaluate",
            "timing",
            "--people",
            "1",
            "--changes",
            "2",
            "--perception",
            "ground_truth",
            "--out",
            str(tmp_path),
            "--scenario_text",
            "{coverage: {allow_blind_regions: true}}",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr
    report = json.loads((tmp_path / "timing.json").read_text())
    assert report["runs"]["1"]["summary"]["stop"]["paper_measure"]["n"] == 2
    assert "| 1 | stop: red signal -> standstill |" in run.stdout and "63.7 ms" in run.stdout
    bad = subprocess.run(
        [
            sys.executable,
            "-m",
            "barrierless.apps",
            "evaluate",
            "timing",
            "--people",
            "3",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2 and "people" in bad.stderr
