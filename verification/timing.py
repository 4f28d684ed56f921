"""The paper's timing experiments, in simulation, with every stage accounted for.

One operator (plus, with two people, a second one standing in green in view) walks straight in
and out under the camera, crossing S_b (green <-> yellow) ``changes`` times and S_a (yellow ->
red) ``changes`` times, with pauses long enough for the robot to settle. From the run's logs,
sampled at 1 kHz:

- **reaction time** (the paper's): the classifier's zone change between green and yellow ->
  the first change of the commanded speed scale, and -> the first change of the joints' speed
  (the trajectory source's path speed, which the joint controller tracks);
- **stop time** (the paper's): the red-entry signal (the classifier's red) -> standstill;
- and what the paper could not see, from the person's *true* boundary crossing: the wait for the
  next camera capture, the processing latency, the supervisor's cycle, the robot.

The stages of each change add up to its total (a test checks it). :func:`timing_scenario` builds
the walk; :func:`measure_timing` and :func:`summarize_timing` are pure functions of its log
(``barrierless evaluate timing`` runs them, see ``apps/timing.py``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from barrierless.scenario import Operator, PathPoint, Scenario, camera_rate, scenario_ssm
from barrierless.zone_names import Zone

PAPER = {
    "reaction_ms": {1: 35.6, 2: 53.5},
    "stop_ms": {1: 63.7, 2: 76.2},
}
# The logs run at 1/1024 s (exact in binary) for the experiment.
LOG_PERIOD_S = 1.0 / 1024.0
# A joint speed below this is standstill, rad/s (as the judge's metrics).
STANDSTILL_RAD_S = 1e-2
# A change of the speed scale or the joint speed smaller than this is no change.
_EPS = 1e-6


def timing_scenario(base: Scenario, *, people: int, changes: int, seed: int = 0) -> Scenario:
    """The walk of the experiment on the base scenario's cell (see the module docstring).

    Each pause lasts 1.2 s plus a seeded random share of a camera period, so that the true
    crossings fall at every phase of the camera's capture cycle.
    """
    if people not in (1, 2):
        raise ValueError(f"people={people!r} must be 1 or 2")
    if changes < 2 or changes % 2:
        raise ValueError(f"changes={changes!r} must be an even number >= 2")
    ssm = scenario_ssm(base)
    # Straight in and out along -y, under the one-camera cell's camera (seen in the default cell too).
    green, yellow, red = ssm.S_b_m + 0.35, ssm.S_b_m - 0.35, max(ssm.S_a_m - 0.15, 0.62)
    speed = 1.0
    rng = np.random.default_rng(seed)

    def pause() -> float:
        return 1.2 + float(rng.uniform(0.0, 1.0 / camera_rate(base)[0]))

    path = [PathPoint(xy=[0.0, -green], speed=speed, pause=pause())]
    for _ in range(changes // 2):  # green -> yellow -> green: two reaction changes
        path += [
            PathPoint(xy=[0.0, -yellow], speed=speed, pause=pause()),
            PathPoint(xy=[0.0, -green], speed=speed, pause=pause()),
        ]
    for _ in range(changes):  # yellow -> red -> yellow: one stop each
        path += [
            PathPoint(xy=[0.0, -yellow], speed=speed, pause=pause()),
            PathPoint(xy=[0.0, -red], speed=speed, pause=pause()),
        ]
    path.append(PathPoint(xy=[0.0, -green]))
    walker = Operator(name="walker", height=1.75, body_radius=0.22, start_time=0.5, path=path)
    operators = [walker]
    if people == 2:
        operators.append(
            Operator(name="bystander", height=1.7, path=[PathPoint(xy=[0.45, -(ssm.S_b_m + 0.3)])])
        )
    duration = walker.start_time + sum(
        point.pause + (np.linalg.norm(np.subtract(nxt.xy, point.xy)) / point.speed if nxt else 0.0)
        for point, nxt in zip(path, [*path[1:], None], strict=True)
    )
    rates = dataclasses.replace(base.rates, log_period=LOG_PERIOD_S)
    return dataclasses.replace(
        base, operators=operators, duration=float(duration) + 0.5, rates=rates
    )


def _crossings(times: np.ndarray, distance: np.ndarray, boundary: float) -> list[tuple[float, int]]:
    """(time, direction) of each crossing of ``boundary`` (+1 inward), linearly interpolated."""
    inside = distance <= boundary
    out = []
    for k in np.flatnonzero(inside[1:] != inside[:-1]):
        d0, d1 = distance[k], distance[k + 1]
        f = (boundary - d0) / (d1 - d0) if d1 != d0 else 0.0
        out.append((float(times[k] + f * (times[k + 1] - times[k])), 1 if inside[k + 1] else -1))
    return out


def _first(times: np.ndarray, mask: np.ndarray, after: float) -> float:
    k = np.flatnonzero(mask & (times >= after - 1e-12))
    return float(times[k[0]]) if len(k) else math.nan


def measure_timing(log, *, capture_period: float, capture_offset: float) -> dict:
    """Every change's stages, from a log of :func:`timing_scenario` (pure; see the module).

    Returns:
        ``{"reaction": [...], "stop": [...]}``, one dict per change with the times (s) of the
        true crossing, the capture that first saw it, the classifier's change, the commanded
        change, the robot's response, and the stages between them.
    """
    t = log.times
    walker = log.operator_states[:, 0, :2]
    d_true = np.linalg.norm(walker - log.p_WBase_xy, axis=1)
    zone_seen = log.closest[:, 1].astype(int)
    scale = log.speed_scale
    joint_speed = np.abs(log.arm_v).max(axis=1)
    results = {"reaction": [], "stop": []}
    for kind, boundary in (("reaction", log.ssm.S_b_m), ("stop", log.ssm.S_a_m)):
        for t_true, direction in _crossings(t, d_true, boundary):
            if kind == "stop" and direction < 0:
                continue  # a stop is timed on red entry
            if kind == "reaction":
                target = Zone.YELLOW if direction > 0 else Zone.GREEN
                t_zone = _first(
                    t, (zone_seen == target) & (np.r_[0, np.diff(zone_seen)] != 0), t_true
                )
                before = (
                    scale[np.searchsorted(t, t_zone) - 1] if math.isfinite(t_zone) else math.nan
                )
                t_cmd = _first(t, np.abs(scale - before) > _EPS, t_zone)
                # The robot's response: the trajectory source's path speed (the joints' speed
                # command, which the joint controller tracks) leaves its value at t_cmd.
                k_cmd = np.searchsorted(t, t_cmd) if math.isfinite(t_cmd) else len(t) - 1
                sigma = log.path_speed
                t_robot = _first(t, np.abs(sigma - sigma[min(k_cmd, len(t) - 1)]) > 1e-4, t_cmd)
            else:
                t_zone = _first(t, zone_seen == Zone.RED, t_true)
                t_cmd = _first(t, scale <= _EPS, t_zone)
                t_robot = _first(t, joint_speed < STANDSTILL_RAD_S, t_cmd)
            # The frame that produced the zone signal: the last capture at or before it. Near a
            # boundary the position noise can flip the zone a frame early (a negative wait).
            t_capture = (
                capture_offset
                + math.floor((t_zone - capture_offset) / capture_period + 1e-9) * capture_period
                if math.isfinite(t_zone)
                else math.nan
            )
            record = {
                "direction": "in" if direction > 0 else "out",
                "t_true_crossing": t_true,
                "t_capture": t_capture,
                "t_zone_signal": t_zone,
                "t_command": t_cmd,
                "t_robot": t_robot,
                "capture_wait_s": t_capture - t_true,
                "processing_s": t_zone - t_capture,
                "supervisor_s": t_cmd - t_zone,
                "robot_s": t_robot - t_cmd,
                "paper_measure_s": t_robot - t_zone if kind == "stop" else t_cmd - t_zone,
                "total_from_true_crossing_s": t_robot - t_true,
            }
            results[kind].append(record)
    return results


def _stats(values) -> dict:
    v = np.asarray([x for x in values if math.isfinite(x)], dtype=float)
    if not len(v):
        return {"n": 0, "mean_ms": math.nan, "median_ms": math.nan, "p95_ms": math.nan}
    return {
        "n": int(len(v)),
        "mean_ms": 1000 * float(v.mean()),
        "median_ms": 1000 * float(np.median(v)),
        "p95_ms": 1000 * float(np.quantile(v, 0.95)),
        "max_ms": 1000 * float(v.max()),
    }


def summarize_timing(results: dict) -> dict:
    """Mean / median / 95th percentile of every stage, per experiment."""
    stages = (
        "capture_wait_s",
        "processing_s",
        "supervisor_s",
        "robot_s",
        "paper_measure_s",
        "total_from_true_crossing_s",
    )
    return {
        kind: {stage.removesuffix("_s"): _stats([r[stage] for r in rows]) for stage in stages}
        for kind, rows in results.items()
    }
