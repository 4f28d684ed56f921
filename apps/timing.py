"""`barrierless evaluate timing`: the paper's reaction and stop times, stage by stage."""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib

from barrierless.diagrams.simulate import simulate
from barrierless.scenario import Scenario, camera_rate
from barrierless.verification.timing import (
    PAPER,
    measure_timing,
    summarize_timing,
    timing_scenario,
)


def run_timing(
    base: Scenario,
    *,
    people: list[int],
    changes: int,
    perception: str,
    out: pathlib.Path,
    progress: bool = True,
) -> dict:
    """Runs the walk for each head count, writes DIR/timing.json and returns it."""
    report = {"perception": perception, "changes": changes, "runs": {}}
    for count in people:
        scenario = timing_scenario(
            dataclasses.replace(base, perception=perception), people=count, changes=changes
        )
        log = simulate(scenario=scenario, progress=progress)
        fps, capture_offset = camera_rate(scenario)
        results = measure_timing(log, capture_period=1.0 / fps, capture_offset=capture_offset)
        report["runs"][str(count)] = {
            "summary": summarize_timing(results),
            "changes": results,
            "simulated_s": log.simulated_s,
        }
    out.mkdir(parents=True, exist_ok=True)
    (out / "timing.json").write_text(json.dumps(report, indent=1, default=_json_number))
    return report


def _json_number(value):
    return None if isinstance(value, float) and not math.isfinite(value) else value


def timing_table(report: dict) -> str:
    """Markdown: ours (mean / p95) beside the paper's, per head count, every stage."""
    lines = [
        "| people | measure | ours, mean | ours, 95th pct. | paper |",
        "|---|---|---|---|---|",
    ]
    rows = (
        ("reaction", "paper_measure", "reaction: zone change -> speed command", "reaction_ms"),
        ("reaction", "robot", "  then: speed command -> joint speed change", None),
        (
            "reaction",
            "total_from_true_crossing",
            "  from the true crossing to joint speed change",
            None,
        ),
        ("stop", "paper_measure", "stop: red signal -> standstill", "stop_ms"),
        ("stop", "capture_wait", "  capture wait after the true crossing", None),
        ("stop", "processing", "  processing (capture -> zone signal)", None),
        ("stop", "supervisor", "  supervisor (zone signal -> stop command)", None),
        ("stop", "robot", "  robot (stop command -> standstill)", None),
        ("stop", "total_from_true_crossing", "  from the true crossing to standstill", None),
    )
    for count, run in report["runs"].items():
        for kind, stage, label, paper_key in rows:
            stats = run["summary"][kind][stage]
            paper = f"{PAPER[paper_key][int(count)]:.1f} ms" if paper_key else "-"
            lines.append(
                f"| {count} | {label} | {stats['mean_ms']:.1f} ms | {stats['p95_ms']:.1f} ms "
                f"| {paper} |"
            )
    return "\n".join(lines) + "\n"
