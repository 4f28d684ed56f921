"""SSM arithmetic and the ISO 13849 risk graph against the paper's figures."""

import json
import subprocess
import sys

import pytest

from barrierless.ssm import PAPER_RISK_ASSESSMENT, compute_ssm, required_performance_level

PAPER = dict(
    human_speed=1.6,
    robot_speed=0.5,
    reaction_time=0.0283,
    stop_time=0.4,
    clearance=0.75,
    robot_reach=0.6628,
)


def test_paper_numbers():
    r = compute_ssm(**PAPER)
    # Exact arithmetic: 685.28 + 14.15 + 100 = 799.43 mm, which the paper prints as 799.5 mm.
    assert r.S_a_m == pytest.approx(0.79943, abs=1e-12)
    assert r.S_a_m == pytest.approx(0.7995, abs=1e-4)
    assert r.S_b_m == pytest.approx(1.5495, abs=1e-4)
    assert r.S_b_m - r.S_a_m == pytest.approx(0.75)
    assert r.reach_margin_m == pytest.approx(0.79943 - 0.6628, abs=1e-12)
    assert r.t_collision_s == pytest.approx(r.reach_margin_m / 1.6)
    # The paper takes the margin from S_a rounded to 800 mm: 137.2 mm / 1.6 m/s = 85.75 ms; the
    # exact margin gives 85.39 ms, within 0.5 ms of the paper's 85.8 ms.
    assert r.t_collision_s * 1000 == pytest.approx(85.8, abs=0.5)
    rounded = compute_ssm(**{**PAPER, "robot_reach": r.S_a_m - 0.1372})
    assert round(rounded.t_collision_s * 1000, 1) == 85.8


def test_terms_add_up_with_iso_extras():
    r = compute_ssm(
        **PAPER,
        intrusion_distance=0.85,
        operator_position_uncertainty=0.05,
        robot_position_uncertainty=0.01,
    )
    assert r.S_a_m == pytest.approx(r.S_h_m + r.S_r_m + r.S_s_m + 0.85 + 0.05 + 0.01)
    assert r.S_h_m == pytest.approx(1.6 * 0.4283)
    assert r.S_r_m == pytest.approx(0.5 * 0.0283)
    assert r.S_s_m == pytest.approx(0.5 * 0.4 / 2)


@pytest.mark.parametrize(
    "field,value",
    [
        ("human_speed", -1.0),
        ("stop_time", float("nan")),
        ("clearance", 0.0),
        ("clearance", -0.1),
        ("human_speed", 0.0),
    ],
)
def test_bad_inputs(field, value):
    with pytest.raises(ValueError, match=field):
        compute_ssm(**{**PAPER, field: value})


def test_risk_graph():
    assert required_performance_level(*PAPER_RISK_ASSESSMENT) == "c"
    assert required_performance_level("S1", "F1", "P1") == "a"
    assert required_performance_level("S2", "F2", "P2") == "e"
    assert required_performance_level("S2", "F1", "P2") == "d"
    # Monotone: a worse parameter never lowers the level.
    levels = "abcde"
    for s in ("S1", "S2"):
        for f in ("F1", "F2"):
            assert levels.index(required_performance_level(s, f, "P2")) >= levels.index(
                required_performance_level(s, f, "P1")
            )
    with pytest.raises(ValueError, match="severity"):
        required_performance_level("S3", "F1", "P1")


def test_zones_command_json():
    out = subprocess.run(
        [sys.executable, "-m", "barrierless.apps", "zones", "--json"],
        capture_output=True,
        text=True,
        check=True,
    )
    data = json.loads(out.stdout)
    assert data["S_a_m"] == pytest.approx(0.7995, abs=1e-4)
    assert data["S_b_m"] == pytest.approx(1.5495, abs=1e-4)
    assert data["t_collision_s"] == pytest.approx(0.0854, abs=1e-3)


def test_zones_command_override():
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "barrierless.apps",
            "zones",
            "--json",
            "--scenario_text",
            "{ssm: {stop_time: 0.2, clearance: 0.5}}",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    data = json.loads(out.stdout)
    assert data["S_a_m"] == pytest.approx(1.6 * 0.2283 + 0.5 * 0.0283 + 0.5 * 0.2 / 2)
    assert data["S_b_m"] - data["S_a_m"] == pytest.approx(0.5)
