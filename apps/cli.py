"""The `barrierless` command: simulate the cell, compute SSM zones, read the risk graph."""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import shutil
import subprocess
import sys

from pydrake.geometry import Meshcat

from barrierless.scenario import ScenarioError, scenario_ssm
from barrierless.scenario_loading import load_scenario, resolve_scenario_path, validate_scenario
from barrierless.ssm import PAPER_RISK_ASSESSMENT, required_performance_level

DEFAULT_SCENARIO = "two_operators"

_EPILOG = """\
examples:
  barrierless simulate --scenario two_operators --out out/two_operators
  barrierless simulate --scenario my_cell.yaml --scenario_text "{duration: 5}" --out out/mine
  barrierless zones --json
  barrierless zones --scenario_text "{ssm: {stop_time: 0.25}}"
  barrierless risk --severity S1 --frequency F2 --avoidance P2

Scenarios are YAML files of the Scenario schema (core/scenario.py); the shipped
ones live in models/scenarios/ and can be named without their path.
"""


def _add_scenario_args(parser: argparse.ArgumentParser, *, default: str | None) -> None:
    parser.add_argument(
        "--scenario",
        default=default,
        metavar="NAME_OR_FILE",
        help="a shipped scenario name (one_operator, two_operators, worst_case_approach) or a "
        f"YAML file (default: {default or 'the built-in defaults'})",
    )
    parser.add_argument(
        "--scenario_text",
        default="",
        metavar="YAML",
        help='YAML that overrides fields of the scenario, e.g. "{duration: 5, ssm: {stop_time: 0.3}}"',
    )


def _load(args):
    return load_scenario(args.scenario, scenario_text=args.scenario_text)


def _cmd_zones(args) -> int:
    scenario = _load(args)
    result = scenario_ssm(scenario).as_dict()
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    p = scenario.ssm
    print("Speed and Separation Monitoring (ISO/TS 15066, 1-D form)")
    print(
        f"  v_h = {p.human_speed * 1000:.1f} mm/s   v_r = {p.robot_speed * 1000:.1f} mm/s   "
        f"T_r = {p.reaction_time * 1000:.1f} ms   T_s = {p.stop_time * 1000:.1f} ms"
    )
    print(
        f"  C = {p.intrusion_distance * 1000:.1f} mm   Z_d = {p.operator_position_uncertainty * 1000:.1f} mm   "
        f"Z_r = {p.robot_position_uncertainty * 1000:.1f} mm"
    )
    print(
        f"  S_h = {result['S_h_m'] * 1000:.1f} mm   S_r = {result['S_r_m'] * 1000:.1f} mm   "
        f"S_s = {result['S_s_m'] * 1000:.1f} mm"
    )
    print(f"  red    : S <= S_a = {result['S_a_m'] * 1000:.2f} mm")
    print(
        f"  yellow : S_a < S <= S_b = {result['S_b_m'] * 1000:.2f} mm (clearance {p.clearance * 1000:.1f} mm)"
    )
    print(f"  green  : S > {result['S_b_m'] * 1000:.2f} mm")
    print(
        f"  reach with gripper {p.robot_reach * 1000:.1f} mm -> margin {result['reach_margin_m'] * 1000:.2f} mm, "
        f"t_collision = {result['t_collision_s'] * 1000:.2f} ms"
    )
    s, f, a = PAPER_RISK_ASSESSMENT
    print(
        f"  ISO 13849 risk graph for the paper's assessment {s}/{f}/{a}: "
        f"PL{required_performance_level(s, f, a)}"
    )
    return 0


def _cmd_risk(args) -> int:
    level = required_performance_level(args.severity, args.frequency, args.avoidance)
    if args.json:
        print(
            json.dumps(
                {
                    "severity": args.severity,
                    "frequency": args.frequency,
                    "avoidance": args.avoidance,
                    "performance_level": level,
                }
            )
        )
    else:
        print(f"{args.severity}/{args.frequency}/{args.avoidance} -> PL{level}")
    return 0


def _cmd_simulate(args) -> int:
    scenario = _load(args)
    overrides = {}
    if args.mode is not None:
        overrides["mode"] = args.mode
    if args.duration is not None:
        overrides["duration"] = args.duration
    if overrides:
        scenario = dataclasses.replace(scenario, **overrides)
        validate_scenario(scenario, source="command line")
    name = resolve_scenario_path(args.scenario).stem if args.scenario else "defaults"
    out = pathlib.Path(args.out) if args.out else pathlib.Path("out") / name

    # Deferred: the cell's modules take seconds to import; `zones`, `risk` and `--help` do
    # not need them.
    from barrierless.diagrams.simulate import simulate
    from barrierless.verification.report import write_report

    meshcat = None
    if not args.no_replay or args.meshcat:
        meshcat = Meshcat()
        if args.meshcat:
            print(f"Meshcat live view: {meshcat.web_url()}", file=sys.stderr)
    log = simulate(scenario=scenario, meshcat=meshcat, progress=not args.quiet)
    log.scenario_name = name
    summary = write_report(log, out, meshcat=None if args.no_replay else meshcat)
    state = "INTERRUPTED after" if log.interrupted else "simulated"
    print(
        f"{name}: {state} {summary['duration_s']:.2f} s in {log.wall_s:.1f} s "
        f"({summary['real_time_factor']:.1f}x real time)"
    )
    print(
        f"  min separation {summary['min_separation_m']:.3f} m, contact: {summary['contact']}, "
        f"stops: {summary['stops']}, mean speed scale {summary['mean_speed_scale']:.2f}"
    )
    tz = summary["time_in_zone_s"]
    print(
        f"  time with the closest operator in green/yellow/red: "
        f"{tz['green']:.2f} / {tz['yellow']:.2f} / {tz['red']:.2f} s"
    )
    print(
        f"  report: {out}/summary.json, separation.png, speed_scale.png"
        + ("" if args.no_replay else ", replay.html")
    )
    if args.meshcat and sys.stdin.isatty():
        try:
            input("Meshcat is still serving; press Enter to quit. ")
        except (EOFError, KeyboardInterrupt):
            pass
    return 130 if log.interrupted else 0


def _cmd_architecture(args) -> int:
    # Deferred: building the cell imports the cell's modules (seconds).
    from barrierless.diagrams.architecture import architecture_dot
    from barrierless.diagrams.cell import build_cell

    scenario = load_scenario(None, scenario_text="{perception: rendered}")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    dot_file = out / "architecture.dot"
    dot_file.write_text(architecture_dot(build_cell(scenario)))
    print(f"wrote {dot_file}")
    dot = shutil.which("dot")
    if dot is None:
        print(
            "barrierless: error: Graphviz's `dot` is not installed, so architecture.png was not "
            "drawn (Debian: apt-get install graphviz)",
            file=sys.stderr,
        )
        return 1
    png = out / "architecture.png"
    subprocess.run([dot, "-Tpng", "-Gdpi=110", str(dot_file), "-o", str(png)], check=True)
    print(f"wrote {png}")
    return 0


def _cmd_train_detector(args) -> int:
    from barrierless.learning.training import train_detector  # deferred: torch

    if args.threads is not None and args.threads < 1:
        raise ScenarioError("command line", "threads", args.threads, "must be >= 1")
    metrics = train_detector(
        seed=args.seed,
        num_train=args.frames,
        num_val=args.val_frames,
        epochs=args.epochs,
        out=pathlib.Path(args.out),
        report_dir=pathlib.Path(args.report),
        data_cache=pathlib.Path(args.data_cache) if args.data_cache else None,
        progress=not args.quiet,
        num_threads=args.threads,
        checkpoint=pathlib.Path(args.checkpoint) if args.checkpoint else None,
    )
    print(json.dumps(metrics, indent=2, default=str))
    if args.heldout_frames > 0:
        _validate_families(args, weights=pathlib.Path(args.out), write_metadata=True)
    return 0


def _validate_families(args, *, weights: pathlib.Path, write_metadata: bool) -> dict:
    """Scores `weights` on both scene families into args.report (families.json,
    families_table.md) and, with write_metadata, into the weights file's metadata."""
    from barrierless.learning.validation import families_table, validate_families

    families = validate_families(
        weights,
        seed=args.seed,
        num_val=args.val_frames,
        num_heldout=args.heldout_frames,
        num_threads=args.threads,
        progress=not args.quiet,
    )
    report = pathlib.Path(args.report)
    report.mkdir(parents=True, exist_ok=True)
    (report / "families.json").write_text(json.dumps(families, indent=2) + "\n")
    (report / "families_table.md").write_text(families_table(families))
    if write_metadata:
        import torch  # deferred: torch

        data = torch.load(weights, map_location="cpu", weights_only=True)
        data["validation_families"] = json.loads(json.dumps(families))
        torch.save(data, weights)
    print(families_table(families), end="")
    return families


def _cmd_validate_detector(args) -> int:
    from barrierless.models import resolve_weights_path

    for name in ("val_frames", "heldout_frames"):
        if getattr(args, name) < 1:
            raise ScenarioError("command line", name, getattr(args, name), "must be >= 1")
    _validate_families(
        args, weights=resolve_weights_path(args.weights), write_metadata=args.write_metadata
    )
    return 0


def _cmd_perceive(args) -> int:
    from barrierless.apps.perceive import perceive_folder  # deferred: torch

    scenario = _load(args)
    summary = perceive_folder(
        frames_dir=pathlib.Path(args.frames),
        camera_file=pathlib.Path(args.camera),
        out_dir=pathlib.Path(args.out),
        ssm=scenario_ssm(scenario),
        config=scenario.perception_config,
        base_height=args.base_height,
        progress=not args.quiet,
    )
    for skip in summary["skipped"]:
        print(f"skipped frame {skip['frame']} ({skip['file']}): {skip['reason']}", file=sys.stderr)
    per_zone = ", ".join(f"{zone} {n}" for zone, n in summary["rows_per_zone"].items())
    stages = ", ".join(f"{stage} {ms:.1f}" for stage, ms in summary["median_ms"].items())
    print(
        f"{summary['processed']} of {summary['frames']} frames processed, "
        f"{len(summary['skipped'])} skipped; {summary['tracks']} tracks"
    )
    print(f"  track rows per zone: {per_zone}")
    print(f"  median ms per frame: {stages}")
    print(f"  wrote {summary['tracks_csv']}")
    return 0


def _cmd_evaluate(args) -> int:
    # Deferred: torch and the simulator.
    from barrierless.systems.head_detector import HeadDetectorModel
    from barrierless.verification.perception_eval import (
        evaluate_recordings,
        make_evaluation_scenario,
        markdown_table,
        recording_cached,
        write_zone_report,
    )

    if args.frames < 1:
        raise ScenarioError("command line", "frames", args.frames, "must be >= 1")
    if args.recordings < 1:
        raise ScenarioError("command line", "recordings", args.recordings, "must be >= 1")
    base = _load(args) if args.scenario or args.scenario_text else None
    seeds = list(range(args.seed, args.seed + args.recordings))
    scenarios = [make_evaluation_scenario(seed=s, frames=args.frames, base=base) for s in seeds]
    weights = scenarios[0].perception_config.detector.weights
    used = HeadDetectorModel.load(weights).metadata.get("training", {}).get("data_seeds", {})
    for seed in seeds:
        if seed in set(used.values()):
            raise ScenarioError(
                "command line", "seed", seed, f"was used to train the detector {weights} ({used})"
            )
    out = pathlib.Path(args.out)
    recordings = []
    for k, (seed, scenario) in enumerate(zip(seeds, scenarios, strict=True)):
        if len(seeds) > 1 and not args.quiet:
            print(
                f"recording {k + 1}/{len(seeds)}: seed {seed}, {len(scenario.operators)} operators"
            )
        prefix = "" if args.family == "training" else f"{args.family}_"
        recordings.append(
            recording_cached(
                scenario,
                out / "recordings" / f"{prefix}seed_{seed}.json",
                progress=not args.quiet,
                family=args.family,
            )
        )
    metrics = {"family": args.family, **evaluate_recordings(recordings, seeds)}
    write_zone_report(metrics, out, scenario=scenarios[0])
    print(markdown_table(metrics), end="")
    d, t, e = metrics["detector"], metrics["tracking"], metrics["head_position_error_m"]
    print(f"detector: precision {100 * d['precision']:.2f} %, recall {100 * d['recall']:.2f} %")
    print(
        f"tracking: MOTA {100 * t['mota']:.2f} %, IDF1 {100 * t['idf1']:.2f} %, "
        f"{t['id_switches']} identity switches"
    )
    print(
        f"head position error: mean {100 * e['mean']:.2f} cm, 95th percentile {100 * e['p95']:.2f} cm"
    )
    print(
        f"{len(seeds)} recording(s) (seeds {seeds[0]}..{seeds[-1]}, {args.family} family), "
        f"{metrics['frames']} frames, {metrics['pairs']} frame-operator pairs; report in {out}/"
    )
    return 0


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
    sim.add_argument("--mode", choices=["static"], help="operation mode (overrides the scenario)")
    sim.add_argument(
        "--duration", type=float, metavar="S", help="simulated seconds (overrides the scenario)"
    )
    sim.add_argument("--out", metavar="DIR", help="report folder (default: out/<scenario name>)")
    sim.add_argument("--meshcat", action="store_true", help="serve the live 3-D view on localhost")
    sim.add_argument("--no-replay", action="store_true", help="skip replay.html (faster)")
    sim.add_argument("--quiet", action="store_true", help="no progress bar")
    sim.set_defaults(func=_cmd_simulate)

    architecture = sub.add_parser(
        "architecture",
        help="draw the cell's station / safety controller / judge split from the built Diagram",
        description="Build the default cell with the rendered camera chain, read the ports of "
        "its station and safety controller and the connections between them, and write "
        "DIR/architecture.dot and DIR/architecture.png (needs Graphviz's dot). The README's "
        "figure is docs/architecture.png; a test keeps docs/architecture.dot in sync.",
    )
    architecture.add_argument("--out", default="docs", metavar="DIR", help="folder (default docs)")
    architecture.set_defaults(func=_cmd_architecture)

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
    zones.set_defaults(func=_cmd_zones)

    risk = sub.add_parser(
        "risk",
        help="read the ISO 13849-1 risk graph",
        description="Required performance level PL_r from severity (S1 slight / S2 serious), "
        "frequency of exposure (F1 rare / F2 frequent) and possibility of avoidance "
        "(P1 possible / P2 scarcely possible).",
    )
    risk.add_argument("--severity", choices=["S1", "S2"], required=True)
    risk.add_argument("--frequency", choices=["F1", "F2"], required=True)
    risk.add_argument("--avoidance", choices=["P1", "P2"], required=True)
    risk.add_argument("--json", action="store_true")
    risk.set_defaults(func=_cmd_risk)

    train = sub.add_parser(
        "train-detector",
        help="regenerate the training frames and retrain the CNN head detector",
        description="Render randomized overhead depth frames with the cell's own camera model, "
        "train the head detector from SEED (reproducibly, on the CPU) and write the weights, "
        "per-epoch metrics and a PNG of the learning curves.",
    )
    train.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    train.add_argument("--frames", type=int, default=6000, help="training frames (default 6000)")
    train.add_argument(
        "--val-frames", type=int, default=1000, help="validation frames (default 1000)"
    )
    train.add_argument("--epochs", type=int, default=30, help="epochs (default 30)")
    train.add_argument("--out", default="models/head_detector.pt", help="weights file to write")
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
        help="torch intra-op threads (default: torch's, one per core). The weights are "
        "reproducible for a seed, data, torch version and thread count; the shipped weights "
        "record theirs in their metadata",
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
    train.set_defaults(func=_cmd_train_detector)

    validate = sub.add_parser(
        "validate-detector",
        help="score detector weights on both scene families (training and held-out)",
        description="Score head-detector weights on the training family's validation frames "
        "(data seed SEED * 1000 + 2) and on frames of the held-out family (its own bodies, "
        "noise and clutter, never used for training): precision, recall and detections on "
        "the robot, per score threshold, into DIR/families.json and DIR/families_table.md.",
    )
    validate.add_argument(
        "--weights", default="package://barrierless/head_detector.pt", help="weights file"
    )
    validate.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    validate.add_argument(
        "--val-frames", type=int, default=1000, help="training-family frames (default 1000)"
    )
    validate.add_argument(
        "--heldout-frames", type=int, default=500, help="held-out frames (default 500)"
    )
    validate.add_argument("--threads", type=int, metavar="N", help="torch threads")
    validate.add_argument(
        "--report", default="out/validate_detector", metavar="DIR", help="output folder"
    )
    validate.add_argument(
        "--write-metadata",
        action="store_true",
        help="also record the result in the weights file (as train-detector does)",
    )
    validate.add_argument("--quiet", action="store_true", help="no progress bar")
    validate.set_defaults(func=_cmd_validate_detector)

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
    _add_scenario_args(perceive, default=None)
    perceive.add_argument("--quiet", action="store_true", help="no progress bar")
    perceive.set_defaults(func=_cmd_perceive)

    evaluate = sub.add_parser(
        "evaluate",
        help="the paper's experiments on synthetic recordings (evaluate zones)",
        description="evaluate zones: simulate a synthetic recording (1 to 3 operators walking "
        "through all zones under the camera, drawn from SEED) with the rendered perception "
        "chain and score it against the scene's ground truth: per-zone accuracy, precision, "
        "recall and F-score beside the paper's Table IV, detector precision/recall, MOTA, IDF1 "
        "and head position error. With --recordings N, seeds SEED .. SEED+N-1 are pooled (and "
        "95 % lower confidence bounds given); each recording is kept in DIR/recordings/, so an "
        "interrupted run resumes, and a second process given the same DIR and a later SEED "
        "shares the work.",
    )
    evaluate.add_argument("experiment", choices=["zones"])
    evaluate.add_argument("--frames", type=int, default=900, help="camera frames (default 900)")
    evaluate.add_argument(
        "--seed", type=int, default=100, help="recording seed, the first one (default 100)"
    )
    evaluate.add_argument(
        "--recordings",
        type=int,
        default=1,
        metavar="N",
        help="recordings to pool, seeds SEED .. SEED+N-1 (default 1)",
    )
    evaluate.add_argument("--out", required=True, metavar="DIR", help="output folder")
    evaluate.add_argument(
        "--family",
        choices=["training", "heldout"],
        default="training",
        help="how the camera sees the operators: 'training' the cell's cylinder-and-sphere "
        "operators (the kind the detector was trained on), 'heldout' the held-out family's "
        "anthropometric mesh bodies, never used for training (default training). Use one "
        "--out per family: the report is written there",
    )
    _add_scenario_args(evaluate, default=None)
    evaluate.add_argument("--quiet", action="store_true", help="no progress bar")
    evaluate.set_defaults(func=_cmd_evaluate)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 2 bad input, 130 interrupted)."""
    args = make_parser().parse_args(argv)
    try:
        return args.func(args)
    except ScenarioError as e:
        print(f"barrierless: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("barrierless: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
