"""The cell Diagram: structure, and whole runs of each shipped scenario judged by the metrics."""

import base64
import json
import re
import subprocess
import sys

import numpy as np
import pytest

from barrierless.diagrams.cell import build_cell
from barrierless.diagrams.simulate import simulate
from barrierless.scenario_loading import load_scenario
from barrierless.systems.visualization import overview_camera
from barrierless.systems.zones import Zone
from barrierless.verification.metrics import ground_truth_zones, summarize

EXPORTED = [
    "ur3.position_commanded",
    "ur3.velocity_commanded",
    "ur3.state_measured",
    "ur3.position_measured",
    "ur3.velocity_estimated",
    "gripper.opening_commanded",
    "operators.states",
    "ssm.zones",
    "ssm.closest",
    "ssm.speed_scale",
    "ssm.protective_stop",
    "separation",
    "query_object",
]

# Each operator's true zone sequence over the whole run.
EXPECTED_SEQUENCES = {
    "one_operator": {"alice": ["green", "yellow", "red", "yellow", "green"]},
    "two_operators": {
        "alice": ["green", "yellow", "red", "yellow", "green"],
        "bob": ["green", "yellow", "green", "yellow", "red", "yellow", "green"],
    },
    "worst_case_approach": {"walker": ["green", "yellow", "red", "yellow", "green"]},
    "crouching_operator": {"carol": ["green", "yellow", "red", "yellow", "green"]},
}


# These runs see the operators at their true positions (sampled at the camera rate); the
# rendered camera chain has its own closed-loop test in test_perception_loop.py.
GROUND_TRUTH = "{perception: ground_truth}"


@pytest.fixture(scope="module")
def runs():
    results = {}
    for name in EXPECTED_SEQUENCES:
        log = simulate(scenario=load_scenario(name, scenario_text=GROUND_TRUTH))
        log.scenario_name = name
        results[name] = (log, summarize(log))
    return results


def test_structure():
    cell = build_cell(load_scenario("two_operators", scenario_text=GROUND_TRUTH))
    diagram = cell.diagram
    names = [diagram.get_output_port(i).get_name() for i in range(diagram.num_output_ports())]
    for port in EXPORTED:
        assert port in names
    assert cell.plant.num_actuators() == 8
    assert cell.operators.num_operators == 2
    np.testing.assert_allclose(cell.p_WBase, [0.0, 0.0, 0.75])
    np.testing.assert_allclose(cell.arm_velocity_limits, [np.pi] * 3 + [2 * np.pi] * 3)
    assert cell.classifier.boundaries == pytest.approx((cell.ssm.S_a_m, cell.ssm.S_b_m))


@pytest.mark.parametrize("name", sorted(EXPECTED_SEQUENCES))
def test_zone_sequences(runs, name):
    log, summary = runs[name]
    assert not log.interrupted and log.simulated_s == pytest.approx(log.scenario.duration)
    for operator, expected in EXPECTED_SEQUENCES[name].items():
        assert summary["operators"][operator]["zone_sequence"] == expected
        # What the safety function saw (sampled at the camera rate) visits the same zones.
        assert summary["operators"][operator]["zone_sequence_seen"] == expected


@pytest.mark.parametrize("name", sorted(EXPECTED_SEQUENCES))
def test_standstill_in_red_within_stop_time(runs, name):
    log, summary = runs[name]
    T_s = log.scenario.ssm.stop_time
    assert summary["stops"] >= 1
    assert summary["stop_times_s"] and max(summary["stop_times_s"]) <= T_s
    # Once the stop time has passed, every joint stands still while the operator is in red.
    assert summary["max_joint_speed_while_stopped_rad_s"] < 0.01
    truth = ground_truth_zones(
        log.operator_states, log.p_WBase_xy, S_a=log.ssm.S_a_m, S_b=log.ssm.S_b_m
    )
    in_red = np.any(truth == int(Zone.RED), axis=1)
    red_since = np.zeros(len(log.times))
    for k in range(1, len(log.times)):
        red_since[k] = red_since[k - 1] + (log.times[k] - log.times[k - 1]) if in_red[k] else 0.0
    # Reaction budget: one camera period, one controller cycle, then the stop itself.
    budget = 1.0 / log.scenario.camera.fps + log.scenario.rates.control_period + T_s
    settled = red_since > budget
    assert settled.any()
    assert np.abs(log.arm_v[settled]).max() < 0.01


@pytest.mark.parametrize("name", sorted(EXPECTED_SEQUENCES))
def test_joint_limits_and_tracking(runs, name):
    log, _ = runs[name]
    assert np.all(np.abs(log.arm_v) <= log.arm_velocity_limits * 1.05)
    assert np.abs(log.arm_q - log.arm_q_commanded).max() < 0.05


def test_yellow_halves_the_speed(runs):
    log, summary = runs["one_operator"]
    zone = log.closest[:, 1].astype(int)
    yellow_since = np.zeros(len(zone))
    for k in range(1, len(zone)):
        yellow_since[k] = (
            yellow_since[k - 1] + log.scenario.rates.log_period if zone[k] == Zone.YELLOW else 0.0
        )
    # After the ruckig transition (about 0.2 s) and the sampling delays.
    settled = yellow_since > 0.3
    assert settled.any()
    np.testing.assert_allclose(log.path_speed[settled], 0.5, atol=1e-9)
    # The supervisor samples the zone every controller cycle: one cycle after a change at most.
    lag = int(np.ceil(log.scenario.rates.control_period / log.scenario.rates.log_period))
    green = zone == Zone.GREEN
    settled_green = np.array([green[max(0, k - lag) : k + 1].all() for k in range(len(zone))])
    np.testing.assert_allclose(log.speed_scale[settled_green], 1.0)
    assert 0.5 < summary["mean_speed_scale"] < 1.0


def test_no_contact_in_the_walkthroughs(runs):
    for name in ("one_operator", "two_operators", "crouching_operator"):
        summary = runs[name][1]
        assert not summary["contact"] and summary["min_separation_m"] > 0.05


def test_worst_case_shows_the_head_centre_layout_lets_the_body_reach_the_arm(runs):
    # The paper's zones are measured to the operator's head centre; a 0.22 m body walking at
    # 1.6 m/s reaches the outstretched, still-moving gripper before the centre crosses S_a.
    # The monitor must catch that (and tell it from touching a stopped arm).
    log, summary = runs["worst_case_approach"]
    assert summary["contact"]
    assert summary["contact_while_moving"]
    assert summary["min_separation_while_moving_m"] <= 0.0


def test_simulate_command_writes_the_report(tmp_path):
    out = tmp_path / "report"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "barrierless.apps",
            "simulate",
            "--scenario",
            "one_operator",
            "--duration",
            "2.5",
            "--out",
            str(out),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr
    summary = json.loads((out / "summary.json").read_text())
    for key in (
        "mode",
        "duration_s",
        "min_separation_m",
        "contact",
        "time_in_zone_s",
        "stops",
        "mean_speed_scale",
    ):
        assert key in summary
    assert summary["duration_s"] == pytest.approx(2.5)
    assert set(summary["time_in_zone_s"]) == {"green", "yellow", "red"}
    assert sum(summary["time_in_zone_s"].values()) == pytest.approx(2.5, abs=0.01)
    for png in ("separation.png", "speed_scale.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # replay.html embeds Meshcat's commands as base64 msgpack blobs: decode and look inside.
    html = (out / "replay.html").read_text()
    blobs = [
        base64.b64decode(b)
        for b in re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    ]
    assert any(b"/ssm/truth/operator_0" in b for b in blobs)  # the true operator
    assert any(b"/ssm/seen/slot_0/red" in b for b in blobs)  # as seen, coloured by zone
    assert any(b"/ssm/rings/red" in b for b in blobs)  # the zone rings
    assert any(b"set_animation" in b for b in blobs)  # a recording, not a still
    # It opens on the whole cell: the view from above a corner, beyond the outer ring.
    assert any(b"/Cameras/default/rotated/<object>" in b and b"position" in b for b in blobs)
    camera, target = overview_camera([0.0, 0.0], 1.55)
    assert camera[2] > 2.5 and np.hypot(*camera[:2]) > 1.55 + 1.0 and target[2] < 1.0
    assert load_scenario(str(out / "scenario.yaml")).duration == pytest.approx(2.5)
