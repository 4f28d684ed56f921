"""Speed and Separation Monitoring arithmetic (ISO/TS 15066, ISO 13855) and the ISO 13849 risk graph.

Everything here is a pure function of its inputs, in SI units (metres, seconds). The zone
boundaries that the cell's ZoneClassifier uses come from :func:`compute_ssm`; nothing else in the
code base writes them down as literals.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal


@dataclasses.dataclass(frozen=True)
class SsmResult:
    """The separation distances derived from one set of SSM parameters.

    Attributes:
        S_h_m: the operator's approach distance v_h (T_r + T_s).
        S_r_m: the robot's travel during the reaction time, v_r T_r.
        S_s_m: the robot's stopping distance, v_r T_s / 2 (constant deceleration).
        S_a_m: the minimum separation distance, S_h + S_r + S_s + C + Z_d + Z_r: the red-zone radius.
        S_b_m: S_a + clearance: the outer radius of the yellow zone.
        reach_margin_m: S_a minus the robot's reach (with its end effector).
        t_collision_s: reach_margin / v_h, the time an operator crossing S_a at v_h needs to
            reach the fully extended end effector.
    """

    S_h_m: float
    S_r_m: float
    S_s_m: float
    S_a_m: float
    S_b_m: float
    reach_margin_m: float
    t_collision_s: float

    def as_dict(self) -> dict[str, float]:
        """Returns the result as a JSON-ready dict."""
        return dataclasses.asdict(self)


def compute_ssm(
    *,
    human_speed: float,
    robot_speed: float,
    reaction_time: float,
    stop_time: float,
    clearance: float,
    robot_reach: float,
    intrusion_distance: float = 0.0,
    operator_position_uncertainty: float = 0.0,
    robot_position_uncertainty: float = 0.0,
) -> SsmResult:
    """Computes the protective separation distance and the zone boundaries.

    S_a = v_h (T_r + T_s) + v_r T_r + v_r T_s / 2 + C + Z_d + Z_r, the 1-D form of ISO/TS 15066
    used by the paper (the robot decelerates uniformly, so it covers v_r T_s / 2 while stopping).

    Args:
        human_speed: v_h, the operator's approach speed (ISO 13855: 1.6 m/s), m/s.
        robot_speed: v_r, the robot speed toward the operator before the stop, m/s.
        reaction_time: T_r, from the operator's entry to the start of the stop, s.
        stop_time: T_s, the robot's stopping time, s.
        clearance: S_b - S_a, the depth of the yellow zone (ISO/TS 15066 asks >= 0.5 m), m.
        robot_reach: the robot's horizontal reach including its end effector, m.
        intrusion_distance: C (ISO 13855), m.
        operator_position_uncertainty: Z_d, the sensor's uncertainty on the operator position, m.
        robot_position_uncertainty: Z_r, the uncertainty on the robot position, m.

    Returns:
        The distances and t_collision.

    Raises:
        ValueError: a speed or time is negative or not finite, or clearance <= 0 (S_b <= S_a).
    """
    named = {
        "human_speed": human_speed,
        "robot_speed": robot_speed,
        "reaction_time": reaction_time,
        "stop_time": stop_time,
        "robot_reach": robot_reach,
        "intrusion_distance": intrusion_distance,
        "operator_position_uncertainty": operator_position_uncertainty,
        "robot_position_uncertainty": robot_position_uncertainty,
    }
    for name, value in named.items():
        if not math.isfinite(value) or value < 0:
            raise ValueError(f"{name}={value!r} must be a finite number >= 0")
    if human_speed <= 0:
        raise ValueError(f"human_speed={human_speed!r} must be > 0")
    if not math.isfinite(clearance) or clearance <= 0:
        raise ValueError(
            f"clearance={clearance!r} must be > 0: S_b = S_a + clearance must exceed S_a"
        )
    S_h = human_speed * (reaction_time + stop_time)
    S_r = robot_speed * reaction_time
    S_s = robot_speed * stop_time / 2.0
    S_a = (
        S_h
        + S_r
        + S_s
        + intrusion_distance
        + operator_position_uncertainty
        + robot_position_uncertainty
    )
    margin = S_a - robot_reach
    return SsmResult(
        S_h_m=S_h,
        S_r_m=S_r,
        S_s_m=S_s,
        S_a_m=S_a,
        S_b_m=S_a + clearance,
        reach_margin_m=margin,
        t_collision_s=margin / human_speed,
    )


Severity = Literal["S1", "S2"]
Frequency = Literal["F1", "F2"]
Avoidance = Literal["P1", "P2"]

# ISO 13849-1 Annex A risk graph: (S, F, P) -> required performance level.
_RISK_GRAPH: dict[tuple[str, str, str], str] = {
    ("S1", "F1", "P1"): "a",
    ("S1", "F1", "P2"): "b",
    ("S1", "F2", "P1"): "b",
    ("S1", "F2", "P2"): "c",
    ("S2", "F1", "P1"): "c",
    ("S2", "F1", "P2"): "d",
    ("S2", "F2", "P1"): "d",
    ("S2", "F2", "P2"): "e",
}

# The paper's assessment of the UR3 cell (Sec. II-A): a power-and-force-limited arm causes
# slight, reversible injuries (S1); operators share the barrierless cell all shift (F2); an
# operator walking in at 1.6 m/s can scarcely avoid the arm (P2).  ->  PLc.
PAPER_RISK_ASSESSMENT: tuple[str, str, str] = ("S1", "F2", "P2")


def required_performance_level(severity: str, frequency: str, avoidance: str) -> str:
    """Reads the ISO 13849-1 risk graph.

    Args:
        severity: "S1" (slight, reversible) or "S2" (serious, irreversible).
        frequency: "F1" (rare) or "F2" (frequent to continuous exposure).
        avoidance: "P1" (possible under some conditions) or "P2" (scarcely possible).

    Returns:
        The required performance level PL_r, one of "a" .. "e".

    Raises:
        ValueError: a parameter is not one of the values above.
    """
    for name, value, allowed in (
        ("severity", severity, ("S1", "S2")),
        ("frequency", frequency, ("F1", "F2")),
        ("avoidance", avoidance, ("P1", "P2")),
    ):
        if value not in allowed:
            raise ValueError(f"{name}={value!r} must be one of {allowed}")
    return _RISK_GRAPH[(severity, frequency, avoidance)]
