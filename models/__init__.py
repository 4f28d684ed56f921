"""Model files of the barrierless cell, addressed as ``package://barrierless/<file>``.

The folder holds the UR3 (``ur3.urdf``, built from the standard DH table), a gripper sized
like the Robotiq 2F-85 (``gripper_2f85.urdf``), a table, a floor and the cell's model
directives (``cell.dmd.yaml``). This module resolves the package, loads the cell into a
plant and reads joint limits back from the URDFs, so no limit is written twice.

Module attributes ``UR3_POSITION_LOWER``, ``UR3_POSITION_UPPER``, ``UR3_VELOCITY_LIMITS``
and ``UR3_EFFORT_LIMITS`` are read-only arrays parsed from ``ur3.urdf`` on first access.
"""

from __future__ import annotations

import dataclasses
import functools
import pathlib
from typing import NamedTuple

import numpy as np
from pydrake.geometry import SceneGraph
from pydrake.multibody.parsing import PackageMap, Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.systems.framework import Diagram, DiagramBuilder

# Defined in core, where the scenario's checks resolve the same paths; re-exported here.
from barrierless.scenario_files import PACKAGE_NAME, resolve_weights_path  # noqa: F401

MODELS_DIR: pathlib.Path = pathlib.Path(__file__).resolve().parent
"""The folder of the ``barrierless`` package (the one holding ``package.xml``)."""

CELL_DIRECTIVES_URL = "package://barrierless/cell.dmd.yaml"
UR3_URDF_URL = "package://barrierless/ur3.urdf"
GRIPPER_URDF_URL = "package://barrierless/gripper_2f85.urdf"

# Model instance and frame names that cell.dmd.yaml creates.
UR3_MODEL_NAME = "ur3"
GRIPPER_MODEL_NAME = "gripper"
ROBOT_BASE_BODY_NAME = "base_link"  # the UR3's base body (ur3.urdf)
TOOL_FRAME_NAME = "tool0"
TCP_FRAME_NAME = "tcp"
ROBOT_BASE_BODY_NAME = "base_link"
CAMERA_FRAME_NAME = "camera"

UR3_JOINT_NAMES: tuple[str, ...] = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
GRIPPER_JOINT_NAMES: tuple[str, ...] = ("left_finger_joint", "right_finger_joint")

GRIPPER_STROKE_M = 0.085
"""Opening of the fully open gripper; each finger joint travels half of it (0 = open)."""
GRIPPER_LENGTH_M = 0.1628
"""Mounting face (ur3::tool0) to fingertips, along the tool z axis; the tcp frame is there."""

_LAZY_UR3_LIMITS = {
    "UR3_POSITION_LOWER": "position_lower",
    "UR3_POSITION_UPPER": "position_upper",
    "UR3_VELOCITY_LIMITS": "velocity",
    "UR3_EFFORT_LIMITS": "effort",
}


def add_package_paths(package_map: PackageMap) -> None:
    """Makes ``package://barrierless/...`` resolve to :data:`MODELS_DIR`.

    Args:
        package_map: The map to extend, e.g. ``parser.package_map()``. A map that already
            knows the package is left as it is.
    """
    if not package_map.Contains(PACKAGE_NAME):
        package_map.AddPackageXml(str(MODELS_DIR / "package.xml"))


def make_parser(plant: MultibodyPlant) -> Parser:
    """Returns a Parser for ``plant`` that resolves ``package://barrierless``.

    Args:
        plant: An unfinalized plant.

    Returns:
        The parser.
    """
    parser = Parser(plant)
    add_package_paths(parser.package_map())
    return parser


def load_cell(
    plant: MultibodyPlant, directives_url: str = CELL_DIRECTIVES_URL
) -> list[ModelInstanceIndex]:
    """Adds the cell of ``cell.dmd.yaml`` (floor, table, ur3, gripper, camera frame).

    Args:
        plant: An unfinalized plant, registered with a SceneGraph if geometry is wanted.
        directives_url: the model directives to load instead (a scenario's
            ``directives_file``).

    Returns:
        The model instances added, in directive order (floor, table, ur3, gripper).
    """
    return make_parser(plant).AddModels(url=directives_url)


class CellPlant(NamedTuple):
    """A built diagram holding only the cell's plant and its scene graph."""

    diagram: Diagram
    plant: MultibodyPlant
    scene_graph: SceneGraph


def make_cell_plant(
    time_step: float = 0.0, *, directives_url: str = CELL_DIRECTIVES_URL
) -> CellPlant:
    """Builds a finalized cell plant and scene graph in a fresh diagram.

    Meant for kinematics, inverse kinematics and distance queries (and tests); a
    plant context taken from ``diagram.CreateDefaultContext()`` answers geometry queries.

    Args:
        time_step: The plant's discrete time step in seconds; 0 for a continuous plant.
        directives_url: the cell's model directives (default ``cell.dmd.yaml``).

    Returns:
        The diagram, the plant and the scene graph.

    Raises:
        ValueError: If ``time_step`` is negative.
    """
    if not time_step >= 0.0:
        raise ValueError(f"time_step={time_step!r} must be >= 0")
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step)
    load_cell(plant, directives_url)
    plant.Finalize()
    diagram = builder.Build()
    diagram.set_name("cell_plant")
    return CellPlant(diagram=diagram, plant=plant, scene_graph=scene_graph)


@dataclasses.dataclass(frozen=True)
class JointLimits:
    """Limits of a set of one-dof joints, in the order of ``names``.

    Attributes:
        names: Joint names.
        position_lower: Lower position limits (rad or m).
        position_upper: Upper position limits (rad or m).
        velocity: Symmetric velocity limits (rad/s or m/s), the joints' upper limits.
        effort: Effort limits of the joints' actuators (N m or N).
    """

    names: tuple[str, ...]
    position_lower: np.ndarray
    position_upper: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


def _read_only(values: list[float]) -> np.ndarray:
    array = np.array(values, dtype=float)
    array.setflags(write=False)
    return array


def joint_limits(
    plant: MultibodyPlant, model_instance: ModelInstanceIndex, joint_names: tuple[str, ...]
) -> JointLimits:
    """Reads position, velocity and effort limits of one-dof joints from a finalized plant.

    Args:
        plant: A finalized plant.
        model_instance: The model instance holding the joints.
        joint_names: The joints, in the order wanted.

    Returns:
        The limits as read-only arrays.

    Raises:
        ValueError: If a joint is not one-dof, has asymmetric velocity limits or no actuator.
    """
    actuated = {
        plant.get_joint_actuator(index).joint().index(): plant.get_joint_actuator(index)
        for index in plant.GetJointActuatorIndices(model_instance)
    }
    lower, upper, velocity, effort = [], [], [], []
    for name in joint_names:
        joint = plant.GetJointByName(name, model_instance)
        if joint.num_positions() != 1:
            raise ValueError(f"joint {name!r} has {joint.num_positions()} positions, not 1")
        v_lower, v_upper = joint.velocity_lower_limits()[0], joint.velocity_upper_limits()[0]
        if v_lower != -v_upper:
            raise ValueError(f"joint {name!r} velocity limits ({v_lower!r}, {v_upper!r}) differ")
        if joint.index() not in actuated:
            raise ValueError(f"joint {name!r} has no actuator")
        lower.append(joint.position_lower_limits()[0])
        upper.append(joint.position_upper_limits()[0])
        velocity.append(v_upper)
        effort.append(actuated[joint.index()].effort_limit())
    return JointLimits(
        names=tuple(joint_names),
        position_lower=_read_only(lower),
        position_upper=_read_only(upper),
        velocity=_read_only(velocity),
        effort=_read_only(effort),
    )


@functools.cache
def _limits_from_urdf(url: str, joint_names: tuple[str, ...]) -> JointLimits:
    plant = MultibodyPlant(time_step=0.0)
    (model_instance,) = make_parser(plant).AddModels(url=url)
    plant.Finalize()
    return joint_limits(plant, model_instance, joint_names)


def ur3_limits() -> JointLimits:
    """Returns the UR3's joint limits, parsed (once) from ``ur3.urdf``.

    Returns:
        Limits in the order of :data:`UR3_JOINT_NAMES`.
    """
    return _limits_from_urdf(UR3_URDF_URL, UR3_JOINT_NAMES)


def gripper_limits() -> JointLimits:
    """Returns the gripper's finger-joint limits, parsed (once) from ``gripper_2f85.urdf``.

    Returns:
        Limits in the order of :data:`GRIPPER_JOINT_NAMES`.
    """
    return _limits_from_urdf(GRIPPER_URDF_URL, GRIPPER_JOINT_NAMES)


def __getattr__(name: str) -> np.ndarray:
    if name in _LAZY_UR3_LIMITS:
        return getattr(ur3_limits(), _LAZY_UR3_LIMITS[name])
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
