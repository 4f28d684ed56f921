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
    "C in mm": (
        OPERATOR + "ssm: {intrusion_distance: 850}\n",
        "ssm={'human_speed': 1.6",
        "protective radius of 851.5 m",
    ),
    "reach in mm": (OPERATOR + "ssm: {robot_reach: 662.8}\n", "ssm.robot_reach=662.8", "<= 5 m"),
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
    "crouch without a pause": (
        "operators: [{name: a, path: [{xy: [2.0, 0.0], crouch: 0.5}]}]\n",
        "operators[0].path[0].crouch=0.5",
        "needs a pause > 0",
    ),
    "crouch deeper than half the height": (
        "operators: [{name: a, height: 1.6, path: [{xy: [2.0, 0.0], pause: 2.0, crouch: 0.9}]}]\n",
        "operators[0].path[0].crouch=0.9",
        "half the operator's height (0.8 m)",
    ),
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


def test_file_that_is_not_utf8_is_named(tmp_path):
    path = tmp_path / "binary.yaml"
    path.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ScenarioError) as info:
        load_scenario(str(path))
    message = str(info.value)
    assert message.startswith(str(path)) and "is not UTF-8 text" in message


@pytest.mark.parametrize("text", ["", "\n\n", "# only a comment\n", "---\n# and another\n"])
def test_empty_file_is_the_defaults(tmp_path, text):
    """As an empty --scenario_text is: nothing overridden."""
    path = _write(tmp_path, text)
    defaults = scenario_to_yaml(load_scenario(None))
    assert scenario_to_yaml(load_scenario(path)) == defaults
    assert scenario_to_yaml(load_scenario(None, scenario_text=text)) == defaults


@pytest.mark.parametrize(
    "text, field",
    [
        ("{camera: {X_PB: garbage}}", "camera.X_PB='garbage'"),
        ("{camera: {X_PB: [1, 2, 3]}}", "camera.X_PB=[1, 2, 3]"),
        ("{cameras: [{config: {X_PB: 7}}]}", "cameras[0].config.X_PB=7"),
        ("{camera: {background: 5}}", "camera.background=5"),
        ("{camera: {focal: 5}}", "camera.focal=5"),
        (
            "{cameras: [{config: {name: a}}, {config: {X_PB: {rotation: [0, 0, 90]}}}]}",
            "cameras[1].config.X_PB.rotation=[0, 0, 90]",
        ),
    ],
)
def test_drake_struct_given_a_scalar_or_list_is_named(text, field):
    with pytest.raises(ScenarioError) as info:
        load_scenario(None, scenario_text=text)
    message = str(info.value)
    assert message.startswith("<defaults> + --scenario_text: ")
    assert field in message and "expected a mapping" in message


def test_drake_loader_assertion_is_a_scenario_error():
    """What the pre-check lets through to Drake's loader and it asserts on (a scalar where a
    struct goes) is a ScenarioError naming the value."""
    from barrierless.scenario_loading import _drake_load

    text = "{cameras: [{config: {name: a}}, {config: {background: 5}}]}"
    with pytest.raises(
        ScenarioError, match=r"^src: scenario=5: a field holds this where a mapping"
    ):
        _drake_load(text, Scenario(), "src")


BAD_VALUES = {
    "negative seed": ("{random_seed: -1}", "random_seed=-1", "[0, 2^53]"),
    "huge seed": (
        "{random_seed: 99999999999999999999}",
        "random_seed=99999999999999999999",
        "[0, 2^53]",
    ),
    "seed past 2^53": (f"{{random_seed: {2**53 + 1}}}", f"random_seed={2**53 + 1}", "[0, 2^53]"),
    "camera width": ("{camera: {width: -5}}", "camera.width=-5", "must be an integer > 0"),
    "camera height": ("{camera: {height: 0}}", "camera.height=0", "must be an integer > 0"),
    "camera focal": (
        "{camera: {focal: !FocalLength {x: -5}}}",
        "camera.focal=FocalLength(x=-5.0",
        "must be > 0 and finite",
    ),
    "camera focal infinite": (
        "{camera: {focal: !FocalLength {x: .inf, y: .inf}}}",
        "camera.focal=FocalLength(x=inf",
        "must be > 0 and finite",
    ),
    "camera field of view": (
        "{camera: {focal: !FovDegrees {y: 200}}}",
        "camera.focal.y=200.0",
        "in (0, 180) degrees",
    ),
    "camera field of view wrapping to a positive focal length": (
        "{camera: {focal: !FovDegrees {x: 540}}}",
        "camera.focal.x=540.0",
        "in (0, 180) degrees",
    ),
    "camera centre": ("{camera: {center_x: 700}}", "camera.center_x=700.0", "(0, 640)"),
    "camera fps": ("{camera: {fps: .nan}}", "camera.fps=nan", "must be in (0, 1000]"),
    "camera fps past any depth camera": ("{camera: {fps: 1e9}}", "camera.fps=1", "(0, 1000]"),
    "camera pose in mm": (
        "{camera: {X_PB: {translation: [0, -1000, 3450]}}}",
        "camera.X_PB=",
        "(metres: a translation in mm?)",
    ),
    "cameras width": (
        "{cameras: [{config: {name: a, width: -5}}]}",
        "cameras[0].config.width=-5",
        "must be an integer > 0",
    ),
    "cameras focal": (
        "{cameras: [{config: {name: a}}, {config: {name: b, focal: !FocalLength {x: 0}}}]}",
        "cameras[1].config.focal=FocalLength(x=0.0",
        "must be > 0 and finite",
    ),
    "cameras fps": (
        "{cameras: [{config: {name: a, fps: -30}}]}",
        "cameras[0].config.fps=-30.0",
        "must be in (0, 1000]",
    ),
    "directives path": (
        "{directives_file: /tmp/nosuch.dmd.yaml}",
        "directives_file='/tmp/nosuch.dmd.yaml'",
        "must be a package:// or file:// URL",
    ),
    "directives file URL": (
        "{directives_file: 'file:///nosuch/cell.dmd.yaml'}",
        "directives_file='file:///nosuch/cell.dmd.yaml'",
        "no such file",
    ),
    "directives package URL": (
        "{directives_file: 'package://barrierless/nosuch.dmd.yaml'}",
        "directives_file='package://barrierless/nosuch.dmd.yaml'",
        "no such file",
    ),
    "directives unknown package": (
        "{directives_file: 'package://nosuch/cell.dmd.yaml'}",
        "directives_file='package://nosuch/cell.dmd.yaml'",
        "unknown package",
    ),
    "surrogate path": (
        "{perception: surrogate, perception_config: {surrogate: /nosuch/stats.json}}",
        "perception_config.surrogate='/nosuch/stats.json'",
        "no such file",
    ),
    "surrogate package URL": (
        "{perception: surrogate, perception_config: "
        "{surrogate: 'package://barrierless/nosuch.json'}}",
        "perception_config.surrogate='package://barrierless/nosuch.json'",
        "no such file",
    ),
    "max operators": (
        "{perception_config: {max_operators: 0}}",
        "perception_config.max_operators=0",
        "must be >= 1",
    ),
    "head radius": (
        "{perception_config: {head_radius: -1}}",
        "perception_config.head_radius=-1.0",
        "must be > 0",
    ),
    "head radius infinite": (
        "{perception_config: {head_radius: .inf}}",
        "perception_config.head_radius=inf",
        "must be > 0",
    ),
    "processing latency": (
        "{perception_config: {processing_latency: -1}}",
        "perception_config.processing_latency=-1.0",
        "must be >= 0",
    ),
    "tracker gating": (
        "{perception_config: {tracker: {gating_px: -5}}}",
        "perception_config.tracker.gating_px=-5.0",
        "must be > 0",
    ),
    "tracker sigma": (
        "{perception_config: {tracker: {acceleration_sigma_px: .nan}}}",
        "perception_config.tracker.acceleration_sigma_px=nan",
        "must be > 0",
    ),
    "tracker max age": (
        "{perception_config: {tracker: {max_age: -1}}}",
        "perception_config.tracker.max_age=-1",
        "must be >= 0",
    ),
    "tracker min hits": (
        "{perception_config: {tracker: {min_hits: 0}}}",
        "perception_config.tracker.min_hits=0",
        "must be >= 1",
    ),
    "tracker head shape hits": (
        "{perception_config: {tracker: {head_shape_hits: -1}}}",
        "perception_config.tracker.head_shape_hits=-1",
        "must be >= 0",
    ),
    "tracker continue score at the threshold": (
        "{cameras: [], perception_config: {tracker: {continue_score: 0.5}}}",
        "perception_config.tracker.continue_score=0.5",
        "must be 0 (off) or in (0, perception_config.detector.score_threshold=0.5)",
    ),
    "detector threshold under the default continue score": (
        "{cameras: [], perception_config: {detector: {score_threshold: 0.2}}}",
        "perception_config.tracker.continue_score=0.25",
        "set it below the detector's threshold, or to 0",
    ),
    "tracker continue score negative": (
        "{cameras: [], perception_config: {tracker: {continue_score: -0.1}}}",
        "perception_config.tracker.continue_score=-0.1",
        "must be 0 (off)",
    ),
    "tracker continue score of the fused cell": (
        "{perception_config: {tracker: {continue_score: 1.5}}}",
        "perception_config.tracker.continue_score=1.5",
        "must be in [0, 1) (0: off)",
    ),
    "world tracker continue score at the threshold": (
        "{perception_config: {world_tracker: {continue_score: 0.5}}}",
        "perception_config.world_tracker.continue_score=0.5",
        "must be 0 (off) or in (0, perception_config.detector.score_threshold=0.5)",
    ),
    "world tracker continue score negative": (
        "{perception_config: {world_tracker: {continue_score: -0.1}}}",
        "perception_config.world_tracker.continue_score=-0.1",
        "set it below the detector's threshold, or to 0",
    ),
    "world tracker continue score of a one-camera cell": (
        "{cameras: [], perception_config: {world_tracker: {continue_score: 1.5}}}",
        "perception_config.world_tracker.continue_score=1.5",
        "must be in [0, 1) (0: off)",
    ),
    "world tracker gating": (
        "{perception_config: {world_tracker: {gating: -1}}}",
        "perception_config.world_tracker.gating=-1.0",
        "must be > 0",
    ),
    "world tracker max age": (
        "{perception_config: {world_tracker: {max_age: -1}}}",
        "perception_config.world_tracker.max_age=-1",
        "must be >= 0",
    ),
    "world tracker min hits": (
        "{perception_config: {world_tracker: {min_hits: 0}}}",
        "perception_config.world_tracker.min_hits=0",
        "must be >= 1",
    ),
    "world tracker entry hits above min hits": (
        "{perception_config: {world_tracker: {entry_min_hits: 3}}}",
        "perception_config.world_tracker.entry_min_hits=3",
        "must be >= 1 and <= perception_config.world_tracker.min_hits=2",
    ),
    "world tracker entry hits zero": (
        "{perception_config: {world_tracker: {entry_min_hits: 0}}}",
        "perception_config.world_tracker.entry_min_hits=0",
        "must be >= 1",
    ),
    # Found by a helper's audit: each was a traceback once the cell was built.
    "approach height infinite": (
        "{routine: {approach_height: .inf}}",
        "routine.approach_height=inf",
        "must be finite",
    ),
    "dwell infinite": ("{routine: {dwell: .inf}}", "routine.dwell=inf", "must be finite"),
    "home pose not a number": (
        "{routine: {home_q: [.nan, 0, 0, 0, 0, 0]}}",
        "routine.home_q=[nan",
        "must be 6 finite joint positions",
    ),
    "contact approximation": (
        "{plant_config: {discrete_contact_approximation: foo}}",
        "plant_config.discrete_contact_approximation='foo'",
        "must be one of",
    ),
    "depth range reversed": (
        "{camera: {z_near: 5, z_far: 1}}",
        "camera.z_near=[5.0, 1.0]",
        "0 < z_near < z_far",
    ),
    "camera pose not a number": (
        "{camera: {X_PB: {translation: [0, 0, .nan]}}}",
        "camera.X_PB='translation [0.0, 0.0, nan]'",
        "must be finite",
    ),
    "camera pose random": (
        "{camera: {X_PB: {translation: !UniformVector {min: [0, 0, 3], max: [0, 0, 3.5]}}}}",
        "camera.X_PB='translation (a random distribution)'",
        "must be a fixed pose",
    ),
    "camera angles not a number": (
        "{camera: {X_PB: {rotation: !Rpy {deg: [.nan, 0, 0]}}}}",
        "camera.X_PB=",
        "NaN",
    ),
}


def test_a_routine_the_arm_cannot_reach_is_named():
    """The pick pose out of reach: planned when the cell is built, refused as the routine's
    (it was a ValueError traceback)."""
    from barrierless.diagrams.safety_controller import robot_model

    scenario = load_scenario(None, scenario_text="{routine: {pick_xyz: [5, 5, 5]}}")
    with pytest.raises(ScenarioError, match=r"routine=.*pick_xyz=\[5.0, 5.0, 5.0\].*unreachable"):
        robot_model(scenario)


@pytest.mark.parametrize("case", sorted(BAD_VALUES))
def test_bad_value_is_named(case):
    text, field, problem = BAD_VALUES[case]
    with pytest.raises(ScenarioError) as info:
        load_scenario(None, scenario_text=text)
    message = str(info.value)
    assert message.startswith("<defaults> + --scenario_text: " + field), message
    assert problem in message


def test_the_fused_cell_is_held_to_the_detector_threshold_by_its_own_continuation():
    # Its chain does not read tracker.continue_score, but its world tracker's continuation
    # (0.25 by default) must stay under the detector's threshold.
    with pytest.raises(ScenarioError) as info:
        load_scenario(None, scenario_text="{perception_config: {detector: {score_threshold: 0.2}}}")
    assert "perception_config.world_tracker.continue_score=0.25" in str(info.value)
    scenario = load_scenario(
        None,
        scenario_text="{perception_config: {detector: {score_threshold: 0.2}, "
        "world_tracker: {continue_score: 0.1}}}",
    )
    assert scenario.perception_config.tracker.continue_score == 0.25


def test_good_values_at_the_edges_load(tmp_path):
    """The checks refuse no value that runs: the largest seed, a file:// directives URL, a
    surrogate given as a path, and a missing surrogate file when perception is not surrogate."""
    from barrierless.scenario_checks import MODELS_DIR

    cell = (MODELS_DIR / "cell.dmd.yaml").as_uri()
    stats = MODELS_DIR / "perception_surrogate.json"
    scenario = load_scenario(
        None,
        scenario_text=f"{{random_seed: {2**53}, directives_file: '{cell}', perception: "
        f"surrogate, perception_config: {{surrogate: '{stats}'}}}}",
    )
    assert scenario.random_seed == 2**53 and scenario.directives_file == cell
    missing = tmp_path / "nosuch.json"
    load_scenario(None, scenario_text=f"{{perception_config: {{surrogate: '{missing}'}}}}")


def test_numbers_in_exponent_form_are_numbers():
    """1e3 and 5e-1 are numbers to Drake's loader (YAML 1.2); PyYAML's YAML 1.1 rule read them
    as strings, which the checks then refused ("expected a number")."""
    scenario = load_scenario(
        None, scenario_text="{duration: 1e3, verification: {trial_duration: 5e-1}}"
    )
    assert scenario.duration == 1000.0 and scenario.verification.trial_duration == 0.5


def test_a_name_in_exponent_form_stays_a_name():
    """Only number fields read 1e3 as a number; a name that looks like one is its text."""
    scenario = load_scenario(
        "one_operator", scenario_text="{operators: [{name: 1e3, path: [{xy: [1.0, -1.5]}]}]}"
    )
    assert scenario.operators[0].name == "1e3"


def test_a_recorded_cameras_file_needs_no_render_ranges():
    """perceive's camera file describes a recording: its depth and clipping ranges are not
    rendered, so they are not checked (a rendered camera's are)."""
    from barrierless.camera_checks import validate_camera_config
    from barrierless.scenario import default_camera

    camera = default_camera()
    camera.z_near = 0.0
    validate_camera_config(camera, "camera.yaml", "camera", rendered=False)
    with pytest.raises(ScenarioError, match="camera.z_near"):
        validate_camera_config(camera, "camera.yaml", "camera")
