"""What every command shares: the scenario from the command line."""

from __future__ import annotations

from barrierless.models import resolve_weights_path
from barrierless.scenario import ScenarioError
from barrierless.scenario_loading import load_scenario, resolve_scenario_path


class BlindCellError(Exception):
    """A cell whose protective area has holes (blind, reachable), run without the experiment
    opt-out: the command refuses it (exit status 2, the one-line verdict)."""


def coverage_warning(scenario, name: str) -> str:
    """Safe by construction, for every command that runs a cell as a safety claim (simulate,
    verify, falsify, size-zones): "" for a cell without holes; for one with holes that declares
    itself an experiment (coverage.allow_blind_regions), the warning its output and its report
    open with (printed here); otherwise BlindCellError."""
    # Deferred: the coverage check builds and renders the cell (seconds).
    from barrierless.verification.coverage import coverage_verdict

    verdict = coverage_verdict(scenario, source=name)
    if not verdict:
        return ""
    if not scenario.coverage.allow_blind_regions:
        raise BlindCellError(verdict)
    warning = f"RUN WITH BLIND REGIONS (coverage.allow_blind_regions): {verdict}"
    print(warning, flush=True)
    return warning


def load_scenario_args(args):
    """The scenario of the command line's --scenario and --scenario_text."""
    return load_scenario(args.scenario, scenario_text=args.scenario_text)


def scenario_source(args) -> str:
    """Where the scenario of a command came from, as ScenarioError messages name it."""
    source = str(resolve_scenario_path(args.scenario)) if args.scenario else "<defaults>"
    return source + (" + --scenario_text" if args.scenario_text.strip() else "")


def prepare_detector(args, scenario) -> None:
    """Checks what the scenario's detector needs before anything is built: the CNN's weights
    file exists (else a ScenarioError naming the file, field and value) and torch runs with
    ``--threads`` threads. Nothing is done for a ground-truth or a geometric-detector run."""
    if args.threads < 1:
        raise ScenarioError("command line", "threads", args.threads, "must be >= 1")
    detector = scenario.perception_config.detector
    if detector.kind not in ("cnn", "cnn_or_geometric"):
        return
    try:
        path = resolve_weights_path(detector.weights)
    except ValueError as e:
        raise ScenarioError(
            scenario_source(args), "perception_config.detector.weights", detector.weights, str(e)
        ) from None
    if not path.is_file():
        raise ScenarioError(
            scenario_source(args),
            "perception_config.detector.weights",
            detector.weights,
            f"no such file ({path})",
        )
    import torch  # deferred: seconds to import, and only a CNN run needs it

    torch.set_num_threads(args.threads)
