"""The default cell's verification trials, as the benchmarks that time them build them.

``built_spec`` gives the engine's RunSpec of the shipped default cell (two_operators: five
ceiling cameras, the fused surrogate and the world tracker) with the kinematic arm, the
throughput configuration of issue 9, and builds this thread's cells for every operator count
first, so that no build falls inside a timing. Imported by the benchmark scripts beside it
(``python benchmarks/NAME.py`` puts this folder on the path).
"""

import argparse

from barrierless.scenario_loading import load_scenario
from barrierless.verification import engine

TEXT = "{perception: surrogate, station: {arm: kinematic}}"


def built_spec(
    duration: float = 10.0, seed: int = 0, judges: tuple[str, ...] = ("auto",)
) -> engine.RunSpec:
    """The default cell's RunSpec, its cells built for 1 .. operators_max operators, once per
    way of judging in ``judges`` (engine.JUDGES: "auto" judges this cell after its runs)."""
    spec = engine.RunSpec.from_scenario(
        load_scenario("two_operators", scenario_text=TEXT), seed=seed, duration=duration
    )
    for judge in judges:
        for slots in range(1, spec.scenario().verification.operators_max + 1):
            engine.worker_cell(spec.scenario_yaml, slots=slots, judge=judge)
    return spec


def trial_parser(doc: str, trials: int) -> argparse.ArgumentParser:
    """An argument parser with the script's docstring and ``--trials``, ``--duration``."""
    parser = argparse.ArgumentParser(
        description=doc, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--trials", type=int, default=trials, help=f"trials of each ({trials})")
    parser.add_argument("--duration", type=float, default=10.0, help="simulated s per trial")
    return parser
