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

from barrierless.apps.falsify import add_search_parsers
from barrierless.apps.verify import add_verify_parser
from barrierless.models import MODELS_DIR
from barrierless.scenario import MODES, ScenarioError, scenario_ssm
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
  barrierless verify --scenario two_operators --perception ground_truth --arm kinematic \
      --trials 3000 --seed 1 --out out/verify --workers 2
  barrierless verify --replay out/verify 17

Scenarios are YAML files of the Scenario schema (core/scenario.py); the shipped
ones live in models/scenarios/ and can be named without their path.
"""


def _add_scenario_args(parser: argparse.ArgumentParser, *, default: str | None) -> None:
    parser.add_argument(
        "--scenario",
        default=default,
        metavar="NAME_OR_FILE",
        help="a shipped scenario name (one_operator, two_operators, worst_case_approach, fenced_cell) or a "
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

    # Safe by construction: a cell with blind regions people can reach is refused, unless the
    # scenario says it is an experiment; then every report says so first.
    from barrierless.verification.coverage import coverage_verdict
    from barrierless.verification.report import write_report

    verdict = coverage_verdict(scenario, source=name)
    warning = ""
    if verdict and not scenario.coverage.allow_blind_regions:
        print(f"barrierless: error: {verdict}", file=sys.stderr)
        return 2
    if verdict:
        warning = f"RUN WITH BLIND REGIONS (coverage.allow_blind_regions): {verdict}"
        print(warning)

    meshcat = None
    if not args.no_replay or args.meshcat:
        meshcat = Meshcat()
        if args.meshcat:
            print(f"Meshcat live view: {meshcat.web_url()}", file=sys.stderr)
    log = simulate(scenario=scenario, meshcat=meshcat, progress=not args.quiet)
    log.scenario_name = name
    summary = write_report(log, out, meshcat=None if args.no_replay else meshcat, warning=warning)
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


def _cmd_coverage(args) -> int:
    import numpy as np

    # Deferred: the cell's modules take seconds to import.
    from barrierless.verification.coverage import compute_coverage, write_coverage

    scenario = _load(args)
    low, high, step = args.heights
    if not 0 < low <= high or not step > 0:
        print(
            f"barrierless: error: --heights {low} {high} {step}: need 0 < LOW <= HIGH, STEP > 0",
            file=sys.stderr,
        )
        return 2
    heights = np.round(np.arange(low, high + 1e-9, step), 4)
    result = compute_coverage(scenario, heights_m=heights, grid_step_m=args.grid)
    out = pathlib.Path(args.out)
    summary = write_coverage(result, out)
    print(
        f"protective area: radius {summary['protective_radius_m']:.3f} m around the base; "
        f"cameras: {', '.join(summary['cameras'])}"
    )
    for entry in summary["heights"]:
        print(
            f"  head height {entry['head_height_m']:.2f} m: {entry['covered_fraction']:6.1%} "
            f"covered, {entry['blind_area_m2']:.2f} m^2 blind"
        )
    if summary["fully_covered"]:
        verdict = "fully covered"
    elif not summary["has_holes"]:
        verdict = "covered wherever people can reach (its blind regions lie behind guards)"
    else:
        verdict = "NOT covered: people can reach blind regions (holes)"
    print(f"the protective area is {verdict}; wrote {out}/coverage.json, coverage.png")
    return 0


def _cmd_fit_surrogate(args) -> int:
    from barrierless.apps.fit_surrogate import fit_surrogate_command

    try:
        result = fit_surrogate_command(
            folders=args.recordings, out=pathlib.Path(args.out), scenario=_load(args)
        )
    except ValueError as error:
        print(f"barrierless: error: {error}", file=sys.stderr)
        return 2
    stats = result["statistics"]
    print(
        f"fitted on {result['recordings']} recordings, {result['frames']} frames, "
        f"{result['heads']} frame-head pairs; wrote {args.out}"
    )
    print("detection probability (rows: visible share bins, columns: px from the depth edge):")
    print(f"  visible share edges {list(stats.visibility_edges)}")
    print(f"  border edges px     {list(stats.border_edges_px)}")
    for row in stats.detection_probability:
        print("  " + " ".join(f"{p:.3f}" for p in row))
    bias = stats.horizontal_bias_m
    sigma = [stats.horizontal_covariance_m2[k][k] ** 0.5 for k in range(2)]
    print(
        f"horizontal error: bias ({bias[0] * 1000:.1f}, {bias[1] * 1000:.1f}) mm, "
        f"sigma ({sigma[0] * 1000:.1f}, {sigma[1] * 1000:.1f}) mm"
    )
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


def _cmd_evaluate_timing(args) -> int:
    from barrierless.apps.timing import run_timing, timing_table  # deferred: the simulator

    try:
        people = [int(p) for p in args.people.split(",")]
    except ValueError:
        raise ScenarioError("command line", "people", args.people, "must be e.g. 1,2") from None
    for count in people:
        if count not in (1, 2):
            raise ScenarioError("command line", "people", args.people, "each must be 1 or 2")
    if args.changes < 2 or args.changes % 2:
        raise ScenarioError("command line", "changes", args.changes, "must be even and >= 2")
    base = _load(args)
    report = run_timing(
        base,
        people=people,
        changes=args.changes,
        perception=args.perception or base.perception,
        out=pathlib.Path(args.out),
    )
    print(f"perception: {report['perception']}")
    print(timing_table(report), end="")
    print(f"report: {args.out}/timing.json")
    return 0


def _cmd_evaluate(args) -> int:
    if args.experiment == "timing":
        return _cmd_evaluate_timing(args)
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
        recordings.append(
            recording_cached(
                scenario, out / "recordings" / f"seed_{seed}.json", progress=not args.quiet
            )
        )
    metrics = evaluate_recordings(recordings, seeds)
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
        f"{len(seeds)} recording(s) (seeds {seeds[0]}..{seeds[-1]}), {metrics['frames']} frames, "
        f"{metrics['pairs']} frame-operator pairs; report in {out}/"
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
    sim.add_argument(
        "--mode",
        choices=list(MODES),
        help="operation mode (overrides the scenario): static (the paper's first: red stops), "
        "dynamic (the paper's dynamic zones: red slows to 25 %%, a stop within 200 mm of the "
        "elbow or wrist) or dynamic_iso (a stop inside each link's ISO/TS 15066 distance)",
    )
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
    coverage.set_defaults(func=_cmd_coverage)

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
    fit.set_defaults(func=_cmd_fit_surrogate)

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
    train.add_argument("--quiet", action="store_true", help="no progress bar")
    train.set_defaults(func=_cmd_train_detector)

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
        help="the paper's experiments: zone classification (zones), reaction and stop times "
        "(timing)",
        description="evaluate timing: the paper's reaction time (zone change between green and "
        "yellow -> speed command -> joint speed) and stop time (red signal -> standstill), with "
        "--people 1,2 and --changes N, stage by stage from the person's true boundary crossing "
        "(capture wait, processing, supervisor cycle, robot); writes DIR/timing.json and prints "
        "the table beside the paper's 35.6 / 53.5 ms and 63.7 / 76.2 ms. evaluate zones: simulate a synthetic recording (1 to 3 operators walking "
        "through all zones under the camera, drawn from SEED) with the rendered perception "
        "chain and score it against the scene's ground truth: per-zone accuracy, precision, "
        "recall and F-score beside the paper's Table IV, detector precision/recall, MOTA, IDF1 "
        "and head position error. With --recordings N, seeds SEED .. SEED+N-1 are pooled (and "
        "95 % lower confidence bounds given); each recording is kept in DIR/recordings/, so an "
        "interrupted run resumes, and a second process given the same DIR and a later SEED "
        "shares the work.",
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
    _add_scenario_args(evaluate, default=None)
    evaluate.add_argument("--quiet", action="store_true", help="no progress bar")
    evaluate.set_defaults(func=_cmd_evaluate)

    add_verify_parser(sub)
    add_search_parsers(sub)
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
