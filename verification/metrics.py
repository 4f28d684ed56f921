"""Judgement of a run: pure numpy functions of logged arrays (tested on hand-built logs)."""

from __future__ import annotations

import numpy as np

from barrierless.zone_names import ZONE_NAMES, Zone, classify_distances

# A joint speed below this counts as standstill, rad/s.
STANDSTILL_SPEED = 1e-2


def sample_durations(times: np.ndarray, period: float) -> np.ndarray:
    """How long each sample stands for: the gap to the next sample (the last one: `period`)."""
    times = np.asarray(times, dtype=float)
    if len(times) == 0:
        return np.zeros(0)
    return np.append(np.diff(times), period)


def time_in_zone(times: np.ndarray, zones: np.ndarray, period: float) -> dict[str, float]:
    """Seconds spent in each zone, from a zone per sample.

    Samples with Zone.NONE (nobody in the cell) count as green, the speed an empty cell runs at.
    """
    dt = sample_durations(times, period)
    z = np.where(np.asarray(zones) == int(Zone.NONE), int(Zone.GREEN), np.asarray(zones)).astype(
        int
    )
    return {name: float(dt[z == value].sum()) for value, name in ZONE_NAMES.items()}


def zone_sequence(zones: np.ndarray) -> list[str]:
    """The zones in the order visited, repeats collapsed (empty slots skipped)."""
    sequence: list[str] = []
    for value in np.asarray(zones).astype(int):
        if value == int(Zone.NONE):
            continue
        name = ZONE_NAMES[value]
        if not sequence or sequence[-1] != name:
            sequence.append(name)
    return sequence


def ground_truth_zones(
    operator_states: np.ndarray, p_WBase_xy: np.ndarray, *, S_a: float, S_b: float
) -> np.ndarray:
    """Zones (T, N) of the true operator positions (T, N, 4) around the robot base."""
    states = np.asarray(operator_states, dtype=float)
    d = np.linalg.norm(states[..., 0:2] - np.asarray(p_WBase_xy).reshape(1, 1, 2), axis=-1)
    d = np.where(states[..., 3] > 0.5, d, np.nan)
    return classify_distances(d, S_a=S_a, S_b=S_b)


def time_weighted_mean(times: np.ndarray, values: np.ndarray, period: float) -> float:
    """Mean of a sampled signal, each sample weighted by the time it stands for."""
    dt = sample_durations(times, period)
    if dt.sum() <= 0:
        return float("nan")
    return float(np.sum(np.asarray(values, dtype=float) * dt) / dt.sum())


def count_rising_edges(flags: np.ndarray) -> int:
    """How many times a 0/1 signal switches on (a start at 1 counts)."""
    f = np.asarray(flags) > 0.5
    return int(np.sum(f[1:] & ~f[:-1]) + (1 if len(f) and f[0] else 0))


def stop_events(
    times: np.ndarray,
    protective_stop: np.ndarray,
    arm_v: np.ndarray,
    *,
    standstill_speed: float = STANDSTILL_SPEED,
) -> list[dict[str, float]]:
    """Each category-2 stop: when it was requested and how long the arm took to stand still.

    Returns:
        One dict per stop request: ``t_request_s``, ``stop_time_s`` (request -> every joint
        slower than `standstill_speed`; NaN if the request ended or the log ended first).
    """
    times = np.asarray(times, dtype=float)
    stop = np.asarray(protective_stop) > 0.5
    speed = np.max(np.abs(np.asarray(arm_v, dtype=float)), axis=1)
    events = []
    starts = np.flatnonzero(stop & ~np.concatenate([[False], stop[:-1]]))
    for k in starts:
        end = k
        while end < len(stop) and stop[end]:
            end += 1
        still = np.flatnonzero(speed[k:end] < standstill_speed)
        stop_time = float(times[k + still[0]] - times[k]) if len(still) else float("nan")
        events.append({"t_request_s": float(times[k]), "stop_time_s": stop_time})
    return events


def max_speed_while_stopped(
    times: np.ndarray, protective_stop: np.ndarray, arm_v: np.ndarray, *, settle_s: float
) -> float:
    """The largest joint speed at samples where a stop has been requested for >= settle_s.

    The robot must stand still while an operator is in red; it is given `settle_s` (the
    stopping time) to get there. 0.0 when no sample qualifies.
    """
    times = np.asarray(times, dtype=float)
    stop = np.asarray(protective_stop) > 0.5
    speed = np.max(np.abs(np.asarray(arm_v, dtype=float)), axis=1)
    since = np.full(len(times), -np.inf)
    start = None
    for k in range(len(times)):
        if stop[k]:
            start = times[k] if start is None else start
            since[k] = times[k] - start
        else:
            start = None
    mask = since >= settle_s
    return float(speed[mask].max()) if mask.any() else 0.0


def contact_while_moving(
    separation: np.ndarray, arm_v: np.ndarray, *, standstill_speed: float = STANDSTILL_SPEED
) -> tuple[bool, float]:
    """Whether operator and robot geometry overlapped while the arm moved, and the least
    separation over the samples at which the arm moved (inf if it never did).

    SSM allows a person to touch a robot that stands still; contact with a moving robot is the
    failure it exists to prevent.
    """
    moving = np.max(np.abs(np.asarray(arm_v, dtype=float)), axis=1) >= standstill_speed
    sep = np.asarray(separation, dtype=float)
    least = float(sep[moving].min()) if moving.any() else float("inf")
    return bool(least <= 0.0), least


def summarize(log) -> dict:
    """The summary of a run (what ``summary.json`` holds).

    Args:
        log: a :class:`barrierless.diagrams.simulate.SimulationLog`.
    """
    scenario = log.scenario
    period = scenario.rates.log_period
    closest_zone = log.closest[:, 1].astype(int) if len(log.times) else np.zeros(0, int)
    truth = ground_truth_zones(
        log.operator_states, log.p_WBase_xy, S_a=log.ssm.S_a_m, S_b=log.ssm.S_b_m
    )
    stops = stop_events(log.times, log.protective_stop, log.arm_v)
    stop_times = [e["stop_time_s"] for e in stops if np.isfinite(e["stop_time_s"])]
    moving_contact, moving_separation = contact_while_moving(log.separation, log.arm_v)
    return {
        "scenario": scenario_name(log),
        "mode": scenario.mode,
        "perception": scenario.perception,
        "duration_s": float(log.simulated_s),
        "interrupted": bool(log.interrupted),
        "min_separation_m": float(log.min_separation),
        "contact": bool(log.min_separation <= 0.0),
        "contact_while_moving": moving_contact,
        "min_separation_while_moving_m": moving_separation,
        "time_in_zone_s": time_in_zone(log.times, closest_zone, period),
        "stops": int(log.stop_count),
        "restarts": int(getattr(log, "restart_count", 0)),
        "chatter": int(getattr(log, "chatter_count", 0)),
        "mean_speed_scale": time_weighted_mean(log.times, log.path_speed, period),
        **routine_cycles(log),
        "mean_commanded_speed_scale": time_weighted_mean(log.times, log.speed_scale, period),
        "max_joint_speed_while_stopped_rad_s": max_speed_while_stopped(
            log.times, log.protective_stop, log.arm_v, settle_s=scenario.ssm.stop_time
        ),
        "stop_times_s": stop_times,
        "zone_boundaries_m": {"S_a": log.ssm.S_a_m, "S_b": log.ssm.S_b_m},
        # The zone of the closest operator: as the safety function saw it, and the truth.
        "closest_zone_sequence": zone_sequence(closest_zone),
        "closest_zone_sequence_true": zone_sequence(_closest_true_zone(truth)),
        "operators": {
            name: _operator_summary(log, truth, i) for i, name in enumerate(log.operator_names)
        },
        "real_time_factor": float(log.simulated_s / log.wall_s) if log.wall_s > 0 else float("nan"),
    }


def routine_cycles(log) -> dict:
    """Pick-and-place cycles done: the path time travelled (the integral of the path speed)
    over the loop's duration; ``cycles_completed`` counts whole loops."""
    loop = float(getattr(log, "loop_duration_s", float("nan")))
    if not (np.isfinite(loop) and loop > 0 and len(log.times)):
        return {"cycles_completed": 0, "cycles_per_minute": float("nan")}
    period = log.scenario.rates.log_period
    travelled = float(np.sum(sample_durations(log.times, period) * log.path_speed))
    minutes = float(log.simulated_s) / 60.0
    return {
        "cycles_completed": int(np.floor(travelled / loop + 1e-9)),
        "cycles_per_minute": travelled / loop / minutes if minutes > 0 else float("nan"),
    }


def _closest_true_zone(truth: np.ndarray) -> np.ndarray:
    """Per sample, the worst (highest) true zone over the operators; NONE for an empty cell."""
    if truth.shape[1] == 0:
        return np.full(truth.shape[0], int(Zone.NONE))
    return truth.max(axis=1)


def _operator_summary(log, truth: np.ndarray, i: int) -> dict:
    states = log.operator_states[:, i]
    base_distance = np.linalg.norm(states[:, 0:2] - np.asarray(log.p_WBase_xy), axis=1)
    summary = {
        "zone_sequence": zone_sequence(truth[:, i]),
        "time_in_zone_s": time_in_zone(log.times, truth[:, i], log.scenario.rates.log_period),
        "min_base_distance_m": float(base_distance.min()) if len(base_distance) else float("nan"),
    }
    if log.scenario.perception == "ground_truth":
        # Slot i of the safety function is operator i, seen at the camera rate.
        summary["zone_sequence_seen"] = zone_sequence(log.zones[:, i].astype(int))
    return summary


def scenario_name(log) -> str:
    """The scenario's name as recorded in the log (file stem or '<defaults>')."""
    return getattr(log, "scenario_name", "") or "<scenario>"


def clopper_pearson_upper(failures: int, trials: int, confidence: float = 0.95) -> float:
    """One-sided Clopper-Pearson upper bound on a failure probability from ``failures`` in
    ``trials`` independent trials (0 failures in 2,995 gives 1.0e-3 at 95 %).

    Raises:
        ValueError: counts out of range or confidence not in (0, 1).
    """
    from scipy.stats import beta  # deferred: scipy.stats takes a while to import

    if not (0 <= failures <= trials) or trials < 1:
        raise ValueError(
            f"failures={failures!r}, trials={trials!r}: need 0 <= failures <= trials, trials >= 1"
        )
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence={confidence!r} must be in (0, 1)")
    if failures == trials:
        return 1.0
    return float(beta.ppf(confidence, failures + 1, trials - failures))
