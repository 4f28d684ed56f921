"""Scenario loading: shipped files, overrides, and one clear line for each kind of bad input."""

import pathlib
import subprocess
import sys

import pytest

from barrierless.scenario import Scenario, ScenarioError, scenario_ssm
from barrierless.scenario_loading import SCENARIOS_DIR, load_scenario, scenario_to_yaml

SHIPPED = ("one_operator", "two_operators", "worst_case_approach")


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_load(name):
    scenario = load_scenario(name)
    assert isinstance(scenario, Scenario)
    assert scenario.operators, "every shipped scenario has operators"
    assert scenario_to_yaml(load_scenario(str(SCENARIOS_DIR / f"{name}.yaml"))) == scenario_to_yaml(
        scenario
    )


def test_override_text_replaces_fields():
    base = load_scenario("one_operator")
    changed = load_scenario("one_operator", scenario_text="{duration: 3.5, ssm: {stop_time: 0.3}}")
    assert changed.duration == 3.5 and changed.ssm.stop_time == 0.3
    assert changed.ssm.human_speed == base.ssm.human_speed  # untouched fields stay
    assert changed.operators == base.operators
    assert scenario_ssm(changed).S_a_m < scenario_ssm(base).S_a_m


@pytest.mark.parametrize("name", ["two_operators", "covered_cell"])
def test_dumped_scenario_loads_back(tmp_path, name):
    """As `simulate` writes scenario.yaml and `verify` keeps its spec; with several cameras the
    unused single-camera fields are left out (the loader refuses both at once)."""
    scenario = load_scenario(name, scenario_text="{duration: 2.5}")
    path = tmp_path / "as_run.yaml"
    path.write_text(scenario_to_yaml(scenario))
    assert scenario_to_yaml(load_scenario(str(path))) == scenario_to_yaml(scenario)


def _write(tmp_path: pathlib.Path, text: str) -> str:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    return str(path)


OPERATOR = "operators: [{name: a, path: [{xy: [2.0, 0.0], speed: 1.0}, {xy: [0.5, 0.0]}]}]\n"

BAD = {
    "unknown field": ("durration: 5\n", "durration", "unknown field"),
    "nested unknown field": (
        "operators: [{name: a, hieght: 1.7, path: [{xy: [2, 0]}]}]\n",
        "operators[0].hieght",
        "unknown",
    ),
    "wrong type": ("duration: five\n", "duration='five'", "expected a number"),
    "wrong type in list": (
        "operators: [{name: a, path: [{xy: [2, zero]}]}]\n",
        "operators[0].path[0].xy[1]",
        "number",
    ),
    "negative speed": (
        "operators: [{name: a, path: [{xy: [2.0, 0.0], speed: -1.0}, {xy: [0.5, 0.0]}]}]\n",
        "operators[0].path[0].speed=-1.0",
        ">= 0",
    ),
    "S_b <= S_a": (OPERATOR + "ssm: {clearance: -0.2}\n", "ssm.clearance=-0.2", "S_b"),
    "path off the floor": (
        "operators: [{name: a, path: [{xy: [9.0, 0.0], speed: 1.0}, {xy: [0.5, 0.0]}]}]\n",
        "operators[0].path[0].xy=[9.0, 0.0]",
        "off the floor",
    ),
    "bad mode": (OPERATOR + "mode: turbo\n", "mode='turbo'", "must be one of"),
    "stop deceleration count": (
        OPERATOR + "stops: {deceleration: [20, 20, 20]}\n",
        "stops.deceleration=[20.0, 20.0, 20.0]",
        "6 numbers > 0",
    ),
    "stop deceleration below the acceleration limits": (
        OPERATOR + "stops: {deceleration: [20, 20, 20, 10, 20, 20]}\n",
        "stops.deceleration=[20.0, 20.0, 20.0, 10.0, 20.0, 20.0]",
        "must be >= robot_limits.acceleration",
    ),
    "not yaml": ("duration: [1,\n", "line", "not valid YAML"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_is_named(tmp_path, case):
    text, field, problem = BAD[case]
    path = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert message.startswith(path)
    assert field in message
    assert problem in message


def test_missing_file():
    with pytest.raises(ScenarioError, match="no_such_scenario.*no such file"):
        load_scenario("no_such_scenario")


@pytest.mark.parametrize("case", ["negative speed", "unknown field", "path off the floor"])
def test_cli_bad_input_one_line_no_traceback(tmp_path, case):
    text, field, _ = BAD[case]
    path = _write(tmp_path, text)
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "barrierless.apps",
            "simulate",
            "--scenario",
            path,
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    assert "Traceback" not in run.stderr
    assert path in lines[0] and field in lines[0]


def test_cli_missing_file(tmp_path):
    run = subprocess.run(
        [sys.executable, "-m", "barrierless.apps", "zones", "--scenario", str(tmp_path / "x.yaml")],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 2 and "x.yaml" in run.stderr and "Traceback" not in run.stderr


@pytest.mark.parametrize(
    "argv, field",
    [
        (["train-detector", "--epochs", "0"], "epochs=0"),
        (["train-detector", "--frames", "0"], "frames=0"),
        (["simulate", "--threads", "0", "--scenario_text", "{perception: rendered}"], "threads=0"),
        (
            [
                "simulate",
                "--no-replay",
                "--scenario_text",
                "{perception: rendered, perception_config: {detector: {weights: nope/w.pt}}}",
            ],
            "perception_config.detector.weights='nope/w.pt': no such file",
        ),
        (
            [
                "evaluate",
                "zones",
                "--out",
                "OUT",
                "--scenario_text",
                "{perception_config: {detector: {weights: package://barrierless/none.pt}}}",
            ],
            "perception_config.detector.weights='package://barrierless/none.pt': no such file",
        ),
    ],
)
def test_cli_clean_errors_for_training_threads_and_missing_weights(tmp_path, capsys, argv, field):
    from barrierless.apps.cli import main

    argv = [str(tmp_path / "o") if a == "OUT" else a for a in argv]
    assert main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and field in lines[0], lines
    if "weights" in field:
        # The source, the field and the file looked for.
        assert "--scenario_text" in lines[0] and ".pt" in lines[0].split("no such file")[1]
    assert not (tmp_path / "o").exists()
