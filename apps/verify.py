"""`barrierless verify`: Monte-Carlo verification of a cell, and the replay of one trial."""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import signal
import sys

from barrierless.apps.commands_common import (
    check_detector_weights,
    check_seed,
    check_surrogate_file,
    check_workers,
    coverage_warning,
    prepare_out_dir,
    refuse_unused_options,
    scenario_source,
)
from barrierless.scenario import MODES, ScenarioError
from barrierless.scenario_checks import duration_problem
from barrierless.scenario_loading import load_scenario, resolve_scenario_path, validate_scenario

# Perception values the command takes; "surrogate" is the perception surrogate of issue 9 (a
# Scenario.perception value of its own), passed through as a scenario override.
PERCEPTION_CHOICES = ("ground_truth", "rendered", "surrogate")

DESCRIPTION = """\
Monte-Carlo verification of the cell of a scenario. Trial INDEX of a run seeded SEED is drawn
from numpy.random.SeedSequence(SEED, spawn_key=(INDEX,)) alone (the scenario's verification
block says how: 1-3 operators, each walking the ISO 13855 worst case, a straight approach at
1.6 m/s toward the robot from a bearing over 360 deg, starting at a time uniform over the
routine's loop, stopping where the body meets the table; or a random walk with turns and
pauses), so every trial can be replayed, whatever the worker count. Each worker builds the
cell once and runs trial after trial on it.

Each trial is judged on its log: least 3-D operator-robot distance, contact, contact while the
arm moved, the ISO/TS 15066 property "separation < S_p(t) only at standstill" and the time from
red entry to standstill. Results go to DIR/trials.jsonl as trials finish; a run stopped by
Ctrl-C (or killed) goes on with --resume, losing and repeating nothing. At the end
DIR/verification.json holds the violations per property, the violation rate with its one-sided
95 % Clopper-Pearson upper bound, min-separation quantiles and the worst trials, each with the
command that replays it; plots: min_separation.png, violations_by_bearing.png,
violations_by_phase.png.

--replay DIR INDEX writes the simulate report of trial INDEX of the run in DIR (summary.json,
separation.png, speed_scale.png, log.npz, scenario.yaml, replay.html) to DIR/replay_INDEX/.

--compare DIR_A DIR_B compares two runs trial by trial: runs with the same seed and
verification block draw the same walkers for every index, so their verdicts pair up (another
code version, perception, zones or C). Per property: violated in both, in A only, in B only, and
McNemar's exact test; the least separation's paired differences B - A and their Wilcoxon test.
Written to DIR_B/compare_<DIR_A's name>.json as well.
"""

EPILOG = """\
examples:
  barrierless verify --scenario two_operators --perception ground_truth --arm kinematic \\
      --trials 3000 --seed 1 --out out/verify --workers 2
  barrierless verify --scenario two_operators --trials 3000 --seed 1 --out out/verify --resume
  barrierless verify --scenario two_operators --trials 200 --seed 1 --out out/verify_dask \\
      --scheduler tcp://127.0.0.1:8786
  barrierless verify --replay out/verify 17
  barrierless verify --compare out/verify out/verify_c09
"""


def add_verify_parser(sub) -> None:
    """Registers `barrierless verify` on the CLI's subparsers."""
    p = sub.add_parser(
        "verify",
        help="Monte-Carlo verification: trials from (seed, index), violations and their bound",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--scenario",
        default="two_operators",
        metavar="NAME_OR_FILE",
        help="a shipped scenario name or a YAML file (default two_operators); its operators are "
        "replaced by the drawn ones",
    )
    p.add_argument(
        "--scenario_text",
        default="",
        metavar="YAML",
        help='YAML overriding fields, e.g. "{ssm: {intrusion_distance: 0.85}, verification: '
        '{bearings_deg: [[-180, 0]]}}"',
    )
    p.add_argument(
        "--mode",
        choices=list(MODES),
        help="operation mode (overrides the scenario): static, dynamic, dynamic_iso, avoidance; the "
        "stop-time property is judged in static mode only",
    )
    p.add_argument(
        "--perception",
        choices=PERCEPTION_CHOICES,
        help="where the safety function's operator positions come from (overrides the "
        "scenario): ground_truth, rendered (depth camera -> detector -> tracker -> estimator), "
        "surrogate (the perception surrogate fitted on the rendered chain)",
    )
    p.add_argument(
        "--arm",
        choices=["dynamic", "kinematic"],
        help="station arm model (overrides station.arm): dynamic (plant + joint controller) or "
        "kinematic (the arm exactly where commanded; about 2-3x faster)",
    )
    p.add_argument("--trials", type=int, default=100, help="trials in the run (default 100)")
    p.add_argument("--seed", type=int, default=0, help="the run's seed (default 0)")
    p.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="simulated seconds per trial (default verification.trial_duration, 10 s)",
    )
    p.add_argument("--out", metavar="DIR", help="run folder (required unless --replay)")
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        metavar="W",
        help="local worker processes (default 1: in this process)",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the trials on the dask.distributed cluster of this scheduler "
        "(e.g. tcp://10.0.0.5:8786) instead of local processes",
    )
    p.add_argument("--chunk", type=int, default=1, metavar="K", help="trials per task (default 1)")
    p.add_argument(
        "--resume",
        action="store_true",
        help="go on with the run in DIR (same scenario, seed and duration): only the trials "
        "not yet in DIR/trials.jsonl run",
    )
    p.add_argument(
        "--replay",
        nargs=2,
        metavar=("DIR", "INDEX"),
        help="write the simulate report (replay.html included) of trial INDEX of the run in DIR",
    )
    p.add_argument("--no-replay-html", action="store_true", help="with --replay: skip replay.html")
    p.add_argument(
        "--compare",
        nargs=2,
        metavar=("DIR_A", "DIR_B"),
        help="compare two runs trial by trial (the same seed and verification block pair their "
        "trials): per property both / A only / B only with McNemar's test, least-separation "
        "differences",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_verify, default_of=p.get_default)


# The options of a new run: --replay and --compare read the run's own (run.json) instead.
_RUN_OPTIONS = (
    "scenario",
    "scenario_text",
    "mode",
    "perception",
    "arm",
    "trials",
    "seed",
    "duration",
    "out",
    "workers",
    "scheduler",
    "chunk",
    "resume",
)


def scenario_from_args(args):
    """The scenario of --scenario and --scenario_text with --mode, --perception and --arm."""
    scenario = load_scenario(args.scenario, scenario_text=args.scenario_text)
    overrides = {}
    if args.mode is not None:
        overrides["mode"] = args.mode
    if args.perception is not None:
        overrides["perception"] = args.perception
    if args.arm is not None:
        overrides["station"] = dataclasses.replace(scenario.station, arm=args.arm)
    if overrides:
        scenario = dataclasses.replace(scenario, **overrides)
        validate_scenario(scenario, source="command line")
    # Refused here, not in the first worker's cell build.
    if scenario.perception == "rendered":
        check_detector_weights(scenario, scenario_source(args))
    check_surrogate_file(scenario, scenario_source(args))
    return scenario


def _replay(args) -> int:
    from pydrake.geometry import Meshcat

    from barrierless.diagrams.simulate import simulate
    from barrierless.verification.engine import load_run, trial_scenario
    from barrierless.verification.report import write_report
    from barrierless.verification.run_files import recorded_trial

    folder, index_text = args.replay
    try:
        index = int(index_text)
    except ValueError:
        raise ScenarioError(
            "command line", "replay INDEX", index_text, "must be an integer"
        ) from None
    if index < 0:
        raise ScenarioError("command line", "replay INDEX", index, "must be >= 0")
    folder = pathlib.Path(folder)
    spec = load_run(folder)
    recorded = recorded_trial(folder, index)  # one of the run's trials, or a clear error
    scenario, trial = trial_scenario(spec, index)
    out = prepare_out_dir(folder / f"replay_{index}", "replay")  # before the simulation
    meshcat = None if args.no_replay_html else Meshcat()
    log = simulate(scenario=scenario, meshcat=meshcat, progress=not args.quiet)
    log.scenario_name = f"{spec.scenario_name or 'verify'}_trial_{index}"
    summary = write_report(log, out, meshcat=meshcat)
    (out / "trial.json").write_text(
        json.dumps({"seed": spec.seed, "index": index, "walkers": trial.walkers}, indent=2) + "\n"
    )
    print(
        f"trial {index} of {folder}: min separation {summary['min_separation_m']:.3f} m, "
        f"contact while moving: {summary['contact_while_moving']}, stops: {summary['stops']}"
    )
    least = recorded["verdict"].get("min_separation_m")
    print(f"  as recorded by the run: {'-' if least is None else f'{least:.3f}'} m")
    print(
        f"  report: {out}/summary.json, separation.png, speed_scale.png, trial.json"
        + ("" if meshcat is None else ", replay.html")
    )
    return 0


def _compare(args) -> int:
    from barrierless.verification.compare import compare_runs, format_comparison
    from barrierless.verification.engine import RESULTS_FILE, load_run, read_results

    folders = [pathlib.Path(folder) for folder in args.compare]
    results = []
    for folder in folders:
        load_run(folder, option="compare")  # a verification run folder, or a clear error
        found = read_results(folder / RESULTS_FILE)
        if not found:
            raise ScenarioError(str(folder / RESULTS_FILE), "trials", 0, "holds no trial yet")
        results.append(found)
    try:
        comparison = compare_runs(*results)
    except ValueError as e:
        raise ScenarioError("command line", "compare", args.compare, str(e)) from None
    for line in format_comparison(comparison, str(folders[0]), str(folders[1])):
        print(line)
    target = folders[1] / f"compare_{folders[0].resolve().name}.json"
    record = {"a": str(folders[0]), "b": str(folders[1])} | comparison
    target.write_text(json.dumps(record, indent=2) + "\n")
    print(f"  written to {target}")
    return 0


def cmd_verify(args) -> int:
    """`barrierless verify` (see DESCRIPTION)."""
    if args.replay is not None and args.compare is not None:
        raise ScenarioError("command line", "--compare", args.compare, "not with --replay")
    if args.replay is not None:
        refuse_unused_options(
            args, _RUN_OPTIONS, "not used with --replay (the trial is the run's: run.json)"
        )
        return _replay(args)
    if args.compare is not None:
        refuse_unused_options(
            args, (*_RUN_OPTIONS, "no_replay_html"), "not used with --compare (the runs' own)"
        )
        return _compare(args)
    if args.no_replay_html:
        raise ScenarioError("command line", "--no-replay-html", True, "only with --replay")
    if args.out is None:
        raise ScenarioError("command line", "out", None, "is required (the run folder)")
    if args.chunk < 1:
        raise ScenarioError("command line", "chunk", args.chunk, "must be >= 1")
    if args.trials < 1:  # (the engine holds the most it runs, before the first trial)
        raise ScenarioError("command line", "trials", args.trials, "must be >= 1")
    check_workers(args.workers)
    if args.scheduler:
        refuse_unused_options(
            args, ("workers",), "not used with --scheduler (the cluster's workers run the trials)"
        )
    check_seed(args.seed)
    scenario = scenario_from_args(args)
    # --duration before the engine's imports (seconds); RunSpec checks it again.
    problem = (
        ""
        if args.duration is None
        else duration_problem(args.duration, scenario.rates.control_period)
    )
    if problem:
        raise ScenarioError("command line", "duration", args.duration, problem)
    from barrierless.verification.engine import (
        PRIMARY_PROPERTY,
        RUN_FILE,
        RunSpec,
        run_verification,
    )
    from barrierless.verification.judgement import required_red_radius
    from barrierless.verification.sampler import short_trial_warning
    from barrierless.verification.verify_report import write_verification

    out = prepare_out_dir(args.out)
    if args.resume and not (out / RUN_FILE).exists():
        # The engine's resume goes on where a run is and starts one where none is (size-zones
        # resumes so); a user's --resume means a run to go on with.
        raise ScenarioError(
            str(out),
            "resume",
            True,
            f"the folder holds no verification run ({RUN_FILE}) to go on with: leave out "
            "--resume to start one there",
        )
    name = resolve_scenario_path(args.scenario).stem
    # (RunSpec checks the duration again.)
    spec = RunSpec.from_scenario(scenario, seed=args.seed, duration=args.duration, name=name)
    warning = coverage_warning(scenario, name)  # a blind cell: refused, or said first
    too_short = short_trial_warning(scenario, spec.duration)
    if too_short:
        print(too_short)
    client = None
    if args.scheduler:
        from distributed import Client  # deferred: only with a cluster

        try:
            client = Client(args.scheduler, timeout="10s")
        except (OSError, ValueError) as e:  # ValueError: not an address
            raise ScenarioError(
                "command line", "scheduler", args.scheduler, f"cannot connect ({e})"
            ) from None
    previous = signal.signal(signal.SIGTERM, _interrupt)  # `kill` stops it as Ctrl-C does
    try:
        results = run_verification(
            spec,
            out,
            trials=args.trials,
            workers=args.workers,
            client=client,
            resume=args.resume,
            chunk_size=args.chunk,
            progress=not args.quiet,
        )
    except KeyboardInterrupt:
        print(
            f"barrierless: interrupted; every finished trial is in {out}/trials.jsonl: go on "
            "with the same command and --resume",
            file=sys.stderr,
        )
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
        if client is not None:
            client.close()
    header = {"warning": warning} if warning else {}
    header |= {"trial_warning": too_short} if too_short else {}
    header |= {
        "scenario": name,
        "mode": scenario.mode,
        "perception": scenario.perception,
        "arm": scenario.station.arm,
        "seed": spec.seed,
        "trial_duration_s": spec.duration,
        "zone_boundaries_m": {"S_a": _ssm(scenario).S_a_m, "S_b": _ssm(scenario).S_b_m},
        "intrusion_distance_m": scenario.ssm.intrusion_distance,
        # Z_d, and the true radius the stop-time property judges (S_a - Z_d).
        "operator_position_uncertainty_m": scenario.ssm.operator_position_uncertainty,
        "judged_red_radius_m": required_red_radius(
            _ssm(scenario).S_a_m, scenario.ssm.operator_position_uncertainty
        ),
        "key": spec.key(),
    }
    summary = write_verification(results, out, header=header)
    bound_key = next(k for k in summary if k.startswith("violation_rate_upper_"))
    print(
        f"{summary['trials']} trials of {name} ({scenario.mode}, {scenario.perception}, {scenario.station.arm} arm), seed {spec.seed}:"
    )
    for p, count in summary["violations"].items():
        marker = "  <- headline" if p == PRIMARY_PROPERTY else ""
        if p == "stop_time" and scenario.mode != "static":
            marker = "  (judged in static mode only)"
        print(
            f"  {p:22s} {count:6d}  rate {summary['violation_rate'][p]:.4f}  "
            f"95 % upper bound {summary[bound_key][p]:.4f}{marker}"
        )
    q = summary["min_separation_quantiles_m"]
    print(f"  least separation: min {q['0']:.3f} m, 1 % {q['0.01']:.3f} m, median {q['0.5']:.3f} m")
    if summary["worst_trials"]:
        print(f"  worst trial: {summary['worst_trials'][0]['replay']}")
    if too_short:
        print(f"  {too_short}")
    print(
        f"  report: {out}/verification.json, min_separation.png, violations_by_bearing.png, violations_by_phase.png"
    )
    return 0


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def _ssm(scenario):
    from barrierless.scenario import scenario_ssm

    return scenario_ssm(scenario)
