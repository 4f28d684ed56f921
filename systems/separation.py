"""Ground-truth separation between operators and the robot, from SceneGraph distance queries."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import QueryObject
from pydrake.systems.framework import BasicVector, LeafSystem

# Reported when there is no operator-robot pair at all.
NO_PAIR_DISTANCE = np.inf


class SeparationMonitor(LeafSystem):
    """The least signed distance between any operator geometry and any robot geometry.

    Every ``update_period`` it asks SceneGraph for the signed distance of each (operator
    geometry, robot geometry) pair with ``ComputeSignedDistancePairClosestPoints`` (which also
    answers collision-filtered pairs) and keeps the current and the running minimum in its
    discrete state. A distance <= 0 is contact. This is the judge of a run, not a part of the
    safety function: it sees the true geometry.

    .. pydrake_system::
        name: SeparationMonitor
        input_ports:
        - query_object
        output_ports:
        - separation

    ``separation``: [current least distance, least distance so far, operator index of the
    current least distance], metres.
    """

    def __init__(
        self,
        *,
        operator_geometry_ids: Sequence[Sequence],
        robot_geometry_ids: Sequence,
        update_period: float,
    ):
        """
        Args:
            operator_geometry_ids: per operator, its geometry ids.
            robot_geometry_ids: the geometry ids of the robot (arm and gripper) with a
                proximity role.
            update_period: seconds between queries.
        """
        super().__init__()
        if not update_period > 0:
            raise ValueError(f"update_period={update_period!r} must be > 0")
        self._pairs = [
            (i, operator_id, robot_id)
            for i, ids in enumerate(operator_geometry_ids)
            for operator_id in ids
            for robot_id in robot_geometry_ids
        ]
        self._query_port = self.DeclareAbstractInputPort(
            "query_object", AbstractValue.Make(QueryObject())
        )
        self._state_index = self.DeclareDiscreteState(
            np.array([NO_PAIR_DISTANCE, NO_PAIR_DISTANCE, -1.0])
        )
        self.DeclarePeriodicDiscreteUpdateEvent(update_period, 0.0, self._Update)
        self.DeclareVectorOutputPort(
            "separation",
            BasicVector(3),
            lambda context, output: output.SetFromVector(
                context.get_discrete_state(self._state_index).value()
            ),
            prerequisites_of_calc={self.xd_ticket()},
        )

    @property
    def num_pairs(self) -> int:
        """How many geometry pairs each update queries."""
        return len(self._pairs)

    def current_separation(self, query_object: QueryObject) -> tuple[float, int]:
        """(least signed distance, operator index) over all pairs, for this query object."""
        best, best_i = NO_PAIR_DISTANCE, -1
        for i, operator_id, robot_id in self._pairs:
            d = query_object.ComputeSignedDistancePairClosestPoints(operator_id, robot_id).distance
            if d < best:
                best, best_i = d, i
        return best, best_i

    def _Update(self, context, discrete_state):
        query_object = self._query_port.Eval(context)
        current, index = self.current_separation(query_object)
        old_min = context.get_discrete_state(self._state_index).value()[1]
        discrete_state.set_value(self._state_index, [current, min(old_min, current), index])
