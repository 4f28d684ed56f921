"""The Monte-Carlo engine: trials drawn from (seed, index), run on built-once cells, streamed.

A run is a :class:`RunSpec` (the scenario as YAML, the seed, the trial duration). Trial
``index`` is drawn by :func:`barrierless.verification.sampler.sample_trial` from (seed, index)
alone and judged by :func:`barrierless.verification.judgement.judge_trial`; its result is one
JSON line of ``trials.jsonl``, written as soon as the trial finishes, whichever worker ran it.
Each worker process (or thread) builds the cell once and runs trial after trial on it
(:class:`TrialRunner`). Workers are a local process pool, or a dask.distributed cluster.

A run folder holds ``run.json`` (the spec; a resumed run must match it), ``scenario.yaml`` and
``trials.jsonl``. Resuming reads the indices already there and runs the others only. The files
are read and checked by :mod:`barrierless.verification.run_files` (a damaged one is refused).

With the kinematic arm a worker's cell has no separation monitor: each trial is judged after
its run from the logged plant positions (:func:`judge_log`, ``diagrams.trial_judge``; the same
verdicts at a fraction of the geometry's cost). A run logs its trials at the control period
(:func:`logged_at_control_period`), not at the scenario's finer log period: every signal the
judgement reads (true operator states, arm command and state of the kinematic arm, stop
request, separation or plant positions) changes only at the control period's instants, so those
samples hold every value once, and the loggers add no event times of their own (40 % of a
trial's simulator steps otherwise).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import hashlib
import json
import math
import multiprocessing
import os
import pathlib
import threading
import time
from collections.abc import Callable, Iterable

import numpy as np

from barrierless.scenario import Scenario, ScenarioError
from barrierless.scenario_checks import duration_problem
from barrierless.scenario_loading import load_scenario, scenario_to_yaml
from barrierless.verification.judgement import (
    JUDGED_AFTER_SIGNALS,
    JUDGED_SIGNALS,
    PROPERTIES,
    judge_trial,
)
from barrierless.verification.run_files import (
    RESULTS_FILE,
    RUN_FILE,
    SCENARIO_FILE,
    read_results,
    read_run_record,
)
from barrierless.verification.sampler import Trial, sample_trial

# The property whose violation is the run's headline (SSM exists to prevent it).
PRIMARY_PROPERTY = "contact_while_moving"
# How a worker's cell is judged (worker_cell): "monitor", the SeparationMonitor in the loop;
# "after", the trial judge after each run (diagrams.trial_judge; kinematic arm, log at the
# control period); "auto", after where that holds, the monitor otherwise (judged_after).
JUDGES = ("auto", "monitor", "after")


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """What identifies a verification run: every trial follows from it and its index.

    Attributes:
        scenario_yaml: the scenario as run (``scenario_to_yaml``), operators replaced per trial.
        seed: the run's seed.
        duration: simulated time of each trial, s.
        scenario_name: a label for reports.
    """

    scenario_yaml: str
    seed: int
    duration: float
    scenario_name: str = ""

    @staticmethod
    def from_scenario(
        scenario: Scenario, *, seed: int, duration: float | None = None, name: str = ""
    ) -> RunSpec:
        """The spec of a run of ``scenario`` (duration: ``verification.trial_duration``), its
        trials logged at the control period (:func:`logged_at_control_period`)."""
        scenario = logged_at_control_period(scenario)
        if duration is None:
            duration = scenario.verification.trial_duration
        problem = (
            duration_problem(duration, scenario.rates.control_period)
            if isinstance(duration, int | float)
            else "must be a number of seconds"
        )
        if problem:
            raise ScenarioError("command line", "duration", duration, problem)
        return RunSpec(
            scenario_yaml=scenario_to_yaml(scenario),
            seed=int(seed),
            duration=float(duration),
            scenario_name=name,
        )

    def key(self) -> str:
        """A digest of what decides the trials (the name is only a label)."""
        text = json.dumps([self.scenario_yaml, self.seed, self.duration])
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def scenario(self) -> Scenario:
        """The scenario, loaded back from its YAML (cached: do not modify it)."""
        return _scenario_from_yaml(self.scenario_yaml)


def logged_at_control_period(scenario: Scenario) -> Scenario:
    """``scenario`` with ``rates.log_period`` set to ``rates.control_period``.

    The judgement (:func:`judge_trial`) reads the true operator states, the arm's joint state
    and command, the stop request and the separation: all of them discrete state updated at
    the control period's instants (the operators, the trajectory source, the supervisor, the
    separation monitor; with the kinematic arm the measured state is the command). Logged at
    those instants, each value is recorded exactly once, where the scenario's 1/128 s samples
    record the same values, some twice, at times up to one control period later. So the
    least separation, contact and contact while moving are the same either way; times (red
    entry to standstill, the measured latencies) move by less than a control period, and the
    robot's speed toward an operator is differenced over equal steps, where at 1/128 s a
    repeated sample halves it (README, Throughput, has the measured differences). The dynamic
    arm's state also moves between those instants; it is then sampled every 8 ms, not 7.8 ms.
    """
    rates = dataclasses.replace(scenario.rates, log_period=scenario.rates.control_period)
    return dataclasses.replace(scenario, rates=rates)


@functools.lru_cache(maxsize=4)
def _scenario_from_yaml(scenario_yaml: str) -> Scenario:
    return load_scenario(None, scenario_text=scenario_yaml)


@dataclasses.dataclass
class _Worker:
    runner: object
    routine_period: float
    p_WBase: np.ndarray
    judge: object = None  # the TrialJudge of a cell judged after its runs, else None


# Built cells, per thread of each worker process (a Drake Context is not shared by threads).
_LOCAL = threading.local()


def forget_cells() -> None:
    """Drops this thread's built cells (the next trial builds its cell anew)."""
    _LOCAL.cells = {}


def judged_after(scenario: Scenario, judge: str = "auto") -> bool:
    """Whether a worker's cell of ``scenario`` is judged after its runs (see :data:`JUDGES`).

    "auto" judges after the runs where that can be done: the kinematic arm, logged at the
    control period (:func:`logged_at_control_period`, as every RunSpec made by
    :meth:`RunSpec.from_scenario` is).

    Raises:
        ValueError: an unknown ``judge``, or "after" for the dynamic arm (its plant moves
            between the logged instants: only the monitor sees it where it was) or for a log
            not sampled at the control period.
    """
    if judge not in JUDGES:
        raise ValueError(f"judge={judge!r} must be one of {JUDGES}")
    kinematic = scenario.station.arm == "kinematic"
    at_control_period = scenario.rates.log_period == scenario.rates.control_period
    if judge == "after" and not kinematic:
        raise ValueError(
            f"judge='after' needs the kinematic arm (station.arm is {scenario.station.arm!r})"
        )
    if judge == "after" and not at_control_period:
        raise ValueError(
            f"judge='after' needs the log at the control period (rates.log_period is "
            f"{scenario.rates.log_period!r}, rates.control_period "
            f"{scenario.rates.control_period!r})"
        )
    return judge == "after" or (judge == "auto" and kinematic and at_control_period)


def worker_cell(
    scenario_yaml: str,
    slots: int | None = None,
    *,
    every_signal: bool = False,
    judge: str = "auto",
) -> _Worker:
    """This thread's built cell of a scenario with ``slots`` operator slots (default
    ``verification.operators_max``). A trial runs on the cell with as many slots as it has
    operators: unused slots stand parked and change nothing but the judge's work
    (tests/test_trials.py), which grows with the slots. The cell logs what the judgement
    reads (``JUDGED_SIGNALS``, or ``JUDGED_AFTER_SIGNALS`` where it is judged after its runs:
    ``judge``, see :data:`JUDGES`), or with ``every_signal`` all the cell's signals (the same
    trials: loggers only record)."""
    cache = getattr(_LOCAL, "cells", None)
    if cache is None:
        cache = _LOCAL.cells = {}
    if slots is None:
        slots = _scenario_from_yaml(scenario_yaml).verification.operators_max
    after = judged_after(_scenario_from_yaml(scenario_yaml), judge)
    key = (scenario_yaml, int(slots), bool(every_signal), after)
    if key not in cache:
        # Deferred: the cell's modules take seconds to import (not needed to read results).
        from barrierless.diagrams.cell import build_cell
        from barrierless.diagrams.simulate import TrialRunner
        from barrierless.diagrams.trial_judge import TrialJudge

        # Built without the scenario's own operators: every trial brings its own.
        scenario = dataclasses.replace(_scenario_from_yaml(scenario_yaml), operators=[])
        logged = JUDGED_AFTER_SIGNALS if after else JUDGED_SIGNALS
        cell = build_cell(
            scenario,
            max_operators=int(slots),
            logged_signals=None if every_signal else logged,
            separation_monitor=not after,
        )
        runner = TrialRunner(cell)
        planner_context = cell.planner.GetMyContextFromRoot(runner.simulator.get_context())
        period = float(cell.planner.get_path(planner_context).duration)
        for other in [k for k in cache if k[0] != scenario_yaml]:
            del cache[other]  # a worker serves one run at a time
        cache[key] = _Worker(
            runner=runner,
            routine_period=period,
            p_WBase=cell.p_WBase,
            judge=TrialJudge(scenario, num_slots=int(slots)) if after else None,
        )
    return cache[key]


def judge_log(worker: _Worker, log) -> dict:
    """The verdict (:func:`judge_trial`) of a trial run on ``worker``'s cell: from the log's
    separation, or, in a cell judged after its runs, from its trial judge's bounds and exact
    distances (the same verdict: tests/test_trial_judge.py)."""
    bounds = worker.judge.separation_bounds(log) if worker.judge is not None else None
    return judge_trial(log, p_WBase=worker.p_WBase, separation_bounds=bounds)


def draw_trial(spec: RunSpec, index: int, *, routine_period: float, p_base_xy) -> Trial:
    """Trial ``index`` of ``spec`` (the sampler, given the cell's routine period and base)."""
    return sample_trial(
        spec.scenario(),
        seed=spec.seed,
        index=index,
        routine_period=routine_period,
        p_base_xy=p_base_xy,
    )


def trial_scenario(spec: RunSpec, index: int) -> tuple[Scenario, Trial]:
    """The scenario that replays trial ``index`` alone (operators, noise seed and duration set)."""
    worker = worker_cell(spec.scenario_yaml, slots=1)
    trial = draw_trial(
        spec, index, routine_period=worker.routine_period, p_base_xy=worker.p_WBase[:2]
    )
    scenario = dataclasses.replace(
        spec.scenario(),
        operators=trial.operators,
        random_seed=trial.noise_seed,
        duration=spec.duration,
    )
    return scenario, trial


def run_trial(spec: RunSpec, index: int, *, judge: str = "auto") -> dict:
    """Draws, runs and judges trial ``index`` of ``spec`` on this thread's built cell
    (``judge``: how, see :data:`JUDGES`; every choice gives the same verdict).

    Returns:
        The JSON-ready result: ``index``, ``noise_seed``, ``walkers`` (what was drawn),
        ``verdict`` (see :func:`judge_trial`), ``wall_s``.
    """
    worker = worker_cell(spec.scenario_yaml, slots=1, judge=judge)
    trial = draw_trial(
        spec, index, routine_period=worker.routine_period, p_base_xy=worker.p_WBase[:2]
    )
    start = time.perf_counter()
    worker = worker_cell(spec.scenario_yaml, slots=len(trial.operators), judge=judge)
    log = worker.runner.run(
        operators=trial.operators, seed=trial.noise_seed, duration=spec.duration
    )
    verdict = judge_log(worker, log)
    return _json_ready(
        {
            "index": int(index),
            "noise_seed": trial.noise_seed,
            "routine_period_s": worker.routine_period,
            "walkers": trial.walkers,
            "verdict": verdict,
            "wall_s": time.perf_counter() - start,
        }
    )


def _run_trials(spec: RunSpec, indices: list[int]) -> list[dict]:
    """A chunk of trials on one worker."""
    return [run_trial(spec, i) for i in indices]


def _json_ready(value):
    if isinstance(value, dict):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return value


# The most trials a run may ask for (ten million: weeks on two cores; more only fill memory).
MAX_TRIALS = 10_000_000
# The file whose presence marks a folder as a `barrierless simulate` report (written last).
SIMULATE_REPORT = "summary.json"


def _open_run(spec: RunSpec, out: pathlib.Path, *, resume: bool) -> dict[int, dict]:
    out.mkdir(parents=True, exist_ok=True)
    run_file, results_file = out / RUN_FILE, out / RESULTS_FILE
    if run_file.exists():
        if not resume:
            raise ScenarioError(
                str(run_file),
                "out",
                str(out),
                "holds a verification run already: pass --resume to go on with it, or choose "
                "another --out",
            )
        recorded = read_run_record(run_file)
        if recorded["key"] != spec.key():
            raise ScenarioError(
                str(run_file),
                "key",
                recorded["key"],
                f"was run with another scenario, seed or duration (this one: {spec.key()}); "
                "--resume needs the same ones",
            )
        return read_results(results_file, repair=True)
    if (out / SIMULATE_REPORT).exists():
        raise ScenarioError(
            str(out),
            "out",
            str(out),
            f"holds a simulate report ({SIMULATE_REPORT}), whose files a run would overwrite: "
            "choose another --out",
        )
    if results_file.exists() and results_file.stat().st_size > 0:
        raise ScenarioError(
            str(results_file),
            "out",
            str(out),
            f"holds trial results but no {RUN_FILE}: they belong to a run that cannot be "
            "checked against this one; move them away or choose another --out",
        )
    run_file.write_text(
        json.dumps(
            {
                "key": spec.key(),
                "scenario_name": spec.scenario_name,
                "seed": spec.seed,
                "duration_s": spec.duration,
                "scenario_yaml": spec.scenario_yaml,
            },
            indent=2,
        )
        + "\n"
    )
    (out / SCENARIO_FILE).write_text(spec.scenario_yaml)
    return {}


def load_run(out: pathlib.Path, *, option: str = "replay") -> RunSpec:
    """The spec of the run in folder ``out``.

    Args:
        out: the run folder.
        option: the command-line option that named the folder (``replay``, ``compare``): the
            field of the error where ``out`` holds no run.

    Raises:
        ScenarioError: ``out`` holds no run.json, a damaged one
            (:func:`~barrierless.verification.run_files.read_run_record`), or one whose
            scenario does not load (named as run.json's).
    """
    run_file = pathlib.Path(out) / RUN_FILE
    if not run_file.is_file():
        raise ScenarioError(str(run_file), option, str(out), "is not a verification run folder")
    recorded = read_run_record(run_file)
    spec = RunSpec(
        scenario_yaml=recorded["scenario_yaml"],
        seed=recorded["seed"],
        duration=float(recorded["duration_s"]),
        scenario_name=recorded.get("scenario_name", ""),
    )
    try:
        spec.scenario()  # loaded here, so that a bad one is blamed on run.json
    except ScenarioError as e:
        raise ScenarioError(
            str(run_file), f"scenario_yaml: {e.field}", e.value, e.problem
        ) from None
    return spec


def _chunks(indices: list[int], size: int) -> list[list[int]]:
    return [indices[i : i + size] for i in range(0, len(indices), size)]


def _single_thread_environment() -> dict:
    """Environment for worker processes: one BLAS / OpenMP / torch thread each."""
    return {k: "1" for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}


def _process_pool_results(spec, chunks, workers) -> Iterable[list[dict]]:
    saved = {k: os.environ.get(k) for k in _single_thread_environment()}
    os.environ.update(_single_thread_environment())
    try:
        pool = concurrent.futures.ProcessPoolExecutor(
            max_workers=workers, mp_context=multiprocessing.get_context("spawn")
        )
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    futures = [pool.submit(_run_trials, spec, chunk) for chunk in chunks]
    finished = False
    try:
        for future in concurrent.futures.as_completed(futures):
            yield future.result()
        finished = True
    finally:
        if not finished:
            # Interrupted: the trials in flight are lost anyway (a resume reruns them), so
            # the workers stop now rather than finish the calls already queued to them.
            for process in list((pool._processes or {}).values()):
                process.terminate()
        pool.shutdown(wait=finished, cancel_futures=True)


def _dask_results(spec, chunks, client) -> Iterable[list[dict]]:
    from distributed import as_completed  # deferred: dask is only needed with a scheduler

    futures = [client.submit(_run_trials, spec, chunk, pure=False) for chunk in chunks]
    try:
        for future in as_completed(futures):
            yield future.result()
    finally:
        client.cancel(futures)


def run_verification(
    spec: RunSpec,
    out: pathlib.Path,
    *,
    trials: int,
    workers: int = 1,
    client=None,
    resume: bool = False,
    chunk_size: int = 1,
    progress: bool = True,
    on_result: Callable[[dict], None] | None = None,
) -> list[dict]:
    """Runs trials 0 .. trials-1 of ``spec`` into folder ``out`` (see the module docstring).

    Args:
        spec: the run.
        out: the run folder.
        trials: how many trials the run has (a resumed run may ask for more).
        workers: local worker processes (1: in this process); ignored with ``client``.
        client: a ``distributed.Client``: the trials run on its cluster.
        resume: go on with the run already in ``out`` (same spec), running only the trials
            not in its results file.
        chunk_size: trials per task sent to a worker.
        progress: a progress bar on stderr with the running violation count.
        on_result: called with each result as it is written.

    Returns:
        The results of trials 0 .. trials-1, by index.

    Raises:
        ScenarioError: ``out`` holds another run, or a run without ``resume``, or a damaged
            one (run.json, or a complete line of trials.jsonl, that is not what a run writes).
        KeyboardInterrupt: after writing every finished trial (resume goes on from there).
    """
    if not 1 <= trials <= MAX_TRIALS:
        raise ScenarioError("command line", "trials", trials, f"must be in [1, {MAX_TRIALS:,}]")
    if workers < 1:
        raise ScenarioError("command line", "workers", workers, "must be >= 1")
    out = pathlib.Path(out)
    done = _open_run(spec, out, resume=resume)
    pending = [i for i in range(trials) if i not in done]
    chunks = _chunks(pending, max(1, int(chunk_size)))
    if client is not None:
        batches = _dask_results(spec, chunks, client)
    elif workers > 1:
        batches = _process_pool_results(spec, chunks, workers)
    else:
        batches = (_run_trials(spec, chunk) for chunk in chunks)

    bar = None
    counts = {
        p: sum(bool(r["verdict"]["violations"][p]) for i, r in done.items() if i < trials)
        for p in PROPERTIES
    }
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=trials, initial=trials - len(pending), unit="trial", desc="verify")
        bar.set_postfix_str(_postfix(counts))
    with (out / RESULTS_FILE).open("a") as f:
        try:
            for batch in batches:
                for result in batch:
                    f.write(json.dumps(result) + "\n")
                    f.flush()
                    os.fsync(f.fileno())
                    done[result["index"]] = result
                    for p in PROPERTIES:
                        counts[p] += bool(result["verdict"]["violations"][p])
                    if on_result is not None:
                        on_result(result)
                    if bar is not None:
                        bar.update(1)
                        bar.set_postfix_str(_postfix(counts))
        finally:
            if bar is not None:
                bar.close()
            if hasattr(batches, "close"):
                batches.close()  # stops the workers at once when interrupted
    return [done[i] for i in range(trials)]


def _postfix(counts: dict) -> str:
    """The running violation counts (the headline property first)."""
    others = ", ".join(f"{p} {counts[p]}" for p in PROPERTIES if p != PRIMARY_PROPERTY)
    return f"violations: {PRIMARY_PROPERTY} {counts[PRIMARY_PROPERTY]} ({others})"
