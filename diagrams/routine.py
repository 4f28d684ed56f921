"""Joint-space waypoints of the cell's pick-and-place routine, from inverse kinematics.

The routine is home -> above pick -> pick (close) -> above pick -> above place -> place
(open) -> above place -> home, with the tcp pointing straight down at every waypoint but
home. Coordinates are in the world frame W of ``cell.dmd.yaml``: origin on the floor under
the robot base, +z up, the table top at z = 0.75 m.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame
from pydrake.solvers import Solve
from pydrake.systems.framework import Context

from barrierless.models import (
    GRIPPER_JOINT_NAMES,
    GRIPPER_MODEL_NAME,
    ROBOT_BASE_BODY_NAME,
    TCP_FRAME_NAME,
    UR3_JOINT_NAMES,
    UR3_MODEL_NAME,
)

DEFAULT_HOME_Q = np.array([math.pi, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])
"""Elbow up, forearm level and pointing along world +x, tcp down at (0.299, 0.112, 0.901)."""
DEFAULT_PICK_XYZ = (0.30, -0.15, 0.80)
DEFAULT_PLACE_XYZ = (0.30, 0.20, 0.80)
DEFAULT_APPROACH_HEIGHT = 0.10

ROUTINE_LABELS: tuple[str, ...] = (
    "home",
    "above_pick",
    "pick",
    "above_pick",
    "above_place",
    "place",
    "above_place",
    "home",
)
ROUTINE_GRIPPER_CLOSED: tuple[bool, ...] = (False, False, True, True, True, False, False, False)

# Joints whose sign decides the arm's configuration branch: the elbow (up/down) and
# wrist 2 (a flip through the wrist singularity). The IK keeps them in home_q's branch.
_BRANCH_JOINTS = (2, 4)
_BRANCH_MARGIN_RAD = 0.05
# A point this far above the tcp along -z_tcp must sit straight above it: the tcp points
# down. Two smooth position constraints instead of a degenerate zero-angle constraint.
_AXIS_POINT_OFFSET_M = 0.1
_POSITION_TOLERANCE_M = 1e-4


@dataclasses.dataclass(frozen=True)
class RoutinePlan:
    """The routine's joint waypoints and the gripper state at each.

    Attributes:
        q_waypoints: UR3 joint positions (K, 6) in :data:`UR3_JOINT_NAMES` order, rad;
            the first and the last row are home_q.
        labels: The waypoints' names, K of them (see :data:`ROUTINE_LABELS`).
        gripper_closed: The gripper state to hold after arriving at each waypoint:
            it closes at "pick" and opens at "place".
    """

    q_waypoints: np.ndarray
    labels: list[str]
    gripper_closed: list[bool]


def _as_vector(name: str, value: Sequence[float] | np.ndarray, size: int) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != (size,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{name}={value!r} must be {size} finite numbers")
    return array


def _wrap_to_pi(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def _branch_interval(angle: float) -> tuple[float, float]:
    """The open interval (k pi, (k + 1) pi) holding ``angle``, shrunk by a margin."""
    lower = math.floor(angle / math.pi) * math.pi
    return lower + _BRANCH_MARGIN_RAD, lower + math.pi - _BRANCH_MARGIN_RAD


class _TcpDownIk:
    """Solves tcp-pointing-down IK problems on one plant and context."""

    def __init__(
        self,
        plant: MultibodyPlant,
        plant_context: Context,
        home_q: np.ndarray,
        clearance: float,
    ) -> None:
        self._plant = plant
        self._context = plant_context
        self._clearance = clearance
        ur3 = plant.GetModelInstanceByName(UR3_MODEL_NAME)
        gripper = plant.GetModelInstanceByName(GRIPPER_MODEL_NAME)
        self._tcp: Frame = plant.GetFrameByName(TCP_FRAME_NAME, gripper)
        self._base: Frame = plant.GetBodyByName(ROBOT_BASE_BODY_NAME, ur3).body_frame()
        self._arm = np.array(
            [plant.GetJointByName(name, ur3).position_start() for name in UR3_JOINT_NAMES]
        )
        self._fingers = np.array(
            [plant.GetJointByName(name, gripper).position_start() for name in GRIPPER_JOINT_NAMES]
        )
        self._lower = plant.GetPositionLowerLimits()[self._arm]
        self._upper = plant.GetPositionUpperLimits()[self._arm]
        if np.any(home_q < self._lower) or np.any(home_q > self._upper):
            raise ValueError(f"home_q={home_q.tolist()!r} is outside the joint limits")
        self._branch = {j: _branch_interval(home_q[j]) for j in _BRANCH_JOINTS}

    def full_q(self, q_arm: np.ndarray) -> np.ndarray:
        """Plant positions with the arm at ``q_arm`` and the fingers fully open (0)."""
        q = np.zeros(self._plant.num_positions())
        q[self._arm] = q_arm
        return q

    def tcp_azimuth(self, q_arm: np.ndarray) -> float:
        """The tcp's azimuth about the base's vertical axis, rad."""
        self._plant.SetPositions(self._context, self.full_q(q_arm))
        p_BT = self._tcp.CalcPose(self._context, self._base).translation()
        return math.atan2(p_BT[1], p_BT[0])

    def solve(self, p_WT: np.ndarray, q_previous: np.ndarray, what: str) -> np.ndarray:
        """Returns arm positions putting the tcp at ``p_WT``, pointing down, near ``q_previous``.

        Args:
            p_WT: The tcp position in world.
            q_previous: The previous waypoint; the result stays in its 2 pi window and
                the seed turns its shoulder pan towards the target's azimuth.
            what: The target as the caller named it, for the error message.

        Returns:
            Arm joint positions (6,).

        Raises:
            ValueError: If no collision-free tool-down configuration reaches ``p_WT``.
        """
        p_BT = self._base.CalcPoseInWorld(self._context).inverse() @ p_WT
        seed = q_previous.copy()
        seed[0] += _wrap_to_pi(math.atan2(p_BT[1], p_BT[0]) - self.tcp_azimuth(q_previous))
        plant, world = self._plant, self._plant.world_frame()
        ik = InverseKinematics(plant, self._context, with_joint_limits=True)
        q = ik.q()
        ik.AddPositionConstraint(self._tcp, np.zeros(3), world, p_WT, p_WT)
        p_WA = p_WT + np.array([0.0, 0.0, _AXIS_POINT_OFFSET_M])
        ik.AddPositionConstraint(
            self._tcp,
            np.array([0.0, 0.0, -_AXIS_POINT_OFFSET_M]),
            world,
            np.array([p_WA[0], p_WA[1], p_WT[2]]),
            np.array([p_WA[0], p_WA[1], np.inf]),
        )
        ik.AddMinimumDistanceLowerBoundConstraint(self._clearance, 0.05)
        prog = ik.get_mutable_prog()
        lower = np.maximum(self._lower, q_previous - math.pi)
        upper = np.minimum(self._upper, q_previous + math.pi)
        for j, (branch_lower, branch_upper) in self._branch.items():
            lower[j] = max(lower[j], branch_lower)
            upper[j] = min(upper[j], branch_upper)
        prog.AddBoundingBoxConstraint(lower, upper, q[self._arm])
        prog.AddBoundingBoxConstraint(0.0, 0.0, q[self._fingers])
        prog.AddQuadraticErrorCost(np.eye(len(self._arm)), seed, q[self._arm])
        result = Solve(prog, self.full_q(np.clip(seed, lower, upper)))
        q_arm = result.GetSolution(q)[self._arm]
        self._plant.SetPositions(self._context, self.full_q(q_arm))
        error = np.linalg.norm(self._tcp.CalcPoseInWorld(self._context).translation() - p_WT)
        if not result.is_success() or error > _POSITION_TOLERANCE_M:
            raise ValueError(
                f"{what} is unreachable: no elbow-up, tool-down configuration with "
                f"{self._clearance!r} m clearance puts the tcp at {p_WT.tolist()!r} "
                f"(solver: {result.get_solution_result()}, tcp error {error:.3g} m)"
            )
        return q_arm


def plan_routine_waypoints(
    plant: MultibodyPlant,
    plant_context: Context,
    *,
    pick_xyz: Sequence[float] | np.ndarray,
    place_xyz: Sequence[float] | np.ndarray,
    approach_height: float,
    home_q: Sequence[float] | np.ndarray,
    clearance: float = 0.01,
) -> RoutinePlan:
    """Plans the pick-and-place routine's joint waypoints by inverse kinematics.

    Each waypoint puts the tcp (tcp z axis = world -z) at its target, keeps every
    robot geometry at least ``clearance`` from the rest of the cell (robot self pairs
    are filtered by ``cell.dmd.yaml``), keeps the elbow and wrist 2 in home_q's branch
    (elbow up, no wrist flip) and stays as close as it can to the previous waypoint,
    whose shoulder pan is first turned towards the new target.

    Args:
        plant: A finalized plant loaded with ``cell.dmd.yaml`` (e.g. from
            :func:`barrierless.models.make_cell_plant`) and registered with a SceneGraph.
        plant_context: The plant's context inside a diagram context, so geometry queries
            work. Its positions are restored before returning.
        pick_xyz: Tcp position in world to grasp at, m.
        place_xyz: Tcp position in world to release at, m.
        approach_height: Height above pick and place of the approach waypoints, m (>= 0).
        home_q: Start and end arm configuration (6,), rad.
        clearance: Minimum signed distance between robot and cell geometry, m.

    Returns:
        The plan, labelled as :data:`ROUTINE_LABELS`.

    Raises:
        ValueError: If an argument is malformed or a target is unreachable.
    """
    pick = _as_vector("pick_xyz", pick_xyz, 3)
    place = _as_vector("place_xyz", place_xyz, 3)
    home = _as_vector("home_q", home_q, len(UR3_JOINT_NAMES))
    if not approach_height >= 0.0:
        raise ValueError(f"approach_height={approach_height!r} must be >= 0")
    if not clearance >= 0.0:
        raise ValueError(f"clearance={clearance!r} must be >= 0")
    up = np.array([0.0, 0.0, approach_height])
    saved_positions = plant.GetPositions(plant_context)
    try:
        ik = _TcpDownIk(plant, plant_context, home, clearance)
        q_above_pick = ik.solve(pick + up, home, f"above pick (pick_xyz={pick_xyz!r})")
        q_pick = ik.solve(pick, q_above_pick, f"pick_xyz={pick_xyz!r}")
        q_above_place = ik.solve(place + up, q_above_pick, f"above place (place_xyz={place_xyz!r})")
        q_place = ik.solve(place, q_above_place, f"place_xyz={place_xyz!r}")
    finally:
        plant.SetPositions(plant_context, saved_positions)
    q_waypoints = np.stack(
        [home, q_above_pick, q_pick, q_above_pick, q_above_place, q_place, q_above_place, home]
    )
    return RoutinePlan(
        q_waypoints=q_waypoints,
        labels=list(ROUTINE_LABELS),
        gripper_closed=list(ROUTINE_GRIPPER_CLOSED),
    )


def arm_horizontal_reach(
    plant: MultibodyPlant, context: Context, q: Sequence[float] | np.ndarray
) -> float:
    """Largest horizontal distance from the base's vertical axis to a robot frame at ``q``.

    The frames are every frame of the ur3 and gripper model instances: the link frames
    (on the joint axes), tool0, the finger frames and the tcp.

    Args:
        plant: A finalized plant loaded with ``cell.dmd.yaml``.
        context: The plant's context; its positions are restored before returning.
        q: UR3 joint positions (6,), rad; the fingers keep their positions in ``context``.

    Returns:
        The distance, m.
    """
    q_arm = _as_vector("q", q, len(UR3_JOINT_NAMES))
    ur3 = plant.GetModelInstanceByName(UR3_MODEL_NAME)
    gripper = plant.GetModelInstanceByName(GRIPPER_MODEL_NAME)
    saved_positions = plant.GetPositions(context)
    try:
        plant.SetPositions(context, ur3, q_arm)
        X_WB: RigidTransform = plant.GetBodyByName(ROBOT_BASE_BODY_NAME, ur3).EvalPoseInWorld(
            context
        )
        reach = 0.0
        for model_instance in (ur3, gripper):
            for frame_index in plant.GetFrameIndices(model_instance):
                p_WF = plant.get_frame(frame_index).CalcPoseInWorld(context).translation()
                reach = max(reach, float(np.linalg.norm((p_WF - X_WB.translation())[:2])))
    finally:
        plant.SetPositions(context, saved_positions)
    return reach
