"""Clearance between the seen operators and the robot's monitored links, for the dynamic modes.

Every cycle the monitor asks the safety controller's own SceneGraph for the signed distance
between each seen-operator cylinder (:class:`~barrierless.systems.seen_operators.SeenOperatorGeometry`)
and each monitored robot geometry, and compares it with the distance the mode requires:

- ``fixed`` (the paper's dynamic zones): a constant stop distance, 200 mm by default;
- ``iso`` (ISO/TS 15066 SSM, per link): S_p = v_h (T_r + T_s) + v_r T_r + v_r T_s / 2 + C + Z_d
  + Z_r with v_r the closest robot point's actual speed toward that operator (from the measured
  joint positions and velocities), so the stop distance grows with the link's speed.

Output ``clearance``: [least margin (distance - required) over all pairs, that pair's distance,
its required distance, its slot, its robot speed toward the operator]. A margin < 0 is a reason
to stop. A present slot whose position is not finite gives margin -inf (position unknown).

Output ``link_zones`` (for the replay, see
:class:`~barrierless.systems.visualization.DynamicZoneMeshcatVisualizer`): per monitored
geometry [x, y, z of its centre in the world, radius of a sphere that holds its stop zone (its
bounding radius + the required distance of its closest operator, or with nobody seen the
distance at standstill), 1 if its margin is < 0 else 0]. The margins and required distances are
those of the last update; the centres are read from the query object when the port is
evaluated, so a run without a replay pays nothing for it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box, Capsule, Cylinder, QueryObject, Shape, Sphere
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.framework import BasicVector

from barrierless.systems.leaf_system import WitnessFreeLeafSystem
from barrierless.systems.operators import STATE_SIZE

CLEARANCE_SIZE = 5
# Reported when no operator is seen.
NO_CLEARANCE = (np.inf, np.inf, 0.0, -1.0, 0.0)
# Per monitored geometry on ``link_zones``: x, y, z, zone radius, violated.
LINK_ZONE_SIZE = 5


def bounding_radius(shape: Shape) -> float:
    """Radius of the least sphere about a shape's frame origin that holds the shape, m.

    Raises:
        ValueError: for a shape other than Sphere, Capsule, Cylinder or Box.
    """
    if isinstance(shape, Sphere):
        return float(shape.radius())
    if isinstance(shape, Capsule):
        return float(shape.radius() + 0.5 * shape.length())
    if isinstance(shape, Cylinder):
        return float(np.hypot(shape.radius(), 0.5 * shape.length()))
    if isinstance(shape, Box):
        return float(0.5 * np.linalg.norm([shape.width(), shape.depth(), shape.height()]))
    raise ValueError(f"shape={shape!r}: no bounding radius for this kind of shape")


def protective_distance(speed_toward: float, *, ssm_inputs: dict) -> float:
    """ISO/TS 15066 S_p for a robot point moving toward the operator at ``speed_toward`` m/s."""
    p = ssm_inputs
    v_r = max(float(speed_toward), 0.0)
    return (
        p["human_speed"] * (p["reaction_time"] + p["stop_time"])
        + v_r * p["reaction_time"]
        + v_r * p["stop_time"] / 2.0
        + p["intrusion_distance"]
        + p["operator_position_uncertainty"]
        + p["robot_position_uncertainty"]
    )


class LinkClearanceMonitor(WitnessFreeLeafSystem):
    """Least margin between seen operators and monitored robot links (see the module docstring).

    .. pydrake_system::
        name: LinkClearanceMonitor
        input_ports:
        - query_object
        - seen_states
        - arm_state
        output_ports:
        - clearance
        - link_zones
    """

    def __init__(
        self,
        *,
        plant: MultibodyPlant,
        arm_position_indices: Sequence[int],
        cylinder_ids: Sequence,
        robot_geometry_ids: Sequence,
        rule: str,
        stop_distance: float,
        ssm_inputs: dict,
        update_period: float,
        robot_geometry_radii: Sequence[float] | None = None,
        robot_geometry_names: Sequence[str] | None = None,
    ):
        """
        Args:
            plant: the safety controller's finalized model of the robot (kinematics only).
            arm_position_indices: where the 6 arm joints sit in the plant's positions (and,
                for these one-dof joints, velocities).
            cylinder_ids: the seen-operator cylinder of each slot.
            robot_geometry_ids: the monitored robot geometries.
            rule: "fixed" (constant stop distance) or "iso" (S_p from the link speed).
            stop_distance: the fixed rule's distance, m.
            ssm_inputs: human_speed, reaction_time, stop_time, intrusion_distance,
                operator_position_uncertainty, robot_position_uncertainty (for "iso").
            update_period: seconds between evaluations.
            robot_geometry_radii: bounding radius of each monitored geometry (`bounding_radius`),
                m, for ``link_zones``; None: 0.
            robot_geometry_names: a name for each monitored geometry (the replay's); None:
                ``geometry_<k>``.
        """
        super().__init__()
        if rule not in ("fixed", "iso"):
            raise ValueError(f"rule={rule!r} must be 'fixed' or 'iso'")
        if not stop_distance >= 0:
            raise ValueError(f"stop_distance={stop_distance!r} must be >= 0")
        if not update_period > 0:
            raise ValueError(f"update_period={update_period!r} must be > 0")
        self._plant = plant
        # A scratch Context for the velocity kinematics; nothing in it outlives one update.
        self._scratch = plant.CreateDefaultContext()
        self._arm = np.asarray(arm_position_indices, dtype=int)
        self._cylinders = list(cylinder_ids)
        self._robot_ids = list(robot_geometry_ids)
        self._rule = rule
        self._stop_distance = float(stop_distance)
        self._ssm = dict(ssm_inputs)
        body_of = {}
        for body_index in range(plant.num_bodies()):
            body = plant.get_body(BodyIndex(body_index))
            for geometry_id in plant.GetCollisionGeometriesForBody(body):
                body_of[geometry_id] = body
        self._body_of = {geometry_id: body_of[geometry_id] for geometry_id in self._robot_ids}
        if robot_geometry_radii is None:
            robot_geometry_radii = [0.0] * len(self._robot_ids)
        self._radii = np.asarray(robot_geometry_radii, dtype=float)
        if self._radii.shape != (len(self._robot_ids),) or not np.all(self._radii >= 0):
            raise ValueError(
                f"robot_geometry_radii={robot_geometry_radii!r} must hold one radius >= 0 per "
                f"monitored geometry ({len(self._robot_ids)})"
            )
        if robot_geometry_names is None:
            robot_geometry_names = [f"geometry_{k}" for k in range(len(self._robot_ids))]
        self._names = [str(name) for name in robot_geometry_names]
        if len(self._names) != len(self._robot_ids):
            raise ValueError(
                f"robot_geometry_names={robot_geometry_names!r} must name each of the "
                f"{len(self._robot_ids)} monitored geometries"
            )
        # Required distance shown with nobody seen: the fixed distance, or S_p at standstill.
        self._idle_required = (
            protective_distance(0.0, ssm_inputs=self._ssm) if rule == "iso" else self._stop_distance
        )
        n = len(self._cylinders)
        g = len(self._robot_ids)
        self._query_port = self.DeclareAbstractInputPort(
            "query_object", AbstractValue.Make(QueryObject())
        )
        self._seen_port = self.DeclareVectorInputPort("seen_states", STATE_SIZE * n)
        self._arm_port = self.DeclareVectorInputPort("arm_state", 2 * len(self._arm))
        self._state_index = self.DeclareDiscreteState(np.array(NO_CLEARANCE))
        # Per geometry: least margin over the slots and that pair's required distance.
        self._links_index = self.DeclareDiscreteState(
            np.concatenate([np.full(g, np.inf), np.full(g, self._idle_required)])
        )
        self.DeclarePeriodicDiscreteUpdateEvent(update_period, 0.0, self._Update)
        self.DeclareVectorOutputPort(
            "clearance",
            BasicVector(CLEARANCE_SIZE),
            lambda context, output: output.SetFromVector(
                context.get_discrete_state(self._state_index).value()
            ),
            prerequisites_of_calc={self.xd_ticket()},
        )
        self.DeclareVectorOutputPort(
            "link_zones",
            BasicVector(LINK_ZONE_SIZE * g),
            self._CalcLinkZones,
            prerequisites_of_calc={self.xd_ticket(), self._query_port.ticket()},
        )

    def geometry_names(self) -> list[str]:
        """The monitored geometries' names, in the order of ``link_zones``."""
        return list(self._names)

    def clearance(self, query_object: QueryObject, seen: np.ndarray, arm_state: np.ndarray):
        """[margin, distance, required, slot, speed toward] for one instant (see the class)."""
        return self.clearance_by_geometry(query_object, seen, arm_state)[0]

    def clearance_by_geometry(
        self, query_object: QueryObject, seen: np.ndarray, arm_state: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The ``clearance`` vector, and per monitored geometry the least margin over the
        seen operators and that pair's required distance."""
        g = len(self._robot_ids)
        margins, required_by = np.full(g, np.inf), np.full(g, self._idle_required)
        states = np.asarray(seen).reshape(len(self._cylinders), STATE_SIZE)
        present = states[:, 3] > 0.5
        if not present.any():
            return np.array(NO_CLEARANCE), margins, required_by
        for slot in np.flatnonzero(present):
            if not np.all(np.isfinite(states[slot, :3])):
                margins[:] = -np.inf
                return np.array([-np.inf, -np.inf, 0.0, float(slot), 0.0]), margins, required_by
        if self._rule == "iso":
            q = self._plant.GetPositions(self._scratch)
            v = np.zeros(self._plant.num_velocities())
            k = len(self._arm)
            q[self._arm] = arm_state[:k]
            v[self._arm] = arm_state[k:]
            self._plant.SetPositions(self._scratch, q)
            self._plant.SetVelocities(self._scratch, v)
        best = np.array(NO_CLEARANCE)
        for slot in np.flatnonzero(present):
            cylinder = self._cylinders[slot]
            for k, robot_id in enumerate(self._robot_ids):
                result = query_object.ComputeSignedDistancePairClosestPoints(cylinder, robot_id)
                speed, required = 0.0, self._stop_distance
                if self._rule == "iso":
                    speed = self._speed_toward(query_object, result, cylinder, robot_id)
                    required = protective_distance(speed, ssm_inputs=self._ssm)
                margin = result.distance - required
                if margin < margins[k]:
                    margins[k], required_by[k] = margin, required
                if margin < best[0]:
                    best = np.array([margin, result.distance, required, float(slot), speed])
        return best, margins, required_by

    def _speed_toward(self, query_object, result, cylinder, robot_id) -> float:
        """Speed of the robot's closest point toward the operator's closest point, m/s."""
        if result.id_A == cylinder:
            p_ACa, p_BCb = result.p_ACa, result.p_BCb
        else:
            p_ACa, p_BCb = result.p_BCb, result.p_ACa
        X_WO = query_object.GetPoseInWorld(cylinder)
        X_WR = query_object.GetPoseInWorld(robot_id)
        p_W_operator = X_WO @ p_ACa
        p_W_robot = X_WR @ p_BCb
        body = self._body_of[robot_id]
        X_WB = self._plant.EvalBodyPoseInWorld(self._scratch, body)
        V_WB = self._plant.EvalBodySpatialVelocityInWorld(self._scratch, body)
        # w x r in floats, np.cross's own arithmetic term for term (np.cross's overhead, over
        # a trial's calls, was about a fifth of a profiled dynamic_iso trial).
        w0, w1, w2 = V_WB.rotational().tolist()
        r0, r1, r2 = (p_W_robot - X_WB.translation()).tolist()
        v_W = V_WB.translational() + np.array(
            [w1 * r2 - w2 * r1, w2 * r0 - w0 * r2, w0 * r1 - w1 * r0]
        )
        gap = p_W_operator - p_W_robot
        norm = np.linalg.norm(gap)
        if result.distance <= 0.0 or norm < 1e-9:
            return float(np.linalg.norm(v_W))  # touching: any motion counts as toward
        return float(v_W @ gap / norm)

    def _Update(self, context, discrete_state):
        value, margins, required = self.clearance_by_geometry(
            self._query_port.Eval(context),
            self._seen_port.Eval(context),
            self._arm_port.Eval(context),
        )
        discrete_state.set_value(self._state_index, value)
        discrete_state.set_value(self._links_index, np.concatenate([margins, required]))

    def _CalcLinkZones(self, context, output):
        query_object = self._query_port.Eval(context)
        g = len(self._robot_ids)
        links = context.get_discrete_state(self._links_index).value()
        margins, required = links[:g], links[g:]
        zones = np.empty((g, LINK_ZONE_SIZE))
        for k, robot_id in enumerate(self._robot_ids):
            zones[k, :3] = query_object.GetPoseInWorld(robot_id).translation()
        zones[:, 3] = self._radii + required
        zones[:, 4] = margins < 0.0
        output.SetFromVector(zones.ravel())
