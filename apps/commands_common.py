"""What every command shares: the scenario, the output paths and the seed from the command
line, checked before any work is done."""

from __future__ import annotations

import math
import os
import pathlib
import sys

from barrierless.models import resolve_weights_path
from barrierless.scenario import ScenarioError
from barrierless.scenario_loading import MAX_SEED, load_scenario, resolve_scenario_path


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
    """The scenario of the command line's --scenario and --scenario_text (with surrogate
    perception, its statistics checked: :func:`check_surrogate_file`)."""
    scenario = load_scenario(args.scenario, scenario_text=args.scenario_text)
    check_surrogate_file(scenario, scenario_source(args))
    return scenario


def check_surrogate_file(scenario, source: str) -> None:
    """With ``perception: surrogate``, the surrogate's statistics file loads (a ScenarioError
    naming ``source``, the field and the value otherwise), before a cell is built or a run
    folder written; the scenario's validation checked only that it exists."""
    if scenario.perception != "surrogate":
        return
    # Deferred: the systems package (the surrogate's module) is not needed by every command.
    from barrierless.systems.perception_surrogate import SurrogateStatistics

    value = scenario.perception_config.surrogate
    try:
        SurrogateStatistics.load(resolve_weights_path(value))
    except ValueError as e:
        problem = " ".join(str(e).split())[:300]
        raise ScenarioError(source, "perception_config.surrogate", value, problem) from None


def scenario_source(args) -> str:
    """Where the scenario of a command came from, as ScenarioError messages name it."""
    source = str(resolve_scenario_path(args.scenario)) if args.scenario else "<defaults>"
    return source + (" + --scenario_text" if args.scenario_text.strip() else "")


# torch threads of the CNN detector in simulate, perceive and evaluate (benchmarks/bench_threads.py).
DEFAULT_TORCH_THREADS = 1


def prepare_detector(args, scenario) -> None:
    """Checks what the scenario's detector needs before anything is built: the CNN's weights
    file exists and loads (:func:`check_detector_weights`) and torch runs with ``--threads``
    threads. Nothing is done for a ground-truth or a geometric-detector run but a note that
    ``--threads`` has no effect (:func:`note_unused_threads`)."""
    check_threads(args.threads)
    if check_detector_weights(scenario, scenario_source(args)):
        from barrierless.torch_import import torch  # deferred: seconds, only a CNN run needs it

        torch.set_num_threads(args.threads)
    else:
        kind = scenario.perception_config.detector.kind
        note_unused_threads(args, f"this scenario's detector is {kind!r}, not a CNN")


def note_unused_threads(args, why: str) -> None:
    """Says on stderr that ``--threads`` does nothing in this run (``why``), when it was given
    a value other than its default."""
    if args.threads is not None and args.threads != DEFAULT_TORCH_THREADS:
        print(f"note: --threads {args.threads} has no effect: {why}", file=sys.stderr)


def check_detector_weights(scenario, source: str) -> bool:
    """Whether the scenario's detector is a CNN, after checking that its weights file exists
    and loads (else a ScenarioError naming ``source``, the field and the value)."""
    detector = scenario.perception_config.detector
    if detector.kind not in ("cnn", "cnn_or_geometric"):
        return False
    field = "perception_config.detector.weights"
    try:
        path = resolve_weights_path(detector.weights)
    except ValueError as e:
        raise ScenarioError(source, field, detector.weights, str(e)) from None
    check_weights_file(path, source, field, detector.weights)
    return True


def check_weights_file(path: pathlib.Path, source: str, field: str, value) -> None:
    """Detector weights that exist and load (a ScenarioError naming source, field and value
    otherwise): read once here, so that a bad file is refused before a cell is built."""
    if not path.is_file():
        raise ScenarioError(source, field, value, f"no such file ({path})")
    # Deferred: torch (seconds to import), needed only where a CNN runs.
    from barrierless.systems.head_detector import HeadDetectorModel

    try:
        HeadDetectorModel.load(path)
    except ValueError as e:  # torch's reasons run over lines: one line, and the start of it
        raise ScenarioError(source, field, value, " ".join(str(e).split())[:300]) from None


def refuse_unused_options(args, names, why: str) -> None:
    """A ScenarioError for the first option of ``names`` (argparse dests) given a value other
    than its default, where the command would ignore it (``why`` says so). The parser must have
    set ``default_of`` (its ``get_default``) in the namespace."""
    for name in names:
        value = getattr(args, name)
        if value != args.default_of(name):
            flag = "--" + (name if name == "scenario_text" else name.replace("_", "-"))
            raise ScenarioError("command line", flag, value, why)


def _folder_problem(folder: pathlib.Path) -> str:
    """Why output cannot go into ``folder`` ("" if it can), without creating anything (a
    command refused later leaves nothing behind): an existing folder must be writable, a new
    one creatable in its nearest existing parent."""
    if folder.exists():
        if not folder.is_dir():
            return "is a file, not a folder"
        return "" if os.access(folder, os.W_OK | os.X_OK) else "is not writable"
    parent = folder.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        return f"cannot be created ({parent} is a file)"
    if not os.access(parent, os.W_OK | os.X_OK):
        return f"cannot be created ({parent} is not writable)"
    return ""


def prepare_out_dir(path, option: str = "--out") -> pathlib.Path:
    """The output folder ``path``, checked before any work is done (the command creates it
    when it writes): a ScenarioError naming the option and the path when it is a file, or
    cannot be created or written."""
    out = pathlib.Path(path)
    problem = _folder_problem(out)
    if problem:
        raise ScenarioError("command line", option, str(out), problem)
    return out


def prepare_out_file(path, option: str) -> pathlib.Path:
    """An output file's path, checked before any work is done: not a folder, its folder
    writable or creatable (else a ScenarioError naming the option and the path)."""
    out = pathlib.Path(path)
    if out.is_dir():
        raise ScenarioError("command line", option, str(out), "is a folder, not a file")
    problem = _folder_problem(out.parent)
    if problem:
        raise ScenarioError("command line", option, str(out), f"its folder {out.parent} {problem}")
    if out.exists() and not os.access(out, os.W_OK):
        raise ScenarioError("command line", option, str(out), "is not writable")
    return out


def check_seed(seed: int, option: str = "--seed") -> int:
    """A seed from the command line: an integer in [0, 2^53], the range of a scenario's
    random_seed (:data:`~barrierless.scenario_loading.MAX_SEED`), which command-line seeds
    become (numpy's SeedSequence takes any integer >= 0; torch's generator refuses more)."""
    if not 0 <= seed <= MAX_SEED:
        raise ScenarioError("command line", option, seed, "must be an integer in [0, 2^53]")
    return seed


def check_threads(threads: int | None, option: str = "threads") -> int | None:
    """A thread count from the command line (None: not given): at least 1 and at most four
    times this machine's cores (torch crashed with a segmentation fault at 100,000)."""
    if threads is None:
        return None
    most = 4 * (os.cpu_count() or 1)
    if not 1 <= threads <= most:
        raise ScenarioError(
            "command line", option, threads, f"must be in [1, {most}] (4 x this machine's cores)"
        )
    return threads


def check_frames_fit(counts: dict[str, int], *, labels: bool = False) -> None:
    """A ScenarioError if the frames ``counts`` asks for together (option -> frames; they are
    held at once, each a depth image of the frame generators' default camera, uint16, and
    with ``labels`` its int16 label image too) would take more than half this machine's
    memory: caught before the work, not as a MemoryError after hours of it."""
    from barrierless.scenario import default_camera

    camera = default_camera()
    frame_bytes = camera.width * camera.height * (4 if labels else 2)
    total = sum(counts.values())
    need = total * frame_bytes
    try:
        memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # no sysconf (Windows): no check
        return
    if need > memory / 2:
        what = "depth and label images" if labels else "depth images"
        raise ScenarioError(
            "command line",
            " + ".join(counts),
            total,
            f"{total} frames take {need / 2**30:.1f} GiB as {what} alone, over half this "
            f"machine's {memory / 2**30:.1f} GiB",
        )


def check_workers(workers: int, option: str = "workers") -> int:
    """A local worker-process count from the command line: at least 1 and at most four times
    this machine's cores (each worker builds a cell of its own: hundreds of MB)."""
    return check_threads(workers, option)


def refuse_a_run_folder(out: pathlib.Path) -> None:
    """A ScenarioError if ``out`` holds a verification run (its ``run.json``), whose files a
    report written there would overwrite or mix with."""
    from barrierless.verification.run_files import RUN_FILE

    if (out / RUN_FILE).exists():
        raise ScenarioError(
            "command line",
            "out",
            str(out),
            f"holds a verification run ({RUN_FILE}), whose files a report would overwrite: "
            "choose another --out",
        )


def check_finite(value: float, option: str, *, positive: bool = False) -> float:
    """A number from the command line that must be finite (and > 0 with ``positive``)."""
    if not math.isfinite(value) or (positive and not value > 0):
        raise ScenarioError(
            "command line", option, value, "must be a finite number" + (" > 0" if positive else "")
        )
    return value
