"""Robot self-filter: a detection on the robot's own surface is not a head.

The safety controller knows where its robot is: its joint positions are measured, and the
cell's model says what surface each link has. A detector that fires on the arm or the gripper
(an upturned wrist or a gripper at head height looks like a head from above) reports a point
the depth image shows *on that surface*. :func:`points_on_robot` lifts each detection to the
point its pixel sees (the median depth of the 5 x 5 pixels around it, as
:mod:`barrierless.systems.head_suppression` does) and asks the controller's own SceneGraph,
posed from the measured joints, for that point's signed distance to the robot's geometry
(arm and gripper only: the table and the floor are not the robot). A detection whose point
lies within ``margin_m`` of the robot's surface, or inside it, is dropped.

What it costs, and why it is safe: a head is dropped only when the surface its pixel shows is
within ``margin_m`` (3 cm by default: the depth noise at 2 m, about 1 cm, plus the model's and
the camera calibration's error) of the robot, i.e. a person whose head *touches* the arm. By
then the separation is already below any protective distance, and every stop has long been
asked for by the zones; a head seen beside, below or above the arm stays. A head hidden under
the arm is not seen by any detector. A detection without depth around its pixel is kept (the
cautious side). The filter does nothing for the perception surrogate (which never reports
the robot); in `perceive` it runs when the recording comes with the arm's joint positions
(``--joints``). It needs the controller's model to match the real robot, as the dynamic modes
do.

:class:`RobotSelfFilter` is the LeafSystem between the detector and one head per person.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.sensors import ImageDepth16U

from barrierless.models import GRIPPER_MODEL_NAME, UR3_MODEL_NAME, make_cell_plant
from barrierless.systems.head_suppression import detection_points
from barrierless.systems.leaf_system import WitnessFreeLeafSystem

DEFAULT_MARGIN_M = 0.03


class RobotModelGeometry:
    """The controller's own posed copy of the cell, for point-to-robot distances.

    Built from the scenario's directives (``make_cell_plant``); :meth:`distances` poses the arm
    at the given joint positions (the fingers as the model's default) in a scratch context it
    owns. That context holds no state of the system that uses it: every call sets all it reads.
    """

    def __init__(self, directives_url: str):
        cell = make_cell_plant(directives_url=directives_url)
        self._diagram, self._plant, self._scene_graph = cell.diagram, cell.plant, cell.scene_graph
        self._context = self._diagram.CreateDefaultContext()
        self._plant_context = self._plant.GetMyMutableContextFromRoot(self._context)
        self._sg_context = self._scene_graph.GetMyContextFromRoot(self._context)
        self._arm = self._plant.GetModelInstanceByName(UR3_MODEL_NAME)
        self.num_arm_positions = self._plant.num_positions(self._arm)
        self._robot_ids = set()
        for model in (UR3_MODEL_NAME, GRIPPER_MODEL_NAME):
            instance = self._plant.GetModelInstanceByName(model)
            for index in self._plant.GetBodyIndices(instance):
                body = self._plant.get_body(index)
                self._robot_ids.update(self._plant.GetCollisionGeometriesForBody(body))
        if not self._robot_ids:
            raise ValueError(f"{directives_url!r}: the robot has no collision geometry")
        base = self._plant.GetFrameByName("base_link", self._arm)
        self.X_WBase = base.CalcPoseInWorld(self._plant_context)
        """The arm's base in the model's world (the floor under it)."""

    def distances(self, q_arm: np.ndarray, points_W: np.ndarray, threshold: float) -> np.ndarray:
        """Signed distance of each point to the nearest robot geometry, capped at ``threshold``
        (points farther than it get ``inf``); nan rows stay nan."""
        q_arm = np.asarray(q_arm, dtype=float).reshape(-1)
        if q_arm.size != self.num_arm_positions:
            raise ValueError(
                f"q_arm has {q_arm.size} positions; the arm has {self.num_arm_positions}"
            )
        self._plant.SetPositions(self._plant_context, self._arm, q_arm)
        query = self._scene_graph.get_query_output_port().Eval(self._sg_context)
        out = np.full(len(points_W), np.inf)
        for i, p_W in enumerate(points_W):
            if not np.isfinite(p_W).all():
                out[i] = np.nan
                continue
            for result in query.ComputeSignedDistanceToPoint(p_W, threshold):
                if result.id_G in self._robot_ids:
                    out[i] = min(out[i], result.distance)
        return out


def points_on_robot(
    detections: np.ndarray,
    depth_mm: np.ndarray,
    K: np.ndarray,
    X_WC: RigidTransform | np.ndarray,
    q_arm: np.ndarray,
    robot: RobotModelGeometry,
    *,
    margin_m: float = DEFAULT_MARGIN_M,
) -> np.ndarray:
    """(M,) bool: the detection's pixel shows a point within ``margin_m`` of the robot."""
    points = detection_points(detections, depth_mm, K, X_WC)
    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    distance = robot.distances(q_arm, points, threshold=margin_m)
    return np.isfinite(distance) & (distance <= margin_m)


class RobotSelfFilter(WitnessFreeLeafSystem):
    """Drops the detections that lie on the robot's surface (see the module docstring).

    .. pydrake_system::
        name: RobotSelfFilter
        input_ports:
        - detections
        - depth_image_16u
        - ur3.position_measured
        output_ports:
        - detections
    """

    def __init__(
        self,
        *,
        K: np.ndarray,
        X_WC: RigidTransform,
        directives_url: str,
        margin_m: float = DEFAULT_MARGIN_M,
    ):
        super().__init__()
        if not (np.isfinite(margin_m) and margin_m > 0):
            raise ValueError(f"margin_m={margin_m!r} must be > 0")
        self._K = np.asarray(K, dtype=float)
        self._X_WC = X_WC
        self._margin = float(margin_m)
        self._robot = RobotModelGeometry(directives_url)
        self._detections = self.DeclareAbstractInputPort(
            "detections", AbstractValue.Make(np.zeros((0, 3)))
        )
        self._depth = self.DeclareAbstractInputPort(
            "depth_image_16u", AbstractValue.Make(ImageDepth16U())
        )
        self._q = self.DeclareVectorInputPort(
            "ur3.position_measured", self._robot.num_arm_positions
        )
        self.DeclareAbstractOutputPort(
            "detections", lambda: AbstractValue.Make(np.zeros((0, 3))), self._CalcDetections
        )

    def _CalcDetections(self, context, output):
        detections = np.asarray(self._detections.Eval(context), dtype=float).reshape(-1, 3)
        if len(detections) == 0:
            output.set_value(detections)
            return
        depth = self._depth.Eval(context).data[:, :, 0]
        on_robot = points_on_robot(
            detections,
            depth,
            self._K,
            self._X_WC,
            self._q.Eval(context),
            self._robot,
            margin_m=self._margin,
        )
        output.set_value(detections[~on_robot])
