"""Falsification: a cross-entropy search over an approach's parameters for the least robustness.

The robustness of a trial is its least operator-robot distance while the arm moves (negative:
moving contact). The search draws a population of single-operator worst-case approaches
(bearing, start phase over the routine's loop, height, body radius) from a Gaussian, keeps the
best (lowest) ones and refits the Gaussian to them, iteration after iteration (the
cross-entropy method, Rubinstein 1999). Its samples are chosen, not i.i.d. draws of the
sampler, so they never feed the probability bound of `barrierless verify`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from barrierless.scenario import Operator, Scenario
from barrierless.verification.sampler import approach_path, keep_out_footprint

PARAMETERS = ("bearing_deg", "phase", "height_m", "body_radius_m")
# Robustness of a trial in which the arm never moved (nothing to falsify), m.
NEVER_MOVED_M = 10.0


def parameter_bounds(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds of :data:`PARAMETERS` from the scenario's verification block."""
    v = scenario.verification
    if v.bearings_deg:
        low_b = min(lo for lo, _ in v.bearings_deg)
        high_b = max(hi for _, hi in v.bearings_deg)
    else:
        low_b, high_b = -180.0, 180.0
    lower = np.array([low_b, 0.0, v.height_range[0], v.body_radius_range[0]])
    upper = np.array([high_b, 1.0, v.height_range[1], v.body_radius_range[1]])
    return lower, upper


def approach_operator(
    scenario: Scenario, x, *, routine_period: float, p_base_xy, dwell: float = 2.0
) -> Operator:
    """The single approaching operator of parameter vector ``x`` (see :data:`PARAMETERS`)."""
    bearing, phase, height, radius = (float(v) for v in x)
    v = scenario.verification
    path, _ = approach_path(
        p_base_xy=p_base_xy,
        bearing_deg=bearing,
        body_radius=radius,
        speed=v.approach_speed,
        start_distance=v.start_distance,
        dwell=dwell,
        rect=keep_out_footprint(scenario),
        guards=scenario.guards,
    )
    return Operator(
        name="falsifier",
        height=height,
        body_radius=radius,
        start_time=phase * routine_period,
        path=path,
    )


def robustness(verdict: dict) -> float:
    """The least separation while the arm moved (m); NEVER_MOVED_M if it never moved."""
    value = float(verdict["min_separation_while_moving_m"])
    return value if math.isfinite(value) else NEVER_MOVED_M


@dataclasses.dataclass
class SearchResult:
    """What the cross-entropy search found.

    Attributes:
        best_x: the parameters of the lowest robustness found.
        best_value: that robustness.
        history: per iteration, the best and the elite mean robustness and the Gaussian's mean.
        evaluations: trials run.
    """

    best_x: np.ndarray
    best_value: float
    history: list[dict]
    evaluations: int


def cross_entropy_search(
    evaluate: Callable[[np.ndarray], float],
    *,
    lower: np.ndarray,
    upper: np.ndarray,
    seed: int,
    population: int = 16,
    elite: int = 4,
    iterations: int = 6,
    smoothing: float = 0.7,
    on_iteration: Callable[[dict], None] | None = None,
) -> SearchResult:
    """Minimizes ``evaluate`` over the box [lower, upper] by the cross-entropy method.

    Args:
        evaluate: x -> value to minimize.
        lower, upper: the box.
        seed: seed of the search's own draws.
        population: candidates per iteration.
        elite: how many of the best candidates the Gaussian is refitted to.
        iterations: how many iterations.
        smoothing: weight of the new mean and deviation against the old ones.
        on_iteration: called with each iteration's history entry.
    """
    if not 1 <= elite <= population:
        raise ValueError(f"elite={elite!r} must be in [1, population={population!r}]")
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    rng = np.random.default_rng(seed)
    mean, std = (lower + upper) / 2, (upper - lower) / 2
    best_x, best_value, history, count = None, math.inf, [], 0
    for iteration in range(iterations):
        X = np.clip(mean + std * rng.standard_normal((population, len(mean))), lower, upper)
        values = np.array([evaluate(x) for x in X])
        count += len(X)
        order = np.argsort(values)
        if values[order[0]] < best_value:
            best_value, best_x = float(values[order[0]]), X[order[0]].copy()
        chosen = X[order[:elite]]
        mean = smoothing * chosen.mean(axis=0) + (1 - smoothing) * mean
        std = smoothing * chosen.std(axis=0) + (1 - smoothing) * std
        entry = {
            "iteration": iteration,
            "best_m": best_value,
            "elite_mean_m": float(values[order[:elite]].mean()),
            "mean": mean.tolist(),
        }
        history.append(entry)
        if on_iteration is not None:
            on_iteration(entry)
    return SearchResult(best_x=best_x, best_value=best_value, history=history, evaluations=count)
