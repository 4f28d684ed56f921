"""The safety function's own view of the operators, as SceneGraph geometry.

One vertical cylinder per seen-operator slot, posed from the perception output (position and
height), with the radius the scenario gives, registered in the safety controller's *own*
SceneGraph beside its model of the robot. Signed-distance queries between these cylinders and
chosen robot geometry feed the dynamic modes (:mod:`barrierless.systems.link_clearance`). The
true operators (the judge's geometry) live in the station and are never seen here.
"""

from __future__ import annotations

import math

from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    Cylinder,
    FramePoseVector,
    GeometryFrame,
    GeometryInstance,
    ProximityProperties,
    SceneGraph,
)
from pydrake.math import RigidTransform

from barrierless.systems.leaf_system import WitnessFreeLeafSystem
from barrierless.systems.operators import STATE_SIZE

# Cylinder length: from the seen head top down past the floor, whatever the height.
_LENGTH_M = 2.5
# Where an empty slot's cylinder stands: far below the floor.
_PARKED_Z_M = -100.0


class SeenOperatorGeometry(WitnessFreeLeafSystem):
    """Poses one cylinder per seen-operator slot in a SceneGraph.

    .. pydrake_system::
        name: SeenOperatorGeometry
        input_ports:
        - seen_states
        output_ports:
        - geometry_pose

    ``seen_states``: STATE_SIZE per slot (x, y, height, present), as the zone classifier reads
    them. A present slot's cylinder (radius ``radius``) has its top at the seen height and
    reaches below the floor; an empty slot's stands 100 m under the floor.
    """

    def __init__(self, *, scene_graph: SceneGraph, num_slots: int, radius: float):
        super().__init__()
        if not radius > 0:
            raise ValueError(f"radius={radius!r} must be > 0")
        if num_slots < 0:
            raise ValueError(f"num_slots={num_slots!r} must be >= 0")
        self._n = int(num_slots)
        self._source_id = scene_graph.RegisterSource("seen_operators")
        self._frame_ids, self._geometry_ids = [], []
        for i in range(self._n):
            frame_id = scene_graph.RegisterFrame(self._source_id, GeometryFrame(f"seen_{i}"))
            instance = GeometryInstance(
                RigidTransform([0.0, 0.0, -_LENGTH_M / 2]), Cylinder(radius, _LENGTH_M), f"seen_{i}"
            )
            instance.set_proximity_properties(ProximityProperties())
            self._frame_ids.append(frame_id)
            self._geometry_ids.append(
                scene_graph.RegisterGeometry(self._source_id, frame_id, instance)
            )
        self._states_port = self.DeclareVectorInputPort("seen_states", STATE_SIZE * self._n)
        self.DeclareAbstractOutputPort(
            "geometry_pose", lambda: AbstractValue.Make(FramePoseVector()), self._CalcPoses
        )

    @property
    def source_id(self):
        return self._source_id

    @property
    def geometry_ids(self) -> list:
        """The cylinder of each slot, in slot order."""
        return list(self._geometry_ids)

    def _CalcPoses(self, context, output):
        states = self._states_port.Eval(context).reshape(self._n, STATE_SIZE).tolist()
        poses = output.get_mutable_value()
        # One transform re-used (constructing one costs about ten times setting it).
        X_WF = RigidTransform()
        for frame_id, (x, y, height, present) in zip(self._frame_ids, states, strict=True):
            if present > 0.5 and math.isfinite(x) and math.isfinite(y) and math.isfinite(height):
                X_WF.set_translation([x, y, height])
            else:
                X_WF.set_translation([0.0, 0.0, _PARKED_Z_M])
            poses.set_value(frame_id, X_WF)
