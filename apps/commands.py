"""The commands that run or draw a cell: simulate, zones, risk, architecture, coverage."""

from __future__ import annotations

import dataclasses
import json
import pathlib
import shutil
import subprocess
import sys

from pydrake.geometry import Meshcat

from barrierless.apps.commands_common import (
    check_finite,
    check_threads,
    coverage_warning,
    load_scenario_args,
    note_unused_threads,
    prepare_detector,
    prepare_out_dir,
    refuse_a_run_folder,
)
from barrierless.scenario import ScenarioError, scenario_ssm
from barrierless.scenario_loading import (
    coverage_step_problem,
    load_scenario,
    resolve_scenario_path,
    validate_scenario,
)
from barrierless.ssm import PAPER_RISK_ASSESSMENT, required_performance_level


def cmd_zones(args) -> int:
    scenario = load_scenario_args(args)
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
    if result["reach_margin_m"] < 0:
        print(
            f"  WARNING: S_a lies {-result['reach_margin_m'] * 1000:.1f} mm inside the robot's "
            "reach: a person the cell sees in yellow can be within reach of the arm"
        )
    s, f, a = PAPER_RISK_ASSESSMENT
    print(
        f"  ISO 13849 risk graph for the paper's assessment {s}/{f}/{a}: "
        f"PL{required_performance_level(s, f, a)}"
    )
    return 0


def cmd_risk(args) -> int:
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


def cmd_simulate(args) -> int:
    check_threads(args.threads)  # whatever the perception (prepare_detector: rendered only)
    scenario = load_scenario_args(args)
    overrides = {}
    if args.mode is not None:
        overrides["mode"] = args.mode
    if args.duration is not None:
        overrides["duration"] = args.duration
    if overrides:
        scenario = dataclasses.replace(scenario, **overrides)
        validate_scenario(scenario, source="command line")
    if scenario.perception == "rendered":
        prepare_detector(args, scenario)
    else:
        note_unused_threads(args, f"this scenario's perception is {scenario.perception!r}")
    name = resolve_scenario_path(args.scenario).stem if args.scenario else "defaults"
    out = prepare_out_dir(args.out if args.out else pathlib.Path("out") / name)

    # Deferred: the cell's modules take seconds to import; `zones`, `risk` and `--help` do
    # not need them.
    from barrierless.diagrams.simulate import simulate
    from barrierless.verification.report import write_report

    refuse_a_run_folder(out)

    # Safe by construction: a cell with blind regions people can reach is refused, unless the
    # scenario says it is an experiment; then every report says so first.
    warning = coverage_warning(scenario, name)

    meshcat = None
    if not args.no_replay or args.meshcat:
        meshcat = Meshcat()
        if args.meshcat:
            print(f"Meshcat live view: {meshcat.web_url()}", file=sys.stderr)
    log = simulate(
        scenario=scenario, meshcat=meshcat, progress=not args.quiet, partial_on_interrupt=True
    )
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


def cmd_architecture(args) -> int:
    # Deferred: building the cell imports the cell's modules (seconds).
    from barrierless.diagrams.architecture import architecture_dot
    from barrierless.diagrams.cell import build_cell

    scenario = load_scenario(None, scenario_text="{perception: rendered}")
    out = prepare_out_dir(args.out)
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
    drawn = subprocess.run(
        [dot, "-Tpng", "-Gdpi=110", str(dot_file), "-o", str(png)], capture_output=True, text=True
    )
    if drawn.returncode != 0:
        reason = (drawn.stderr.strip().splitlines() or [f"exit status {drawn.returncode}"])[0]
        print(
            f"barrierless: error: Graphviz's `dot` ({dot}) could not draw architecture.png: "
            f"{reason}",
            file=sys.stderr,
        )
        return 1
    print(f"wrote {png}")
    return 0


# The highest head `coverage --heights` checks, m (the tallest people stand about 2.1 m).
_MAX_HEAD_HEIGHT_M = 3.0
# The most head heights `coverage --heights` checks (a few dozen cover 1.0-1.95 m in 5 cm).
MAX_COVERAGE_HEIGHTS = 200


def cmd_coverage(args) -> int:
    import numpy as np

    # Deferred: the cell's modules take seconds to import.
    from barrierless.verification.coverage import compute_coverage, write_coverage

    scenario = load_scenario_args(args)
    low, high, step = args.heights
    if not (
        all(map(np.isfinite, args.heights)) and 0 < low <= high <= _MAX_HEAD_HEIGHT_M and step > 0
    ):
        raise ScenarioError(
            "command line",
            "--heights",
            list(args.heights),
            f"need 0 < LOW <= HIGH <= {_MAX_HEAD_HEIGHT_M:g} and STEP > 0 (metres)",
        )
    check_finite(args.grid, "--grid", positive=True)
    head_radius = scenario.perception_config.head_radius
    for option, value, limit in (("grid", args.grid, head_radius), ("heights STEP", step, None)):
        problem = coverage_step_problem(value, limit)
        if problem:
            raise ScenarioError("command line", option, value, problem)
    if (high - low) / step + 1 > MAX_COVERAGE_HEIGHTS:
        raise ScenarioError(
            "command line",
            "heights",
            list(args.heights),
            f"asks for more than {MAX_COVERAGE_HEIGHTS} heights",
        )
    out = prepare_out_dir(args.out)
    heights = np.round(np.arange(low, high + 1e-9, step), 4)
    result = compute_coverage(scenario, heights_m=heights, grid_step_m=args.grid)
    summary = write_coverage(result, out)
    print(
        f"protective area: radius {summary['protective_radius_m']:.3f} m around the base; "
        f"cameras: {', '.join(summary['cameras'])}"
    )
    for entry in summary["heights"]:
        print(
            f"  head height {entry['head_height_m']:.2f} m: {entry['covered_fraction']:6.1%} "
            f"covered ({entry['covered_fraction_reachable']:6.1%} of where people can stand), "
            f"{entry['blind_area_m2']:.2f} m^2 blind"
        )
    if summary["fully_covered"]:
        verdict = "fully covered"
    elif not summary["has_holes"]:
        verdict = (
            "covered wherever people can reach (its blind regions lie behind guards or over "
            "the cell's furniture, where nobody stands)"
        )
    else:
        verdict = "NOT covered: people can reach blind regions (holes)"
    print(f"the protective area is {verdict}; wrote {out}/coverage.json, coverage.png")
    return 0
