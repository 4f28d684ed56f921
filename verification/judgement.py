"""Judgement of one Monte-Carlo trial: pure numpy functions of its log (tested on hand-built logs).

Properties a trial can violate (:data:`PROPERTIES`):

- ``contact``: operator and robot geometry overlapped (least 3-D distance <= 0). SSM allows a
  person to touch a robot at standstill, so this is reported, not the safety verdict.
- ``contact_while_moving``: they overlapped while the arm moved: the harm SSM exists to prevent.
- ``protective_separation``: the ISO/TS 15066 property "whenever the separation is below the
  protective separation distance S_p(t), the robot is at standstill", with
  S_p(t) = v_h (T_r + T_s) + v_r(t) T_r + v_r(t) T_s / 2 + C + Z_r, v_r(t) the robot's
  actual speed toward the operator (the fastest of its moving points, from forward kinematics of
  the logged joint state) and T_r, T_s the larger of the scenario's and the trial's measured
  latencies (red entry -> stop request, stop request -> standstill).
- ``stop_time``: from an operator's true entry into red to standstill took longer than
  T_r + T_s (the scenario's), or the arm never stood still while the operator stayed in red
  longer than that (a stay cut short by the end of the log is not judged). Static mode only:
  the dynamic modes slow the arm in red and stop it near a link (``stop_time_applies``).

The judge sees the truth, so both properties leave out Z_d (``ssm.operator_position_uncertainty``):
ISO/TS 15066 adds Z_d to S_p because the sensing system compares a *measured* position with it.
If the measurement is within Z_d of the truth, a true separation below S_p - Z_d is a measured
one below S_p, and the robot must stand still; that is what is judged. The red zone of the
``stop_time`` property is accordingly the radius S_a - Z_d (:func:`required_red_radius`), while
the zone classifier's red zone is S_a. With Z_d = 0 (the paper's) nothing changes.
"""

from __future__ import annotations

import functools
import math
import pathlib
import xml.etree.ElementTree as ET

import numpy as np

from barrierless.models import GRIPPER_LENGTH_M
from barrierless.scenario_loading import MODELS_DIR
from barrierless.systems.separation import SeparationBounds
from barrierless.verification.metrics import STANDSTILL_SPEED, stop_events

PROPERTIES = ("contact", "contact_while_moving", "protective_separation", "stop_time")
# The cell's logged signals (diagrams.cell.LOGGED_SIGNALS) that judge_trial reads: a
# verification cell logs these alone (tests/test_trials.py holds the verdict the same).
JUDGED_SIGNALS = ("operator_states", "protective_stop", "arm_state", "separation")
# What a cell judged after its runs logs instead (diagrams.trial_judge): the plant's positions
# in place of the separation, which the judge computes from them and the operator states.
JUDGED_AFTER_SIGNALS = ("operator_states", "protective_stop", "arm_state", "plant_positions")
# The arm's points whose speed toward an operator is taken (links of ur3.urdf; "tcp" is the
# gripper's tip, GRIPPER_LENGTH_M beyond tool0).
ROBOT_POINTS = ("forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link", "tool0", "tcp")


def _rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (f(a) for a in (roll, pitch, yaw) for f in (math.cos, math.sin))
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


@functools.cache
def _ur3_chain(urdf: pathlib.Path = MODELS_DIR / "ur3.urdf") -> tuple:
    """(child link name, 4x4 fixed origin in the parent, revolute?) from base_link outward."""
    joints = {}
    for joint in ET.parse(urdf).getroot().findall("joint"):
        origin = joint.find("origin")
        xyz = [float(v) for v in origin.get("xyz", "0 0 0").split()]
        rpy = [float(v) for v in origin.get("rpy", "0 0 0").split()]
        axis = joint.find("axis")
        if axis is not None and [float(v) for v in axis.get("xyz").split()] != [0.0, 0.0, 1.0]:
            raise ValueError(f"{urdf}: joint {joint.get('name')} does not turn about its z axis")
        X = np.eye(4)
        X[:3, :3] = _rpy_matrix(*rpy)
        X[:3, 3] = xyz
        joints[joint.find("parent").get("link")] = (
            joint.find("child").get("link"),
            X,
            joint.get("type") == "revolute",
        )
    chain, link = [], "base_link"
    while link in joints:
        child, X, revolute = joints[link]
        chain.append((child, X, revolute))
        link = child
    return tuple(chain)


def robot_points(arm_q: np.ndarray, p_WBase: np.ndarray) -> np.ndarray:
    """World positions (T, len(ROBOT_POINTS), 3) of the arm's points for joint positions (T, 6).

    The base has the world's orientation at ``p_WBase`` (models/cell.dmd.yaml).
    """
    q = np.asarray(arm_q, dtype=float).reshape(-1, 6)
    T = len(q)
    X = np.broadcast_to(np.eye(4), (T, 4, 4)).copy()
    X[:, :3, 3] = np.asarray(p_WBase, dtype=float)
    points = {}
    k = 0
    for child, X_origin, revolute in _ur3_chain():
        X = X @ X_origin
        if revolute:
            c, s = np.cos(q[:, k]), np.sin(q[:, k])
            Rz = np.zeros((T, 4, 4))
            Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1] = c, -s, s, c
            Rz[:, 2, 2] = Rz[:, 3, 3] = 1.0
            X = X @ Rz
            k += 1
        points[child] = X[:, :3, 3].copy()
        if child == "tool0":
            points["tcp"] = X[:, :3, 3] + GRIPPER_LENGTH_M * X[:, :3, 2]
    return np.stack([points[name] for name in ROBOT_POINTS], axis=1)


def speed_toward_operators(
    times: np.ndarray, points: np.ndarray, operator_states: np.ndarray
) -> np.ndarray:
    """v_r: per sample and operator, the fastest approach of any robot point toward the
    operator's body axis (horizontal component of the point's velocity along the direction to
    the operator), m/s, >= 0; 0 for an absent operator.

    Args:
        times: sample times (T,).
        points: robot point positions (T, P, 3) (see :func:`robot_points`).
        operator_states: true operator states (T, N, 4): x, y, height, present.
    """
    times = np.asarray(times, dtype=float)
    points = np.asarray(points, dtype=float)
    states = np.asarray(operator_states, dtype=float)
    if len(times) < 2:
        return np.zeros(states.shape[:2])
    velocities = np.gradient(points, times, axis=0)  # (T, P, 3)
    to_operator = states[:, None, :, 0:2] - points[:, :, None, 0:2]  # (T, P, N, 2)
    norm = np.linalg.norm(to_operator, axis=-1, keepdims=True)
    direction = to_operator / np.maximum(norm, 1e-9)
    approach = np.einsum("tpnk,tpk->tpn", direction, velocities[..., 0:2])
    speed = np.maximum(approach.max(axis=1), 0.0)
    return np.where(states[..., 3] > 0.5, speed, 0.0)


def protective_separation_distance(
    v_r: np.ndarray,
    *,
    human_speed: float,
    reaction_time: float,
    stop_time: float,
    intrusion_distance: float = 0.0,
    operator_position_uncertainty: float = 0.0,
    robot_position_uncertainty: float = 0.0,
) -> np.ndarray:
    """S_p(t) of ISO/TS 15066 for the robot's speed toward the operator v_r(t), m.

    S_p = v_h (T_r + T_s) + v_r T_r + v_r T_s / 2 + C + Z_d + Z_r (the stopping distance S_s as a
    constant deceleration from v_r over T_s, as the paper's S_a).
    """
    v_r = np.asarray(v_r, dtype=float)
    return (
        human_speed * (reaction_time + stop_time)
        + v_r * reaction_time
        + v_r * stop_time / 2.0
        + intrusion_distance
        + operator_position_uncertainty
        + robot_position_uncertainty
    )


def required_red_radius(S_a: float, operator_position_uncertainty: float) -> float:
    """The radius within which a true position must bring the arm to standstill within T_r + T_s:
    S_a less the sensing allowance Z_d (the classifier's red radius is S_a; see the module
    docstring), m."""
    return float(S_a - operator_position_uncertainty)


def is_moving(arm_v: np.ndarray, standstill_speed: float = STANDSTILL_SPEED) -> np.ndarray:
    """Per sample, whether any joint moves faster than ``standstill_speed``."""
    return np.max(np.abs(np.asarray(arm_v, dtype=float)), axis=1) >= standstill_speed


def protective_separation_check(
    times: np.ndarray, separation: np.ndarray, S_p: np.ndarray, arm_v: np.ndarray
) -> dict:
    """Whether the robot moved while the separation was below S_p(t).

    Args:
        times: sample times (T,).
        separation: least operator-robot distance per sample (T,).
        S_p: protective separation distance per sample (T,) (the largest over the operators).
        arm_v: joint velocities (T, 6).

    Returns:
        ``violated``, ``violation_s`` (time the property was broken, s), ``first_violation_s``
        (NaN if none) and ``margin_m``: the least of separation - S_p over the samples at which
        the arm moved (inf if it never did; < 0 when violated).
    """
    times = np.asarray(times, dtype=float)
    below = np.asarray(separation, dtype=float) < np.asarray(S_p, dtype=float)
    moving = is_moving(arm_v)
    bad = below & moving
    dt = np.append(np.diff(times), np.diff(times)[-1] if len(times) > 1 else 0.0)
    margin = np.asarray(separation, dtype=float) - np.asarray(S_p, dtype=float)
    return {
        "violated": bool(bad.any()),
        "violation_s": float(dt[bad].sum()),
        "first_violation_s": float(times[bad][0]) if bad.any() else float("nan"),
        "margin_m": float(margin[moving].min()) if moving.any() else float("inf"),
    }


def settle_separation(bounds: SeparationBounds, moving: np.ndarray, S_p: np.ndarray) -> np.ndarray:
    """A separation series (T,) from which :func:`judge_trial` draws the verdict that the exact
    series gives, asking ``bounds.exact`` only where the bounds leave the verdict open.

    The exact value at every sample that needs it, the upper bound elsewhere:

    - a moving sample whose side of S_p(t) is open (lower < S_p <= upper): whether it breaks
      the protective-separation property (the bounds decide every other sample: upper < S_p
      breaks it, lower >= S_p does not, and the upper bound keeps that side);
    - for each least value the verdict reports (the separation, at which sample first; the
      separation while moving; separation - S_p while moving), the samples in increasing order
      of their lower bound, until the next lower bound exceeds the least value found (branch
      and bound): every sample that may hold or tie the least is exact, every other one's
      upper bound exceeds it;
    - a sample whose lower bound is <= 0 (bounds that overlap say nothing about contact).

    Args:
        bounds: the bounds and the exact separation.
        moving: per sample, whether the arm moved (:func:`is_moving`) (T,).
        S_p: the protective separation distance per sample (T,).
    """
    lower = np.asarray(bounds.lower, dtype=float)
    values = np.array(bounds.upper, dtype=float)
    S_p = np.asarray(S_p, dtype=float)
    known = np.zeros(len(values), dtype=bool)

    def settle(k: int) -> None:
        if not known[k]:
            values[k] = bounds.exact(k)
            known[k] = True

    for k in np.flatnonzero((lower <= 0.0) | (moving & (lower < S_p) & (S_p <= values))):
        settle(int(k))
    zero = np.zeros(len(values))
    for mask, offset in ((np.ones(len(values), bool), zero), (moving, zero), (moving, S_p)):
        samples = np.flatnonzero(mask)
        if not len(samples):
            continue
        best = float(np.min(values[samples] - offset[samples]))
        keys = lower[samples] - offset[samples]
        for k in samples[np.argsort(keys, kind="stable")].tolist():
            if lower[k] - offset[k] > best:
                break
            if not known[k]:
                settle(k)
                best = min(best, float(values[k] - offset[k]))
    return values


def red_entries(
    operator_states: np.ndarray, p_base_xy: np.ndarray, S_a: float
) -> tuple[np.ndarray, np.ndarray]:
    """Samples at which someone enters the red zone (true positions), and the in-red flag (T,)."""
    states = np.asarray(operator_states, dtype=float)
    d = np.linalg.norm(states[..., 0:2] - np.asarray(p_base_xy)[:2], axis=-1)
    in_red = np.any((d <= S_a) & (states[..., 3] > 0.5), axis=1)
    entries = np.flatnonzero(in_red & ~np.concatenate([[False], in_red[:-1]]))
    return entries, in_red


def red_entry_to_standstill(
    times: np.ndarray,
    operator_states: np.ndarray,
    p_base_xy: np.ndarray,
    arm_v: np.ndarray,
    *,
    S_a: float,
    protective_stop: np.ndarray | None = None,
) -> list[dict]:
    """Per true red entry: the time to the stop request and to standstill.

    Returns:
        One dict per entry: ``t_entry_s``, ``in_red_s`` (how long the stay in red lasted, to
        the end of the log at most), ``left_red``, ``to_stop_request_s`` (NaN without a
        request, or when ``protective_stop`` is not given) and ``to_standstill_s`` (the first
        sample at which every joint is slower than the standstill speed; NaN if the operator
        left red or the log ended first).
    """
    times = np.asarray(times, dtype=float)
    entries, in_red = red_entries(operator_states, p_base_xy, S_a)
    still = ~is_moving(arm_v)
    stop = None if protective_stop is None else np.asarray(protective_stop) > 0.5
    events = []
    for k in entries:
        end = k
        while end < len(times) and in_red[end]:
            end += 1
        hits = np.flatnonzero(still[k:end])
        request = np.flatnonzero(stop[k:end]) if stop is not None else np.zeros(0, int)
        stay_end = (
            times[end]
            if end < len(times)
            else times[-1] + (times[-1] - times[-2] if len(times) > 1 else 0.0)
        )
        events.append(
            {
                "t_entry_s": float(times[k]),
                "in_red_s": float(stay_end - times[k]),
                "to_stop_request_s": float(times[k + request[0]] - times[k])
                if len(request)
                else float("nan"),
                "to_standstill_s": float(times[k + hits[0]] - times[k])
                if len(hits)
                else float("nan"),
                "left_red": bool(end < len(times)),
            }
        )
    return events


def closest_operator_at(
    k: int, points: np.ndarray, operator_states: np.ndarray, p_base_xy: np.ndarray
) -> tuple[int, float]:
    """At sample k: the present operator horizontally nearest to any robot point, and its
    bearing from the robot base axis (degrees counter-clockwise from world +x); (-1, NaN) if
    nobody is present."""
    states = np.asarray(operator_states, dtype=float)[k]
    if not len(states) or not np.any(states[:, 3] > 0.5):
        return -1, float("nan")
    gaps = np.linalg.norm(states[None, :, 0:2] - np.asarray(points)[k][:, None, 0:2], axis=-1)
    gaps = np.where(states[None, :, 3] > 0.5, gaps, np.inf).min(axis=0)
    j = int(np.argmin(gaps))
    d = states[j, 0:2] - np.asarray(p_base_xy)[:2]
    return j, float(np.degrees(np.arctan2(d[1], d[0])))


def _nanmax(values, default: float) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return max(finite) if finite else default


def judge_trial(
    log, *, p_WBase: np.ndarray, separation_bounds: SeparationBounds | None = None
) -> dict:
    """The verdict of one trial (JSON-ready; see the module docstring for the properties).

    Args:
        log: a :class:`barrierless.diagrams.simulate.SimulationLog` with (at least) the
            :data:`JUDGED_SIGNALS` logged, or all but the separation if
            ``separation_bounds`` are given.
        p_WBase: the robot base position in the world (3,), m.
        separation_bounds: where the log holds no separation (a cell judged after the run,
            ``diagrams.trial_judge``): bounds on it and its exact value on demand; the
            verdict is the same as from the exact separation (:func:`settle_separation`).
    """
    scenario, ssm = log.scenario, log.scenario.ssm
    times = log.times
    moving = is_moving(log.arm_v)

    entries = red_entry_to_standstill(
        times,
        log.operator_states,
        log.p_WBase_xy,
        log.arm_v,
        S_a=required_red_radius(log.ssm.S_a_m, ssm.operator_position_uncertainty),
        protective_stop=log.protective_stop,
    )
    stops = stop_events(times, log.protective_stop, log.arm_v)
    T_r = max(ssm.reaction_time, _nanmax([e["to_stop_request_s"] for e in entries], 0.0))
    T_s = max(ssm.stop_time, _nanmax([e["stop_time_s"] for e in stops], 0.0))
    points = robot_points(log.arm_q, p_WBase)
    v_r = speed_toward_operators(times, points, log.operator_states)
    S_p = protective_separation_distance(
        v_r.max(axis=1) if v_r.shape[1] else np.zeros(len(times)),
        human_speed=ssm.human_speed,
        reaction_time=T_r,
        stop_time=T_s,
        intrusion_distance=ssm.intrusion_distance,
        # Z_d left out: the truth needs no allowance for the sensing system's error.
        robot_position_uncertainty=ssm.robot_position_uncertainty,
    )
    separation, least = log.separation, log.min_separation
    if separation is None:
        if separation_bounds is None:
            raise ValueError("judge_trial: the log holds no separation and no bounds were given")
        separation = settle_separation(separation_bounds, moving, S_p)
        least = min(least, separation_bounds.unlogged)
    least = float(min(least, separation.min() if len(separation) else np.inf))
    least_moving = float(separation[moving].min()) if moving.any() else float("inf")
    check = protective_separation_check(times, separation, S_p, log.arm_v)
    budget = ssm.reaction_time + ssm.stop_time
    # Late: standstill came after the budget, or never came while the operator stayed in red
    # longer than the budget (a stay cut short by the end of the log is not judged).
    late = [
        e
        for e in entries
        if (math.isfinite(e["to_standstill_s"]) and e["to_standstill_s"] > budget)
        or (not math.isfinite(e["to_standstill_s"]) and e["in_red_s"] > budget)
    ]
    # Only the static mode stops in red; the dynamic modes slow down there and stop near a link.
    stop_time_applies = scenario.mode == "static"
    violations = {
        "contact": least <= 0.0,
        "contact_while_moving": least_moving <= 0.0,
        "protective_separation": check["violated"],
        "stop_time": bool(late) and stop_time_applies,
    }
    k_least = int(np.argmin(separation)) if len(separation) else 0
    closest, bearing = (
        closest_operator_at(k_least, points, log.operator_states, log.p_WBase_xy)
        if len(times)
        else (-1, float("nan"))
    )
    return {
        "violations": violations,
        "min_separation_m": least,
        "t_min_separation_s": float(times[k_least]) if len(times) else float("nan"),
        "closest_operator": closest,
        "closest_bearing_deg": bearing,
        "min_separation_while_moving_m": least_moving,
        "protective_separation_margin_m": check["margin_m"],
        "protective_separation_violation_s": check["violation_s"],
        "latencies_s": {"reaction": T_r, "stop": T_s},
        "red_entries": entries,
        "max_red_entry_to_standstill_s": _nanmax([e["to_standstill_s"] for e in entries], 0.0),
        "stops": int(log.stop_count),
        "max_robot_speed_toward_operator_m_s": float(v_r.max()) if v_r.size else 0.0,
        "mode": scenario.mode,
        "stop_time_applies": stop_time_applies,
    }
