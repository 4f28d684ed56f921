"""Zone sizing: the least intrusion distance C for which verification finds no moving contact.

Bisection on C: each C is a verification run of the same trials (same seed, common random
numbers) in a folder of its own (resumable); a C is *safe* when none of its trials has contact
while moving. A run stops at its first violation. The answer is the smallest safe C found to
the tolerance, with S_a, S_b and the bound that 0 violations in N trials give.
"""

from __future__ import annotations

import dataclasses
import pathlib

from barrierless.scenario import Scenario, scenario_ssm
from barrierless.verification.engine import (
    PRIMARY_PROPERTY,
    RESULTS_FILE,
    RunSpec,
    read_results,
    run_verification,
)
from barrierless.verification.metrics import clopper_pearson_upper


class _Unsafe(Exception):
    """A trial with the property violated: this C is not safe."""


def with_intrusion_distance(scenario: Scenario, C: float) -> Scenario:
    """The scenario with ssm.intrusion_distance = C."""
    return dataclasses.replace(
        scenario, ssm=dataclasses.replace(scenario.ssm, intrusion_distance=float(C))
    )


def check_margin(
    scenario: Scenario, C: float, *, seed: int, trials: int, out: pathlib.Path, **run_kwargs
) -> dict:
    """Runs (or resumes) the verification of ``scenario`` with intrusion distance C.

    Returns:
        ``C``, ``safe``, ``trials_run`` and ``violating_index`` (None when safe).
    """
    spec = RunSpec.from_scenario(with_intrusion_distance(scenario, C), seed=seed, name=f"C={C:.3f}")
    folder = pathlib.Path(out) / f"C_{C:.3f}"
    done = read_results(folder / RESULTS_FILE)
    for index in sorted(done):
        if index < trials and done[index]["verdict"]["violations"][PRIMARY_PROPERTY]:
            return {"C": C, "safe": False, "trials_run": len(done), "violating_index": index}

    def stop_at_violation(result):
        if result["verdict"]["violations"][PRIMARY_PROPERTY]:
            raise _Unsafe(result["index"])

    try:
        run_verification(
            spec, folder, trials=trials, resume=True, on_result=stop_at_violation, **run_kwargs
        )
    except _Unsafe as unsafe:
        return {
            "C": C,
            "safe": False,
            "trials_run": len(read_results(folder / RESULTS_FILE)),
            "violating_index": int(unsafe.args[0]),
        }
    return {"C": C, "safe": True, "trials_run": trials, "violating_index": None}


def size_zones(
    scenario: Scenario,
    *,
    seed: int,
    trials: int,
    out: pathlib.Path,
    low: float = 0.0,
    high: float = 1.2,
    tolerance: float = 0.05,
    on_step=None,
    **run_kwargs,
) -> dict:
    """Bisection for the smallest safe intrusion distance C in [low, high].

    Returns:
        ``C_m`` (None if even ``high`` is unsafe), ``S_a_m``, ``S_b_m``, the bound
        ``violation_rate_upper_95`` of a safe C (0 violations in ``trials``) and ``steps``.
    """
    if not 0 <= low < high:
        raise ValueError(f"low={low!r}, high={high!r}: need 0 <= low < high")
    steps = []

    def check(C):
        step = check_margin(scenario, C, seed=seed, trials=trials, out=out, **run_kwargs)
        steps.append(step)
        if on_step is not None:
            on_step(step)
        return step["safe"]

    if not check(high):
        C = None
    elif check(low):
        C = low
    else:
        lo, hi = low, high
        while hi - lo > tolerance:
            mid = round(0.5 * (lo + hi), 4)
            if check(mid):
                hi = mid
            else:
                lo = mid
        C = hi
    result = {"C_m": C, "trials_per_step": trials, "seed": seed, "tolerance_m": tolerance}
    if C is not None:
        ssm = scenario_ssm(with_intrusion_distance(scenario, C))
        result.update(
            {
                "S_a_m": ssm.S_a_m,
                "S_b_m": ssm.S_b_m,
                "violation_rate_upper_95": clopper_pearson_upper(0, trials),
            }
        )
    result["steps"] = steps
    return result
