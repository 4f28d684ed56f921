"""`barrierless falsify` and `barrierless size-zones`: the adversarial search and zone sizing."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math

from barrierless.apps.commands_common import (
    check_finite,
    check_seed,
    check_workers,
    coverage_warning,
    prepare_out_dir,
    refuse_a_run_folder,
)
from barrierless.apps.verify import scenario_from_args
from barrierless.scenario import MODES, ScenarioError
from barrierless.scenario_loading import (
    resolve_scenario_path,
    scenario_to_yaml,
    validate_scenario,
)

# The most candidates an iteration, and iterations, of the search (arrays of the population
# times the parameters are held at once).
_MAX_SEARCH_SIZE = 10_000
# size-zones names each C's run folder to the millimetre (C_0.125).
_C_RESOLUTION_M = 0.001

FALSIFY_DESCRIPTION = """\
Search for the worst single-operator approach: the cross-entropy method over the approach's
bearing, start phase (over the routine's loop), height and body radius, minimizing the least
operator-robot distance while the arm moves (negative: moving contact). Writes
DIR/falsify.json (every iteration, the worst case and its verdict), DIR/worst_case.yaml (a
scenario that replays it: barrierless simulate --scenario DIR/worst_case.yaml) and its simulate
report in DIR/worst_case/ (replay.html included). The search's samples are chosen, not i.i.d.,
so they never feed a probability bound: that is `barrierless verify`'s job.
"""

SIZE_DESCRIPTION = """\
Find the smallest intrusion distance C (hence S_a and S_b) for which `barrierless verify`
finds no contact while moving in N trials (same seed at every C): bisection on C in
[--low, --high] to --tolerance. Each C is a verification run of its own in DIR/C_<value>/
(resumable: run the same command again to go on) that stops at its first violation. 0
violations in N trials bound the violation probability by the one-sided 95 % Clopper-Pearson
bound 1 - 0.05^(1/N) (N = 299 for 1 %, 2995 for 0.1 %).
"""


def _common(p) -> None:
    p.add_argument(
        "--scenario",
        default="two_operators",
        metavar="NAME_OR_FILE",
        help="a shipped scenario's name or a YAML file (default two_operators)",
    )
    p.add_argument("--scenario_text", default="", metavar="YAML", help="YAML overriding fields")
    p.add_argument(
        "--mode",
        choices=list(MODES),
        help="operation mode (overrides the scenario): static, dynamic, dynamic_iso, avoidance; the "
        "stop-time property is judged in static mode only",
    )
    p.add_argument(
        "--perception",
        choices=["ground_truth", "rendered", "surrogate"],
        help="overrides the scenario's perception",
    )
    p.add_argument("--arm", choices=["dynamic", "kinematic"], help="overrides station.arm")
    p.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--quiet", action="store_true", help="no progress output")


def add_search_parsers(sub) -> None:
    """Registers `falsify` and `size-zones` on the CLI's subparsers."""
    f = sub.add_parser(
        "falsify",
        help="search for the worst approach (cross-entropy method); no probability bound",
        description=FALSIFY_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _common(f)
    f.add_argument("--iterations", type=int, default=6, help="iterations (default 6)")
    f.add_argument("--population", type=int, default=16, help="candidates per iteration (16)")
    f.add_argument("--elite", type=int, default=4, help="candidates kept per iteration (4)")
    f.add_argument(
        "--duration",
        type=float,
        default=6.0,
        metavar="S",
        help="simulated seconds a trial (default 6, whatever the scenario's duration and "
        "verification.trial_duration say)",
    )
    f.set_defaults(func=cmd_falsify)

    z = sub.add_parser(
        "size-zones",
        help="smallest intrusion distance C with no moving contact in N verification trials",
        description=SIZE_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _common(z)
    z.add_argument("--trials", type=int, default=299, help="trials per C (default 299: 1 %%)")
    z.add_argument("--low", type=float, default=0.0, metavar="M", help="least C tried (0)")
    z.add_argument("--high", type=float, default=1.2, metavar="M", help="largest C tried (1.2)")
    z.add_argument(
        "--tolerance",
        type=float,
        default=0.05,
        metavar="M",
        help="the bisection over C stops when its bracket is this narrow, m (default 0.05); "
        "each C's trials last verification.trial_duration (10 s)",
    )
    z.add_argument("--workers", type=int, default=1, metavar="W", help="local processes (1)")
    z.set_defaults(func=cmd_size_zones)


def cmd_falsify(args) -> int:
    """`barrierless falsify`."""
    from pydrake.geometry import Meshcat

    from barrierless.diagrams.simulate import simulate
    from barrierless.verification import engine
    from barrierless.verification.falsify import (
        PARAMETERS,
        approach_operator,
        cross_entropy_search,
        parameter_bounds,
        robustness,
    )
    from barrierless.verification.judgement import judge_trial
    from barrierless.verification.report import write_report

    for name in ("iterations", "population", "elite"):
        value = getattr(args, name)
        if not 1 <= value <= _MAX_SEARCH_SIZE:
            raise ScenarioError("command line", name, value, f"must be in [1, {_MAX_SEARCH_SIZE}]")
    if args.elite > args.population:
        raise ScenarioError(
            "command line", "elite", args.elite, f"must be <= --population ({args.population})"
        )
    check_seed(args.seed)
    scenario = scenario_from_args(args)
    out = prepare_out_dir(args.out)
    refuse_a_run_folder(out)
    # The duration is checked here, before the coverage check's rendering (seconds).
    spec = engine.RunSpec.from_scenario(scenario, seed=args.seed, duration=args.duration)
    warning = coverage_warning(scenario, resolve_scenario_path(args.scenario).stem)
    worker = engine.worker_cell(spec.scenario_yaml, slots=1)
    p_base = worker.p_WBase[:2]

    def operator(x):
        return approach_operator(
            scenario, x, routine_period=worker.routine_period, p_base_xy=p_base
        )

    moved = []  # per trial: did the arm move (a finite least separation while moving)?

    def evaluate(x):
        log = worker.runner.run(operators=[operator(x)], duration=args.duration)
        verdict = engine.judge_log(worker, log)
        moved.append(math.isfinite(float(verdict["min_separation_while_moving_m"])))
        return robustness(verdict)

    def report(entry):
        if not args.quiet:
            print(
                f"iteration {entry['iteration']}: best {entry['best_m']:.3f} m, elite mean "
                f"{entry['elite_mean_m']:.3f} m",
                flush=True,
            )

    lower, upper = parameter_bounds(scenario)
    result = cross_entropy_search(
        evaluate,
        lower=lower,
        upper=upper,
        seed=args.seed,
        population=args.population,
        elite=args.elite,
        iterations=args.iterations,
        on_iteration=report,
    )
    worst = dataclasses.replace(
        scenario, operators=[operator(result.best_x)], duration=args.duration
    )
    out.mkdir(parents=True, exist_ok=True)
    (out / "worst_case.yaml").write_text(scenario_to_yaml(worst))
    meshcat = Meshcat()
    log = simulate(scenario=worst, meshcat=meshcat)
    log.scenario_name = "worst_case"
    summary = write_report(log, out / "worst_case", meshcat=meshcat, warning=warning)
    verdict = judge_trial(log, p_WBase=worker.p_WBase)
    found = {"warning": warning} if warning else {}
    found |= {
        "scenario": resolve_scenario_path(args.scenario).stem,
        "note": "chosen samples, not i.i.d.: no probability bound follows from them",
        "parameters": dict(zip(PARAMETERS, result.best_x.tolist(), strict=True)),
        "robustness_m": result.best_value,
        # False: no trial saw the arm move, and robustness_m is the stand-in NEVER_MOVED_M.
        "arm_moved": any(moved),
        "evaluations": result.evaluations,
        "history": result.history,
        "verdict": engine._json_ready(verdict),
        "replay": f"barrierless simulate --scenario {out / 'worst_case.yaml'}",
    }
    (out / "falsify.json").write_text(json.dumps(found, indent=2) + "\n")
    parameters = ", ".join(f"{k} {v:.3g}" for k, v in found["parameters"].items())
    if not any(moved):  # robustness_m is the stand-in value NEVER_MOVED_M
        print(
            f"worst case after {result.evaluations} trials: the arm never moved in any trial "
            f"(no least separation while moving; is --duration={args.duration:g} s too short "
            f"for the routine?) ({parameters})"
        )
    else:
        print(
            f"worst case after {result.evaluations} trials: least separation while moving "
            f"{result.best_value:.3f} m ({parameters})"
        )
    print(
        f"  contact while moving: {summary['contact_while_moving']}; replay: {out}/worst_case/replay.html"
    )
    return 0


def cmd_size_zones(args) -> int:
    """`barrierless size-zones`."""
    from barrierless.verification.sampler import short_trial_warning
    from barrierless.verification.size_zones import size_zones

    if args.trials < 1:  # the engine refuses more than it can run, before the first trial
        raise ScenarioError("command line", "trials", args.trials, "must be >= 1")
    check_finite(args.high, "--high")
    if not 0 <= args.low < args.high:
        raise ScenarioError("command line", "low", [args.low, args.high], "need 0 <= low < high")
    # Each C runs in a folder named to the millimetre (C_0.125). The bisection's C (rounded to
    # 0.1 mm) lies more than half the tolerance less 0.05 mm from every C tried before it, and
    # two values more than 1 mm apart never share a name: 3 mm keeps each C in its own folder.
    if not args.tolerance >= 3 * _C_RESOLUTION_M:
        raise ScenarioError(
            "command line",
            "tolerance",
            args.tolerance,
            f"must be >= {3 * _C_RESOLUTION_M:g} m (each C's run folder is named to the "
            "millimetre, and the bisection's last step is half the tolerance)",
        )
    check_workers(args.workers)
    check_seed(args.seed)
    scenario = scenario_from_args(args)
    # The largest C must give zones a cell can have (and the coverage check can grid).
    validate_scenario(
        dataclasses.replace(
            scenario, ssm=dataclasses.replace(scenario.ssm, intrusion_distance=args.high)
        ),
        source=f"command line: --high={args.high!r}",
    )
    out = prepare_out_dir(args.out)
    name = resolve_scenario_path(args.scenario).stem
    warning = coverage_warning(scenario, name)
    # At the least C the red zone is smallest: the trials must let a walker reach it there.
    at_low = dataclasses.replace(
        scenario, ssm=dataclasses.replace(scenario.ssm, intrusion_distance=args.low)
    )
    too_short = short_trial_warning(at_low, scenario.verification.trial_duration)
    if too_short:
        print(too_short)

    def step(s):
        if not args.quiet:
            verdict = "safe" if s["safe"] else f"unsafe (trial {s['violating_index']})"
            print(f"C = {s['C']:.3f} m: {verdict} after {s['trials_run']} trials", flush=True)

    result = size_zones(
        scenario,
        seed=args.seed,
        trials=args.trials,
        out=out,
        low=args.low,
        high=args.high,
        tolerance=args.tolerance,
        on_step=step,
        workers=args.workers,
        progress=not args.quiet,
    )
    result["scenario"] = name
    if too_short:
        result = {"trial_warning": too_short} | result
    if warning:
        result = {"warning": warning} | result
    if result["C_m"] is not None:
        # Larger zones widen the protective area: do the cameras still see all of it?
        sized = dataclasses.replace(
            scenario, ssm=dataclasses.replace(scenario.ssm, intrusion_distance=result["C_m"])
        )
        from barrierless.verification.coverage import coverage_verdict

        verdict = coverage_verdict(sized, source=f"{name} with C = {result['C_m']:.3f} m")
        result["coverage_at_C"] = verdict or "no blind region people can reach"
    out.mkdir(parents=True, exist_ok=True)
    (out / "size_zones.json").write_text(json.dumps(result, indent=2) + "\n")
    if result["C_m"] is None:
        print(f"no C up to {args.high} m is free of moving contact in {args.trials} trials")
        return 1
    print(
        f"smallest safe C = {result['C_m']:.3f} m (S_a = {result['S_a_m']:.3f} m, S_b = "
        f"{result['S_b_m']:.3f} m): 0 moving contacts in {args.trials} trials, violation "
        f"probability <= {result['violation_rate_upper_95']:.2e} (95 %)"
    )
    print(f"  coverage with these zones: {result['coverage_at_C']}")
    return 0
