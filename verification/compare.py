"""Two verification runs compared trial by trial (``barrierless verify --compare A B``).

Trial INDEX of a run depends on its seed and sampler settings only, so two runs with the same
seed and verification block draw the same walkers for every index, whatever else differs (the
code, the perception, the zones, C). Such trials are *paired*: their verdicts can be compared
one to one, which says far more than two violation rates side by side. For each property the
comparison counts the trials violated by both, by A only and by B only, and gives McNemar's
exact test (the two-sided binomial test of the discordant pairs, p = 1 without any); for the
least separation, the paired differences B - A (how many are exactly 0, their median, mean and
largest magnitude) and the Wilcoxon signed-rank test of the non-zero ones; and how many paired
verdicts are equal in every field (margins, latencies, red entries, ...), with the fields
that differ and in how many trials: a change meant to leave the trials as they were shows
here whether it did. Trials in only one run, or whose walkers differ, are counted and left
out.

Pure functions on the results as ``read_results`` gives them; tests/test_compare_runs.py holds
them to hand-built results.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import binomtest, wilcoxon

from barrierless.verification.judgement import PROPERTIES

# A verdict field one run's verdict lacks (never equal to a value).
_MISSING = object()


def paired_trials(results_a: dict[int, dict], results_b: dict[int, dict]) -> dict:
    """The indices both runs hold, split by whether their walkers are the same.

    Returns:
        ``paired`` (sorted indices with equal walkers), ``different_walkers`` (indices in both
        runs with other walkers), ``only_a`` and ``only_b`` (indices in one run only).
    """
    both = sorted(results_a.keys() & results_b.keys())
    paired = [i for i in both if results_a[i]["walkers"] == results_b[i]["walkers"]]
    return {
        "paired": paired,
        "different_walkers": [
            i for i in both if results_a[i]["walkers"] != results_b[i]["walkers"]
        ],
        "only_a": sorted(results_a.keys() - results_b.keys()),
        "only_b": sorted(results_b.keys() - results_a.keys()),
    }


def mcnemar_exact_p(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p-value of ``only_a`` and ``only_b`` discordant pairs."""
    discordant = only_a + only_b
    if discordant == 0:
        return 1.0
    return float(binomtest(only_a, discordant, 0.5).pvalue)


def compare_runs(results_a: dict[int, dict], results_b: dict[int, dict]) -> dict:
    """The paired comparison of two runs' results (see the module docstring).

    Args:
        results_a, results_b: index -> result (``index``, ``walkers``, ``verdict``), as
            ``engine.read_results`` reads a run's ``trials.jsonl``.

    Returns:
        A JSON-ready dict: ``trials`` (the counts of ``paired_trials``), ``properties``
        (per property both runs judged: ``a``, ``b``, ``both``, ``only_a``, ``only_b``, ``mcnemar_p``, and the
        first ``examples`` of each discordant kind), ``min_separation`` (paired differences
        B - A: ``equal``, ``median_m``, ``mean_m``, ``max_abs_m``, ``wilcoxon_p``, the
        ``largest`` few with their indices), ``verdicts`` (``equal``: paired verdicts equal in
        every field; ``fields``: field -> the paired trials in which it differs, a field one
        verdict lacks counting as different).

    Raises:
        ValueError: no trial is paired.
    """
    split = paired_trials(results_a, results_b)
    paired = split["paired"]
    if not paired:
        raise ValueError(
            "no trial is in both runs with the same walkers: the runs differ in seed or "
            "sampler settings (the verification block), so their trials cannot be paired"
        )
    properties = {}
    # The properties both runs judged (a run of an older version may lack one).
    judged = [
        p
        for p in PROPERTIES
        if all(
            p in results[i]["verdict"]["violations"]
            for results in (results_a, results_b)
            for i in paired
        )
    ]
    for p in judged:
        a = np.array([bool(results_a[i]["verdict"]["violations"][p]) for i in paired])
        b = np.array([bool(results_b[i]["verdict"]["violations"][p]) for i in paired])
        only_a = [i for i, x, y in zip(paired, a, b, strict=True) if x and not y]
        only_b = [i for i, x, y in zip(paired, a, b, strict=True) if y and not x]
        properties[p] = {
            "a": int(a.sum()),
            "b": int(b.sum()),
            "both": int((a & b).sum()),
            "only_a": len(only_a),
            "only_b": len(only_b),
            "mcnemar_p": mcnemar_exact_p(len(only_a), len(only_b)),
            "examples": {"only_a": only_a[:5], "only_b": only_b[:5]},
        }
    separation_a = np.array([results_a[i]["verdict"]["min_separation_m"] for i in paired], float)
    separation_b = np.array([results_b[i]["verdict"]["min_separation_m"] for i in paired], float)
    difference = separation_b - separation_a
    nonzero = difference[difference != 0.0]
    largest = np.argsort(-np.abs(difference), kind="stable")[:5]
    wilcoxon_p = float(wilcoxon(nonzero).pvalue) if len(nonzero) >= 1 else 1.0
    fields: dict[str, int] = {}
    for i in paired:
        verdict_a, verdict_b = results_a[i]["verdict"], results_b[i]["verdict"]
        for field in sorted(verdict_a.keys() | verdict_b.keys()):
            if verdict_a.get(field, _MISSING) != verdict_b.get(field, _MISSING):
                fields[field] = fields.get(field, 0) + 1
    equal = sum(results_a[i]["verdict"] == results_b[i]["verdict"] for i in paired)
    return {
        "trials": {key: len(value) for key, value in split.items()},
        "properties": properties,
        "verdicts": {"equal": int(equal), "fields": dict(sorted(fields.items()))},
        "min_separation": {
            "equal": int((difference == 0.0).sum()),
            "median_m": float(np.median(difference)),
            "mean_m": float(np.mean(difference)),
            "max_abs_m": float(np.max(np.abs(difference))),
            "wilcoxon_p": wilcoxon_p if math.isfinite(wilcoxon_p) else 1.0,
            "largest": [
                {
                    "index": paired[k],
                    "a_m": float(separation_a[k]),
                    "b_m": float(separation_b[k]),
                }
                for k in largest
                if difference[k] != 0.0
            ],
        },
    }


def format_comparison(comparison: dict, name_a: str, name_b: str) -> list[str]:
    """The comparison as lines of text for the terminal."""
    t = comparison["trials"]
    lines = [
        f"A = {name_a}, B = {name_b}: {t['paired']} paired trials (same index, same walkers)"
        + (
            f"; left out: {t['different_walkers']} with other walkers, {t['only_a']} only in A, "
            f"{t['only_b']} only in B"
            if t["different_walkers"] or t["only_a"] or t["only_b"]
            else ""
        ),
        f"  {'property':22s} {'A':>6s} {'B':>6s} {'both':>6s} {'A only':>7s} {'B only':>7s}  "
        "McNemar p",
    ]
    for p, c in comparison["properties"].items():
        lines.append(
            f"  {p:22s} {c['a']:6d} {c['b']:6d} {c['both']:6d} {c['only_a']:7d} {c['only_b']:7d}"
            f"  {c['mcnemar_p']:.3g}"
        )
    s = comparison["min_separation"]
    lines.append(
        f"  least separation B - A: {s['equal']} of {t['paired']} equal; median "
        f"{s['median_m'] * 1000:+.1f} mm, mean {s['mean_m'] * 1000:+.1f} mm, largest "
        f"{s['max_abs_m'] * 1000:.1f} mm; Wilcoxon p {s['wilcoxon_p']:.3g}"
    )
    v = comparison["verdicts"]
    differing = ", ".join(f"{field} ({n})" for field, n in v["fields"].items())
    lines.append(
        f"  verdicts equal in every field: {v['equal']} of {t['paired']}"
        + (f"; fields that differ (trials): {differing}" if differing else "")
    )
    return lines
