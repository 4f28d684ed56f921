"""The `barrierless` command: simulate the cell, compute SSM zones, read the risk graph."""

from __future__ import annotations

import argparse
import os
import sys

from barrierless.apps.commands import (
    cmd_architecture,
    cmd_coverage,
    cmd_risk,
    cmd_simulate,
    cmd_zones,
)
from barrierless.apps.commands_common import DEFAULT_TORCH_THREADS, BlindCellError
from barrierless.apps.commands_perception import (
    cmd_evaluate,
    cmd_fit_surrogate,
    cmd_perceive,
    cmd_train_detector,
    cmd_validate_detector,
)
from barrierless.apps.falsify import add_search_parsers
from barrierless.apps.verify import add_verify_parser
from barrierless.models import MODELS_DIR
from barrierless.scenario import MODES, ScenarioError

DEFAULT_SCENARIO = "two_operators"

_EPILOG = """\
examples:
  barrierless simulate --scenario two_operators --out out/two_operators
  barrierless simulate --scenario my_cell.yaml --scenario_text "{duration: 5}" --out out/mine
  barrierless zones --json
  barrierless zones --scenario_text "{ssm: {stop_time: 0.25}}"
  barrierless risk --severity S1 --frequency F2 --avoidance P2
  barrierless verify --scenario two_operators --perception ground_truth --arm kinematic \
      --trials 3000 --seed 1 --out out/verify --workers 2
  barrierless verify --replay out/verify 17

Scenarios are YAML files of the Scenario schema (core/scenario.py); the shipped
ones live in models/scenarios/ and can be named without their path.
"""


def _shipped_scenarios() -> list[str]:
    """The names of the scenarios in models/scenarios/, sorted."""
    return sorted(path.stem for path in (MODELS_DIR / "scenarios").glob("*.yaml"))


def _add_scenario_args(parser: argparse.ArgumentParser, *, default: str | None) -> None:
    parser.add_argument(
        "--scenario",
        default=default,
        metavar="NAME_OR_FILE",
        help=f"a shipped scenario name ({', '.join(_shipped_scenarios())}) or a YAML file "
        f"(default: {default or 'the built-in defaults: the default cell, five ceiling cameras'}); "
        "one_camera is the paper's one-camera cell",
    )
    parser.add_argument(
        "--scenario_text",
        default="",
        metavar="YAML",
        help='YAML that overrides fields of the scenario, e.g. "{duration: 5, ssm: {stop_time: 0.3}}"',
    )


def _add_threads_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--threads",
        type=int,
        default=DEFAULT_TORCH_THREADS,
        metavar="N",
        help="torch intra-op threads of the CNN detector (default "
        f"{DEFAULT_TORCH_THREADS}: torch's own default, one per core, slowed the detector 4-5x "
        "on a 2-core machine shared with other processes; see the README's Performance)",
    )


def make_parser() -> argparse.ArgumentParser:
    """The argument parser of the `barrierless` command."""
    parser = argparse.ArgumentParser(
        prog="barrierless",
        description="Simulate and verify a vision-based Speed and Separation Monitoring (SSM) "
        "cell: a UR3 with gripper doing pick-and-place while operators walk around it.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    sim = sub.add_parser(
        "simulate",
        help="run the cell of a scenario and write a report",
        description="Simulate the cell end to end and write DIR/summary.json, separation.png, "
        "speed_scale.png, log.npz, scenario.yaml and replay.html (a self-contained Meshcat "
        "recording: open it in a browser). Ctrl-C stops early and still writes the report "
        "of the time simulated so far.",
    )
    _add_scenario_args(sim, default=DEFAULT_SCENARIO)
    sim.add_argument(
        "--mode",
        choices=list(MODES),
        help="operation mode (overrides the scenario): static (the paper's first: red stops), "
        "dynamic (the paper's dynamic zones: red slows to 25 %%, a stop within 200 mm of the "
        "elbow or wrist), dynamic_iso (a stop inside each link's ISO/TS 15066 distance) or "
        "avoidance (red slows to 10 %%, detours around the seen operators, a stop while none)",
    )
    sim.add_argument(
        "--duration", type=float, metavar="S", help="simulated seconds (overrides the scenario)"
    )
    sim.add_argument("--out", metavar="DIR", help="report folder (default: out/<scenario name>)")
    sim.add_argument("--meshcat", action="store_true", help="serve the live 3-D view on localhost")
    sim.add_argument("--no-replay", action="store_true", help="skip replay.html (faster)")
    sim.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_threads_arg(sim)
    sim.set_defaults(func=cmd_simulate)

    architecture = sub.add_parser(
        "architecture",
        help="draw the cell's station / safety controller / judge split from the built Diagram",
        description="Build the default cell with the rendered camera chain, read the ports of "
        "its station and safety controller and the connections between them, and write "
        "DIR/architecture.dot and DIR/architecture.png (needs Graphviz's dot). The README's "
        "figure is docs/architecture.png; a test keeps docs/architecture.dot in sync.",
    )
    architecture.add_argument("--out", default="docs", metavar="DIR", help="folder (default docs)")
    architecture.set_defaults(func=cmd_architecture)

    coverage = sub.add_parser(
        "coverage",
        help="which part of the protective area the cameras see, per head height",
        description="For head-top heights from LOW to HIGH, compute which part of the "
        "protective area (where a person walking at v_h reaches the robot's reach within the "
        "response time; at least the S_b disc) some camera sees with the whole head disc: inside "
        "the valid depth area, in range, not hidden by the static cell (table, robot at rest, "
        "rendered by the camera itself). Writes DIR/coverage.json (covered share and blind "
        "region polygons per height) and DIR/coverage.png (map with camera footprints and zone "
        "rings).",
    )
    _add_scenario_args(coverage, default=None)
    coverage.add_argument("--out", required=True, metavar="DIR", help="output folder")
    coverage.add_argument(
        "--heights",
        nargs=3,
        type=float,
        default=(1.0, 1.95, 0.05),
        metavar=("LOW", "HIGH", "STEP"),
        help="head-top heights, m (default 1.0 1.95 0.05: crouching to tall)",
    )
    coverage.add_argument(
        "--grid", type=float, default=0.02, metavar="M", help="floor grid step, m (default 0.02)"
    )
    coverage.set_defaults(func=cmd_coverage)

    fit = sub.add_parser(
        "fit-surrogate",
        help="fit the perception surrogate's statistics on evaluate-zones recordings",
        description="Fit the perception surrogate (perception: surrogate) on recordings of the "
        "rendered chain kept by `barrierless evaluate zones --out DIR` (DIR/recordings/*.json): "
        "the detection probability by the head disc's visible share and its distance from the "
        "image's depth edge, and the horizontal position error of reported heads. Writes the "
        "statistics as JSON (default models/perception_surrogate.json, what scenarios load).",
    )
    fit.add_argument(
        "--recordings", nargs="+", required=True, metavar="DIR", help="evaluate-zones folders"
    )
    fit.add_argument(
        "--out",
        default=str(MODELS_DIR / "perception_surrogate.json"),
        metavar="FILE",
        help="statistics file to write (default: the shipped models/perception_surrogate.json)",
    )
    _add_scenario_args(fit, default=None)
    fit.set_defaults(func=cmd_fit_surrogate)

    zones = sub.add_parser(
        "zones",
        help="compute S_a, S_b and t_collision from the SSM parameters",
        description="Compute the protective separation distance S_a (ISO/TS 15066), the yellow "
        "zone's outer radius S_b = S_a + clearance and t_collision, from the ssm block of a "
        "scenario (default: the paper's inputs).",
    )
    _add_scenario_args(zones, default=None)
    zones.add_argument(
        "--json", action="store_true", help='print {"S_a_m": .., "S_b_m": .., "t_collision_s": ..}'
    )
    zones.set_defaults(func=cmd_zones)

    risk = sub.add_parser(
        "risk",
        help="read the ISO 13849-1 risk graph",
        description="Required performance level PL_r from severity (S1 slight / S2 serious), "
        "frequency of exposure (F1 rare / F2 frequent) and possibility of avoidance "
        "(P1 possible / P2 scarcely possible).",
    )
    risk.add_argument(
        "--severity", choices=["S1", "S2"], required=True, help="S1 slight, S2 serious injury"
    )
    risk.add_argument(
        "--frequency", choices=["F1", "F2"], required=True, help="exposure F1 rare, F2 frequent"
    )
    risk.add_argument(
        "--avoidance",
        choices=["P1", "P2"],
        required=True,
        help="avoiding the hazard P1 possible, P2 scarcely possible",
    )
    risk.add_argument("--json", action="store_true", help="print the result as JSON")
    risk.set_defaults(func=cmd_risk)

    train = sub.add_parser(
        "train-detector",
        help="regenerate the training frames and retrain the CNN head detector",
        description="Render randomized overhead depth frames with the cell's own camera model, "
        "train the head detector from SEED (reproducibly, on the CPU) and write the weights, "
        "per-epoch metrics and a PNG of the learning curves.",
    )
    train.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    train.add_argument("--frames", type=int, default=4000, help="training frames (default 4000)")
    train.add_argument(
        "--val-frames", type=int, default=800, help="validation frames (default 800)"
    )
    train.add_argument("--epochs", type=int, default=15, help="epochs (default 15)")
    train.add_argument(
        "--out",
        default="models/head_detector.pt",
        help="weights file to write (default models/head_detector.pt, relative to the current "
        "folder: run from the repository root, the defaults rewrite the shipped weights, as "
        "they were made)",
    )
    train.add_argument(
        "--report",
        default="out/train_detector",
        metavar="DIR",
        help="folder for learning_curves.png and training_metrics.json",
    )
    train.add_argument(
        "--data-cache", metavar="DIR", help="keep the generated frames here and reuse them"
    )
    train.add_argument(
        "--threads",
        type=int,
        metavar="N",
        default=1,
        help="torch intra-op threads (default 1). The weights are reproducible for a seed, "
        "data, torch version and thread count; the shipped weights were made with the "
        "defaults (seed 0, 4000 frames, 800 validation frames, 15 epochs, 1 thread) and "
        "record them in their metadata",
    )
    train.add_argument(
        "--checkpoint",
        metavar="FILE",
        help="save the run here after every epoch and resume from it when it exists (an "
        "interrupted run then ends with the same weights)",
    )
    train.add_argument(
        "--heldout-frames",
        type=int,
        default=500,
        metavar="N",
        help="after training, score the weights on the validation frames and on N frames of "
        "the held-out scene family (never used for training; 0: skip); written to "
        "families.json in --report and to the weights' metadata (default 500)",
    )
    train.add_argument("--quiet", action="store_true", help="no progress bar")
    train.set_defaults(func=cmd_train_detector)

    validate = sub.add_parser(
        "validate-detector",
        help="score detector weights on both scene families (training and held-out)",
        description="Score head-detector weights on the training family's validation frames "
        "(data seed SEED * 1000 + 2) and on frames of the held-out family (its own bodies, "
        "noise and clutter, never used for training): precision, recall and detections on "
        "the robot, per score threshold, into DIR/families.json and DIR/families_table.md.",
    )
    validate.add_argument(
        "--weights",
        default="package://barrierless/head_detector.pt",
        help="weights file: a path or package://barrierless/<file> (default the shipped weights)",
    )
    validate.add_argument(
        "--seed",
        type=int,
        default=0,
        help="the training seed whose validation frames are scored (data seed SEED * 1000 + 2; "
        "default 0)",
    )
    validate.add_argument(
        "--val-frames", type=int, default=1000, help="training-family frames (default 1000)"
    )
    validate.add_argument(
        "--heldout-frames", type=int, default=500, help="held-out frames (default 500)"
    )
    validate.add_argument(
        "--threads", type=int, metavar="N", help="torch threads (default: torch's own choice)"
    )
    validate.add_argument(
        "--report", default="out/validate_detector", metavar="DIR", help="output folder"
    )
    validate.add_argument(
        "--write-metadata",
        action="store_true",
        help="also record the result in the weights file (as train-detector does)",
    )
    validate.add_argument("--quiet", action="store_true", help="no progress bar")
    validate.set_defaults(func=cmd_validate_detector)

    perceive = sub.add_parser(
        "perceive",
        help="run detector, tracker, estimator and zones on recorded depth frames",
        description="Run the perception chain on a folder of 16-bit PNG depth frames "
        "(millimetres, sorted by name) with a camera file in Drake's CameraConfig YAML form "
        "(width, height, focal, center_x, center_y, fps, X_PB = camera pose in the robot base "
        "frame). Writes DIR/tracks.csv: frame,track_id,x_m,y_m,height_m,zone,predicted. "
        "Unreadable frames or frames of the wrong dtype or size are reported and skipped.",
    )
    perceive.add_argument(
        "--frames", required=True, metavar="DIR", help="folder of *.png depth frames"
    )
    perceive.add_argument("--camera", required=True, metavar="FILE", help="CameraConfig YAML file")
    perceive.add_argument("--out", required=True, metavar="DIR", help="output folder")
    perceive.add_argument(
        "--base-height",
        type=float,
        default=0.75,
        metavar="M",
        help="height of the robot base above the floor, m (default 0.75: the table); "
        "height_m in tracks.csv is measured from the floor",
    )
    perceive.add_argument(
        "--joints",
        metavar="FILE",
        help="CSV of the arm's joint positions per frame, header file,q0,q1,q2,q3,q4,q5 (the "
        "PNG's name, radians base to wrist 3): runs the robot self-filter, which drops "
        "detections on the arm or gripper of the scenario's cell model (without it, a "
        "detection on the arm is reported as a head)",
    )
    _add_scenario_args(perceive, default=None)
    perceive.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_threads_arg(perceive)
    perceive.set_defaults(func=cmd_perceive)

    evaluate = sub.add_parser(
        "evaluate",
        help="the paper's experiments: zone classification (zones), reaction and stop times "
        "(timing)",
        description="evaluate timing: the paper's reaction time (zone change between green and "
        "yellow -> speed command -> joint speed) and stop time (red signal -> standstill), with "
        "--people 1,2 and --changes N, stage by stage from the person's true boundary crossing "
        "(capture wait, processing, supervisor cycle, robot); writes DIR/timing.json and prints "
        "the table beside the paper's 35.6 / 53.5 ms and 63.7 / 76.2 ms (the paper's cell: "
        "--scenario one_camera). evaluate zones: simulate a synthetic recording (1 to 3 operators walking "
        "through all zones under the camera, drawn from SEED) with the rendered perception "
        "chain and score it against the scene's ground truth: per-zone accuracy, precision, "
        "recall and F-score beside the paper's Table IV, detector precision/recall, MOTA, IDF1 "
        "and head position error. With --recordings N, seeds SEED .. SEED+N-1 are pooled, with "
        "95 % lower confidence bounds taking the frames as independent and, the ones to "
        "quote, taking the recordings as clusters (a person's frames are alike); each recording is kept in DIR/recordings/, so an "
        "interrupted run resumes, and a second process given the same DIR and a later SEED "
        "shares the work. The paper's experiment (one camera, SORT): --scenario one_camera. A "
        "scenario with several cameras (the default cell, or cameras: [...]) is evaluated on "
        "the fused chain: operators walk all round the robot, from "
        "one camera's view into the next; the zone table is given fused and per camera (each "
        "camera's detections and its own tracks against the heads in its view), with MOTA, IDF1 "
        "and the identity switches at hand-overs between cameras (DIR/fused_table.md, "
        "DIR/fused_metrics.json).",
    )
    evaluate.add_argument("experiment", choices=["zones", "timing"])
    evaluate.add_argument(
        "--people",
        default="1,2",
        help="timing: head counts to run, e.g. 1,2 (the second person stands in green, in view)",
    )
    evaluate.add_argument(
        "--changes",
        type=int,
        default=20,
        help="timing: zone changes between green and yellow, and red entries (default 20)",
    )
    evaluate.add_argument(
        "--perception",
        choices=["ground_truth", "rendered", "surrogate"],
        help="timing: perception to run with (default: the scenario's)",
    )
    evaluate.add_argument(
        "--frames", type=int, default=900, help="zones: camera frames a recording (default 900)"
    )
    evaluate.add_argument(
        "--seed", type=int, default=100, help="zones: recording seed, the first one (default 100)"
    )
    evaluate.add_argument(
        "--recordings",
        type=int,
        default=1,
        metavar="N",
        help="zones: recordings to pool, seeds SEED .. SEED+N-1 (default 1)",
    )
    evaluate.add_argument("--out", required=True, metavar="DIR", help="output folder")
    evaluate.add_argument(
        "--family",
        choices=["training", "heldout", "heldout_noise"],
        default="training",
        help="zones: how the camera sees the operators: 'training' the cell's cylinder-and-sphere "
        "operators (the kind the detector was trained on), 'heldout' the held-out family's "
        "anthropometric mesh bodies, never used for training, through the cell's Kinect error "
        "model, 'heldout_noise' those bodies through the held-out family's own depth errors "
        "(sharing no code with the training errors) (default training). Use one --out per "
        "family: the report is written there",
    )
    evaluate.add_argument(
        "--walks",
        choices=["halves", "crossing", "together", "crouching"],
        default="halves",
        help="zones on a cell with several cameras: how the operators walk, 'halves' each on "
        "his own side of the floor (x < 0 or x > 0), 'crossing' each all round the robot, so "
        "that people pass one another, 'together' two people as a pair all round the robot, "
        "side by side or one a little ahead, bodies 5-15 cm apart (a third alone in one "
        "recording in three), 'crouching' crossing walks in which people crouch at 2 targets "
        "in 5 for 2-4 s, heads down to 1.0-1.3 m (default halves)",
    )
    _add_scenario_args(evaluate, default=None)
    evaluate.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_threads_arg(evaluate)
    evaluate.set_defaults(func=cmd_evaluate, default_of=evaluate.get_default)

    add_verify_parser(sub)
    add_search_parsers(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 1 a failed file operation or a run that
    found no answer, 2 bad input, 130 interrupted)."""
    args = make_parser().parse_args(argv)
    try:
        status = args.func(args)
        # Into the pipe now, not at exit: a reader gone away is then caught below.
        sys.stdout.flush()
        return status
    except (ScenarioError, BlindCellError) as e:
        print(f"barrierless: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # The reader of the output went away (`| head`): nothing is wrong with the run. Python
        # would report the pipe again when it flushes stdout at exit; point it at /dev/null.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141  # 128 + SIGPIPE, as a shell reports a process its pipe closed on
    except OSError as e:  # a file the checks before the work could not foresee (a full disk)
        print(f"barrierless: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("barrierless: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
