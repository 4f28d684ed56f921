"""The `barrierless` command: simulate the cell, compute SSM zones, read the risk graph."""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

DEFAULT_SCENARIO = "two_operators"

_EPILOG = """\
examples:
  barrierless simulate --scenario two_operators --out out/two_operators
  barrierless simulate --scenario my_cell.yaml --scenario_text "{duration: 5}" --out out/mine
  barrierless zones --json
  barrierless zones --scenario_text "{ssm: {stop_time: 0.25}}"
  barrierless risk --severity S1 --frequency F2 --avoidance P2

Scenarios are YAML files of the Scenario schema (barrierless/core/scenario.py); the shipped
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
    from barrierless.scenario import load_scenario

    return load_scenario(args.scenario, scenario_text=args.scenario_text)


def _cmd_zones(args) -> int:
    from barrierless.scenario import scenario_ssm
    from barrierless.ssm import PAPER_RISK_ASSESSMENT, required_performance_level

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
    from barrierless.ssm import required_performance_level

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
    import dataclasses

    from barrierless.scenario import resolve_scenario_path, validate_scenario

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

    from barrierless.diagrams.simulate import simulate
    from barrierless.verification.report import write_report

    meshcat = None
    if not args.no_replay or args.meshcat:
        from pydrake.geometry import Meshcat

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
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 2 bad input, 130 interrupted)."""
    from barrierless.scenario import ScenarioError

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
