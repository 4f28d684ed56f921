"""The report of a verification run: verification.json and its plots, from the trial results.

Pure functions of the results (the JSON lines of trials.jsonl) apart from the file writing.
"""

from __future__ import annotations

import json
import math
import pathlib

import numpy as np

from barrierless.verification.judgement import PROPERTIES
from barrierless.verification.metrics import clopper_pearson_upper

CONFIDENCE = 0.95
QUANTILES = (0.0, 0.001, 0.01, 0.05, 0.1, 0.25, 0.5)
WORST_TRIALS = 10


def _number(value) -> float:
    """A result's number back from JSON (``null`` is NaN, ``"inf"`` is infinity)."""
    return float("nan") if value is None else float(value)


def replay_command(out: pathlib.Path | str, index: int) -> str:
    """The command that writes the simulate report of one trial."""
    return f"barrierless verify --replay {out} {int(index)}"


def summarize_results(results: list[dict], *, out: pathlib.Path | str, header: dict) -> dict:
    """verification.json's content.

    Args:
        results: the trials' results (``engine.run_trial``), any order.
        out: the run folder (for the replay commands).
        header: run facts to put first (scenario, mode, perception, seed, ...).
    """
    n = len(results)
    if n == 0:
        raise ValueError("no trial results to summarize")
    violations = {p: sum(bool(r["verdict"]["violations"][p]) for r in results) for p in PROPERTIES}
    least = np.array([_number(r["verdict"]["min_separation_m"]) for r in results])
    walls = np.array([_number(r.get("wall_s")) for r in results])
    ranked = sorted(results, key=lambda r: _number(r["verdict"]["min_separation_m"]))
    worst = [
        {
            "index": r["index"],
            "min_separation_m": _number(r["verdict"]["min_separation_m"]),
            "violations": [p for p in PROPERTIES if r["verdict"]["violations"][p]],
            "closest_bearing_deg": r["verdict"].get("closest_bearing_deg"),
            "walkers": r["walkers"],
            "replay": replay_command(out, r["index"]),
        }
        for r in ranked[:WORST_TRIALS]
    ]
    return {
        **header,
        "trials": n,
        "violations": violations,
        "violation_rate": {p: violations[p] / n for p in PROPERTIES},
        f"violation_rate_upper_{round(100 * CONFIDENCE)}": {
            p: clopper_pearson_upper(violations[p], n, CONFIDENCE) for p in PROPERTIES
        },
        "bound": (
            f"one-sided {round(100 * CONFIDENCE)} % Clopper-Pearson upper bound on the "
            "probability of a violation per trial, the trials i.i.d. draws of the sampler"
        ),
        "min_separation_quantiles_m": {f"{q:g}": float(np.quantile(least, q)) for q in QUANTILES},
        "mean_trial_wall_s": float(np.nanmean(walls)) if np.isfinite(walls).any() else None,
        "worst_trials": worst,
    }


def _bearing_and_phase(results: list[dict]):
    """Per trial: the bearing of the operator closest at the least separation and its start
    phase (NaN when it is not known)."""
    bearings, phases = [], []
    for r in results:
        verdict = r["verdict"]
        bearings.append(_number(verdict.get("closest_bearing_deg")))
        j = verdict.get("closest_operator", -1)
        walkers = r["walkers"]
        phases.append(_number(walkers[j]["phase"]) if 0 <= j < len(walkers) else float("nan"))
    return np.array(bearings), np.array(phases)


def plot_verification(results: list[dict], out: pathlib.Path) -> list:
    """min_separation.png, violations_by_bearing.png, violations_by_phase.png into ``out``."""
    import matplotlib

    matplotlib.use("Agg")  # only inside the function: no import-time side effect
    import matplotlib.pyplot as plt

    out = pathlib.Path(out)
    written = []
    least = np.array([_number(r["verdict"]["min_separation_m"]) for r in results])
    bad = np.array([bool(r["verdict"]["violations"]["contact_while_moving"]) for r in results])

    fig, ax = plt.subplots(figsize=(7, 4))
    bins = np.linspace(min(-0.3, np.nanmin(least)), max(1.0, np.nanmax(least)), 50)
    ax.hist(least[~bad], bins=bins, color="tab:blue", label="no contact while moving")
    ax.hist(least[bad], bins=bins, color="tab:red", label="contact while moving")
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_xlabel("least operator-robot distance in the trial, m")
    ax.set_ylabel("trials")
    ax.set_title(f"{len(results)} trials")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "min_separation.png", dpi=110)
    plt.close(fig)
    written.append(out / "min_separation.png")

    bearings, phases = _bearing_and_phase(results)
    edges = np.radians(np.linspace(-180, 180, 25))
    fig = plt.figure(figsize=(5.5, 5.5))
    ax = fig.add_subplot(projection="polar")
    width = edges[1] - edges[0]
    known = np.isfinite(bearings)
    all_counts, _ = np.histogram(np.radians(bearings[known]), bins=edges)
    bad_counts, _ = np.histogram(np.radians(bearings[known & bad]), bins=edges)
    ax.bar(edges[:-1], all_counts, width=width, align="edge", color="0.8", label="all trials")
    ax.bar(
        edges[:-1],
        bad_counts,
        width=width,
        align="edge",
        color="tab:red",
        label="contact while moving",
    )
    ax.set_title("bearing of the closest operator (world, from +x)", fontsize=9)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "violations_by_bearing.png", dpi=110)
    plt.close(fig)
    written.append(out / "violations_by_bearing.png")

    fig, ax = plt.subplots(figsize=(7, 4))
    phase_bins = np.linspace(0.0, 1.0, 21)
    known = np.isfinite(phases)
    ax.hist(phases[known], bins=phase_bins, color="0.8", label="all trials")
    ax.hist(phases[known & bad], bins=phase_bins, color="tab:red", label="contact while moving")
    ax.set_xlabel("start phase of the closest operator (start time / routine period)")
    ax.set_ylabel("trials")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "violations_by_phase.png", dpi=110)
    plt.close(fig)
    written.append(out / "violations_by_phase.png")
    return written


def _json_ready(value):
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_verification(results: list[dict], out: pathlib.Path, *, header: dict) -> dict:
    """Writes verification.json and the plots; returns the summary."""
    out = pathlib.Path(out)
    summary = summarize_results(results, out=out, header=header)
    plot_verification(results, out)
    (out / "verification.json").write_text(json.dumps(_json_ready(summary), indent=2) + "\n")
    return summary
