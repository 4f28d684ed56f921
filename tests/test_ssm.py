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
    # Reach with the gripper: 500 mm arm + 162.8 mm Robotiq 2F-85 (paper Sec. II-B).
    robot_reach=0.6628,
)


def test_paper_numbers():
    """The figures of the paper (Sec. II-B, Eq. 3-5, Table I), worked out here by hand from
    their inputs (facts.md), never by calling compute_ssm with values picked to fit."""
    r = compute_ssm(**PAPER)
    # Eq. 3 term by term, millimetres: v_h (T_r + T_s) = 1600 * 0.4283 = 685.28;
    # v_r T_r = 500 * 0.0283 = 14.15; v_r T_s / 2 = 500 * 0.4 / 2 = 100.
    assert r.S_h_m == pytest.approx(0.68528, abs=1e-12)
    assert r.S_r_m == pytest.approx(0.01415, abs=1e-12)
    assert r.S_s_m == pytest.approx(0.100, abs=1e-12)
    # S_a = 685.28 + 14.15 + 100 = 799.43 mm exactly; the paper's text says S_a ~ 800 mm (its
    # source has "S_a = 799.5 mm" in a commented-out equation; facts.md quotes 799.5).
    assert r.S_a_m == pytest.approx(0.79943, abs=1e-12)
    # S_b = S_a + 750 mm = 1549.43 mm (the paper's Table I: 800 + 750 = 1550 mm).
    assert r.S_b_m == pytest.approx(1.54943, abs=1e-12)
    # Delta_s = S_a - reach = 799.43 - 662.8 = 136.63 mm; t_collision = 136.63 / 1600 =
    # 85.39375 ms. The paper rounds S_a to 800 mm first: 137.2 mm / 1600 mm/s = 85.75 ms,
    # printed as 85.8 ms (Eq. 5); the code keeps the exact arithmetic.
    assert r.reach_margin_m == pytest.approx(0.13663, abs=1e-12)
    assert r.t_collision_s == pytest.approx(0.08539375, abs=1e-12)


def test_terms_scale_with_their_own_inputs():
    """Each term moves with its own inputs only: doubling T_s adds 1600 * 0.4 = 640 mm to S_h
    and 100 mm to S_s and leaves S_r; 100 ms more T_r adds 160 mm to S_h and 50 mm to S_r and
    leaves S_s; doubling v_r doubles S_r and S_s and leaves S_h."""
    base = compute_ssm(**PAPER)
    slow_reaction = compute_ssm(**{**PAPER, "reaction_time": 0.1283})
    assert slow_reaction.S_h_m - base.S_h_m == pytest.approx(0.160, abs=1e-12)
    assert slow_reaction.S_r_m - base.S_r_m == pytest.approx(0.050, abs=1e-12)
    assert slow_reaction.S_s_m == pytest.approx(base.S_s_m, abs=1e-12)
    slow_stop = compute_ssm(**{**PAPER, "stop_time": 0.8})
    assert slow_stop.S_h_m - base.S_h_m == pytest.approx(0.640, abs=1e-12)
    assert slow_stop.S_s_m - base.S_s_m == pytest.approx(0.100, abs=1e-12)
    assert slow_stop.S_r_m == pytest.approx(base.S_r_m, abs=1e-12)
    fast_robot = compute_ssm(**{**PAPER, "robot_speed": 1.0})
    assert fast_robot.S_h_m == pytest.approx(base.S_h_m, abs=1e-12)
    assert fast_robot.S_r_m == pytest.approx(0.0283, abs=1e-12)
    assert fast_robot.S_s_m == pytest.approx(0.200, abs=1e-12)
    # ISO 13855's 2000 mm/s approach speed: S_h = 2000 * 0.4283 = 856.6 mm, S_a = 970.75 mm,
    # t_collision = (970.75 - 662.8) / 2000 = 153.975 ms.
    running = compute_ssm(**{**PAPER, "human_speed": 2.0})
    assert running.S_a_m == pytest.approx(0.97075, abs=1e-12)
    assert running.t_collision_s == pytest.approx(0.153975, abs=1e-12)
    # The clearance moves S_b only; the reach moves the margin only.
    wide = compute_ssm(**{**PAPER, "clearance": 0.5, "robot_reach": 0.5})
    assert wide.S_a_m == pytest.approx(0.79943, abs=1e-12)
    assert wide.S_b_m == pytest.approx(1.29943, abs=1e-12)
    assert wide.t_collision_s == pytest.approx((0.79943 - 0.5) / 1.6, abs=1e-12)


def test_terms_add_up_with_iso_extras():
    r = compute_ssm(
        **PAPER,
        intrusion_distance=0.85,
        operator_position_uncertainty=0.05,
        robot_position_uncertainty=0.01,
    )
    # 799.43 mm (the paper's terms) + C 850 + Z_d 50 + Z_r 10 = 1709.43 mm.
    assert r.S_a_m == pytest.approx(1.70943, abs=1e-12)
    assert r.S_b_m == pytest.approx(1.70943 + 0.75, abs=1e-12)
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


# ISO 13849-1 (2006 / 2015) Annex A, Figure A.1, transcribed from the standard: the branches
# S1/S2, F1/F2, P1/P2 end in PL_r a .. e.
ISO_13849_RISK_GRAPH = {
    "S1 F1 P1": "a",
    "S1 F1 P2": "b",
    "S1 F2 P1": "b",
    "S1 F2 P2": "c",
    "S2 F1 P1": "c",
    "S2 F1 P2": "d",
    "S2 F2 P1": "d",
    "S2 F2 P2": "e",
}


@pytest.mark.parametrize("branch", sorted(ISO_13849_RISK_GRAPH))
def test_risk_graph_every_branch(branch):
    assert required_performance_level(*branch.split()) == ISO_13849_RISK_GRAPH[branch]


def test_risk_graph():
    # The paper (its ISO 13849 risk graph figure) finds PLc for the UR3 cell.
    assert required_performance_level(*PAPER_RISK_ASSESSMENT) == "c"
    # Monotone: a worse parameter never lowers the level.
    levels = "abcde"
    for s in ("S1", "S2"):
        for f in ("F1", "F2"):
            assert levels.index(required_performance_level(s, f, "P2")) >= levels.index(
                required_performance_level(s, f, "P1")
            )
    with pytest.raises(ValueError, match="severity"):
        required_performance_level("S3", "F1", "P1")
    with pytest.raises(ValueError, match="avoidance"):
        required_performance_level("S1", "F1", "p1")


def test_zones_command_json():
    out = subprocess.run(
        [sys.executable, "-m", "barrierless.apps", "zones", "--json"],
        capture_output=True,
        text=True,
        check=True,
    )
    data = json.loads(out.stdout)
    # The default scenario is the paper's cell: the figures of test_paper_numbers.
    assert data["S_a_m"] == pytest.approx(0.79943, abs=1e-9)
    assert data["S_b_m"] == pytest.approx(1.54943, abs=1e-9)
    assert data["t_collision_s"] == pytest.approx(0.08539375, abs=1e-9)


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
