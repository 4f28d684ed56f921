"""The files of a verification run folder, read and checked: ``run.json`` and ``trials.jsonl``.

A run folder (:mod:`barrierless.verification.engine`) holds ``run.json``, the run's spec (its
``key``, ``scenario_yaml``, ``seed``, ``duration_s`` and a ``scenario_name``), and
``trials.jsonl``, one JSON line per finished trial (``index``, ``walkers``, ``verdict``, ...).
A run killed mid-write leaves one kind of damage only: its last line unfinished, without its
newline. That line is skipped (and cut by a resume, which reruns its trial). Anything else that
is not what a run writes (a file that is not JSON, a field missing, a complete line that is not
a trial's result) is refused with a :class:`ScenarioError` naming the file, and the line or the
field: skipping it would drop recorded trials without a word (a resume would rerun them, a
comparison leave them out).
"""

from __future__ import annotations

import json
import math
import pathlib
from collections.abc import Iterable

from barrierless.scenario import ScenarioError
from barrierless.verification.judgement import PROPERTIES

RUN_FILE = "run.json"
RESULTS_FILE = "trials.jsonl"
SCENARIO_FILE = "scenario.yaml"
# The fields of run.json that a run writes and a replay, comparison or resume reads.
RUN_FIELDS = ("key", "scenario_yaml", "seed", "duration_s")
# How much of a damaged file's text an error message quotes.
_EXCERPT_CHARS = 60
# How many index ranges an error message lists.
_RANGES_SHOWN = 8


def read_run_record(run_file: pathlib.Path) -> dict:
    """``run.json``'s record, checked: a JSON object with :data:`RUN_FIELDS` (``key`` and
    ``scenario_yaml`` strings, an integer ``seed``, a ``duration_s`` > 0) and, if present, a
    string ``scenario_name``.

    Raises:
        ScenarioError: the file cannot be read, is not JSON, is not an object, or lacks a field
            or has one of the wrong type (the message names the file and the field).
    """
    source = str(run_file)
    try:
        data = pathlib.Path(run_file).read_bytes()
    except OSError as e:
        raise ScenarioError(source, "contents", None, f"cannot be read ({e.strerror})") from None
    try:
        record = json.loads(data)
    except ValueError as e:  # JSONDecodeError, or UnicodeDecodeError of bytes not in UTF-8
        raise ScenarioError(
            source, "contents", _excerpt(data), f"is not JSON ({_json_problem(e)})"
        ) from None
    if not isinstance(record, dict):
        raise ScenarioError(
            source,
            "contents",
            _excerpt(data),
            f"must be a JSON object (the run's {', '.join(RUN_FIELDS)})",
        )
    for field in RUN_FIELDS:
        if field not in record:
            raise ScenarioError(source, field, None, "is missing (run.json is damaged)")
    for field in ("key", "scenario_yaml", "scenario_name"):
        if field in record and not isinstance(record[field], str):
            raise ScenarioError(source, field, record[field], "must be a string")
    seed, duration = record["seed"], record["duration_s"]
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ScenarioError(source, "seed", seed, "must be an integer >= 0")
    if not (
        isinstance(duration, int | float)
        and not isinstance(duration, bool)
        and math.isfinite(duration)
        and duration > 0
    ):
        raise ScenarioError(source, "duration_s", duration, "must be a number > 0")
    return record


def read_results(path: pathlib.Path, *, repair: bool = False) -> dict[int, dict]:
    """The results of a results file by index (none where the file does not exist).

    A last line without its newline is what a run killed mid-write leaves: it is skipped (and,
    with ``repair``, cut from the file so that appending goes on cleanly; the resumed run reruns
    that trial). Every complete line must be a trial's result (:func:`trial_problem`): one that
    is not means the file was damaged or edited, not interrupted, and is refused, not dropped
    with the good lines after it.

    Raises:
        ScenarioError: the file cannot be read, or a complete line is not a trial's result (the
            message names the file and the line's number).
    """
    results: dict[int, dict] = {}
    path = pathlib.Path(path)
    if not path.exists():
        return results
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ScenarioError(str(path), "contents", None, f"cannot be read ({e.strerror})") from None
    *lines, torn = data.split(b"\n")
    for number, line in enumerate(lines, start=1):
        try:
            result = json.loads(line)
        except ValueError as e:  # JSONDecodeError, or UnicodeDecodeError
            problem = f"is not JSON ({_json_problem(e)})"
        else:
            problem = trial_problem(result)
        if problem is not None:
            raise ScenarioError(
                str(path),
                f"line {number}",
                _excerpt(line),
                f"{problem}: the file is damaged (an interrupted run leaves only its last line "
                "unfinished); mend or delete the line, and --resume reruns what is missing",
            )
        if result["index"] in results:
            raise ScenarioError(
                str(path),
                f"line {number}",
                _excerpt(line),
                f"repeats trial {result['index']}: the file is damaged (a run writes each trial "
                "once); delete one of the two lines",
            )
        results[result["index"]] = result
    if repair and torn:
        with path.open("r+b") as f:
            f.truncate(len(data) - len(torn))
    return results


def trial_problem(result: object) -> str | None:
    """What keeps ``result`` (one parsed line of ``trials.jsonl``) from being a trial's result,
    as :func:`barrierless.verification.engine.run_trial` writes it (``index`` >= 0,
    ``walkers``, ``verdict`` with ``violations`` and ``min_separation_m``); None if nothing."""
    if not isinstance(result, dict):
        return "is not a trial's result (not a JSON object)"
    index = result.get("index")
    if not isinstance(index, int) or isinstance(index, bool) or index < 0:
        return 'is not a trial\'s result (no "index", an integer >= 0)'
    if not isinstance(result.get("walkers"), list):
        return 'is not a trial\'s result (no "walkers" list)'
    verdict = result.get("verdict")
    if not (
        isinstance(verdict, dict)
        and isinstance(verdict.get("violations"), dict)
        and "min_separation_m" in verdict
    ):
        return 'is not a trial\'s result (no "verdict" with "violations" and "min_separation_m")'
    violations = verdict["violations"]
    missing = [p for p in PROPERTIES if not isinstance(violations.get(p), bool)]
    if missing:
        return f"is not a trial's result (its violations lack true/false for {', '.join(missing)})"
    separation = verdict["min_separation_m"]
    # As the engine writes it: a number, "inf" / "-inf", or null for NaN.
    if not (_is_number(separation) or separation in ("inf", "-inf", None)):
        return f"is not a trial's result (min_separation_m is {separation!r}, not a number)"
    return None


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def recorded_trial(out: pathlib.Path, index: int) -> dict:
    """The recorded result of trial ``index`` of the run in folder ``out``: the trial that
    ``verify --replay`` re-runs. A trial follows from the run's seed and its index alone, but
    run.json records no trial count (a resumed run may ask for more), so the run's trials are
    those its results file holds: an index it never ran is refused, not replayed as if it were
    one of them.

    Raises:
        ScenarioError: the run holds no trial ``index`` (the message says which it holds), or
            its results file is damaged (:func:`read_results`).
    """
    results_file = pathlib.Path(out) / RESULTS_FILE
    results = read_results(results_file)
    if index not in results:
        held = f"trials {index_ranges(results)}" if results else "no trial yet"
        raise ScenarioError(
            str(results_file), "replay INDEX", index, f"is not a trial of the run: it holds {held}"
        )
    return results[index]


def index_ranges(indices: Iterable[int]) -> str:
    """Indices as ranges of consecutive ones: {0, 1, 2, 5} -> ``"0..2, 5"`` (the first
    :data:`_RANGES_SHOWN` ranges, then ``"..."``)."""
    ranges: list[list[int]] = []
    for i in sorted(indices):
        if ranges and i == ranges[-1][1] + 1:
            ranges[-1][1] = i
        else:
            ranges.append([i, i])
    shown = [str(a) if a == b else f"{a}..{b}" for a, b in ranges[:_RANGES_SHOWN]]
    return ", ".join(shown + ["..."] * (len(ranges) > _RANGES_SHOWN))


def _json_problem(error: ValueError) -> str:
    if isinstance(error, json.JSONDecodeError):
        return f"{error.msg} at line {error.lineno} column {error.colno}"
    return str(error)


def _excerpt(data: bytes) -> str:
    """The start of a damaged file's or line's text, for an error message."""
    text = data.decode("utf-8", errors="replace").strip()
    return text if len(text) <= _EXCERPT_CHARS else text[:_EXCERPT_CHARS] + "..."
