"""The station: the cell's hardware as one Diagram, with the ports a real UR3 and camera offer.

Simulated, the station holds the plant (floor, table, UR3, gripper), the UR-like joint
controller, the gripper's finger drive, the operators walking through the cell and the depth
camera(s). A real station (``hardware=True``) will offer the same ports from drivers; until a
driver exists it refuses with a clear error rather than pretend.

Ports (see :data:`STATION_INPUTS`, :data:`STATION_OUTPUTS`, :func:`camera_port_name`):

- inputs ``ur3.position_commanded`` (6), ``ur3.velocity_commanded`` (6),
  ``gripper.opening_commanded`` (1, metres);
- outputs ``ur3.position_measured`` (6), ``ur3.velocity_estimated`` (6),
  ``gripper.opening_measured`` (1), and ``camera_<name>.depth_image_16u`` per camera of a
  rendered-perception scenario;
- simulation-only outputs, for the judge and the evaluation alone, never for the safety
  function (:data:`SIMULATION_ONLY_OUTPUTS`): ``query_object``, ``operators.true_states``,
  ``plant.positions`` (every plant joint position, in the plant's order: what poses the robot's
  geometry) and ``camera_<name>.label_image``.

The arm is either dynamic (``scenario.station.arm == "dynamic"``, the default: the plant
integrates the UR-like inverse-dynamics joint controller's torques) or kinematic
(``"kinematic"``: the arm is where it is commanded, measured position = commanded position and
measured velocity = commanded velocity, and the geometry is posed from the command by a
MultibodyPositionToGeometryPose; no dynamics, for fast Monte-Carlo trials). Both offer the same
ports.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.geometry import (
    Box,
    CollisionFilterDeclaration,
    GeometryInstance,
    GeometrySet,
    MakePhongIllustrationProperties,
    Meshcat,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    PerceptionProperties,
    Role,
    SceneGraph,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.controllers import InverseDynamicsController
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    AffineSystem,
    ConstantVectorSource,
    Demultiplexer,
    MatrixGain,
    Multiplexer,
    PassThrough,
)
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from barrierless.guards import guard_segments
from barrierless.models import (
    GRIPPER_MODEL_NAME,
    GRIPPER_STROKE_M,
    UR3_MODEL_NAME,
    add_package_paths,
)
from barrierless.scenario import ARMS, Scenario, scene_cameras
from barrierless.systems.camera import DepthErrors, add_depth_camera
from barrierless.systems.low_poly import simplify_perception_geometry
from barrierless.systems.operators import (
    OperatorMotion,
    OperatorShape,
    PerceptionBodies,
    WalkingPath,
)

STATION_NAME = "station"
# The simulation-only output of every plant joint position (plant order): the robot's pose as
# SceneGraph sees it, for a judge that measures separation after a run (diagrams.trial_judge).
PLANT_POSITIONS = "plant.positions"
# The inputs a real UR3 (servoJ-like joint command) and a real gripper take.
STATION_INPUTS = ("ur3.position_commanded", "ur3.velocity_commanded", "gripper.opening_commanded")
# The outputs a real UR3 and gripper offer (cameras add camera_port_name(name)).
POSITION_MEASURED = "ur3.position_measured"
STATION_OUTPUTS = (POSITION_MEASURED, "ur3.velocity_estimated", "gripper.opening_measured")
# Outputs that only a simulation has: the judge's and the evaluation's, never the safety
# function's (a test checks that the safety controller takes none of them).
SIMULATION_ONLY_OUTPUTS = ("query_object", "operators.true_states", PLANT_POSITIONS)
# Per camera, a simulation-only label image (which pixel shows which operator).
LABEL_IMAGE_SUFFIX = ".label_image"
# Joint-space tracking gains of the simulated UR controller (per joint, 1/s^2 and 1/s).
_KP, _KD = 400.0, 40.0
# The arm models a station offers (Scenario.station.arm).
ARM_MODELS = ARMS
# The kinematic arm's plant only holds the geometry and the Context the cell sets the start
# pose in; it steps once (at t = 0, at rest, without gravity or actuation: nothing moves) and
# then not again within any trial.
_KINEMATIC_PLANT_STEP_S = 1.0e9


def camera_port_name(camera_name: str) -> str:
    """The station output carrying a camera's depth image (uint16 millimetres)."""
    return f"camera_{camera_name}.depth_image_16u"


def label_port_name(camera_name: str) -> str:
    """The simulation-only station output carrying a camera's label image."""
    return f"camera_{camera_name}{LABEL_IMAGE_SUFFIX}"


def is_simulation_only(port_name: str) -> bool:
    """Whether a station output exists in simulation only (the safety function must not read it)."""
    return port_name in SIMULATION_ONLY_OUTPUTS or port_name.endswith(LABEL_IMAGE_SUFFIX)


def scenario_cameras(scenario: Scenario) -> list:
    """The cameras the scenario declares (CameraConfigs, whether or not the station renders
    them): its `cameras`, or its one `camera`."""
    return [entry.config for entry in scene_cameras(scenario)]


def station_cameras(scenario: Scenario) -> list:
    """The cameras whose depth images the station outputs (none without rendered perception)."""
    return scenario_cameras(scenario) if scenario.perception == "rendered" else []


@dataclasses.dataclass
class StationParts:
    """Handles to the systems inside a simulated station (for tests, the judge and set-up).

    Attributes:
        plant: the MultibodyPlant (floor, table, UR3, gripper).
        scene_graph: its SceneGraph.
        operators: the OperatorMotion system.
        camera_models: per camera name, its KinectDepthModel (the noisy depth frames).
    """

    plant: MultibodyPlant
    scene_graph: object
    operators: OperatorMotion
    camera_models: dict


def station_parts(station: Diagram, scenario: Scenario) -> StationParts:
    """Handles to the systems of a station that :func:`make_station` built from ``scenario``."""
    return StationParts(
        plant=station.GetSubsystemByName("plant"),
        scene_graph=station.GetSubsystemByName("scene_graph"),
        operators=station.GetSubsystemByName("operators"),
        camera_models={
            camera.name: station.GetSubsystemByName(f"{camera.name}_kinect")
            for camera in station_cameras(scenario)
        },
    )


def operator_shapes(scenario: Scenario) -> list[OperatorShape]:
    """The scenario's operators as shapes."""
    return [
        OperatorShape(
            name=op.name, height=op.height, body_radius=op.body_radius, head_radius=op.head_radius
        )
        for op in scenario.operators
    ]


def operator_paths(operators) -> list[WalkingPath]:
    """The walking paths of scenario operators (``scenario.operators``)."""
    return [
        WalkingPath.from_waypoints(
            xy=[p.xy for p in op.path],
            speeds=[p.speed for p in op.path],
            pauses=[p.pause for p in op.path],
            start_time=op.start_time,
            crouches=[p.crouch for p in op.path],
        )
        for op in operators
    ]


def _add_plant(builder: DiagramBuilder, scenario: Scenario, *, kinematic: bool = False):
    if kinematic:
        # Posed by the command (see _add_kinematic_drive), not by the plant's own state.
        plant = builder.AddNamedSystem("plant", MultibodyPlant(time_step=_KINEMATIC_PLANT_STEP_S))
        scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
        plant.RegisterAsSourceForSceneGraph(scene_graph)
        builder.Connect(scene_graph.get_query_output_port(), plant.get_geometry_query_input_port())
    else:
        plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
        plant.set_name("plant")
    parser = Parser(plant)
    add_package_paths(parser.package_map())
    parser.AddModels(url=scenario.directives_file)
    # The arm is position-controlled and its routine is planned collision-free: contact between
    # plant bodies is excluded so that no contact force fights the controller (the separation
    # monitor, not contact, judges operator safety).
    plant_geometries = GeometrySet()
    for body_index in range(plant.num_bodies()):
        body = plant.get_body(BodyIndex(body_index))
        plant_geometries.Add(plant.GetCollisionGeometriesForBody(body))
    if kinematic:
        plant.mutable_gravity_field().set_gravity_vector(np.zeros(3))
    plant.Finalize()
    scene_graph.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeWithin(plant_geometries)
    )
    return plant, scene_graph, plant_geometries


def _desired_state_permutation(plant: MultibodyPlant) -> np.ndarray:
    """Matrix P with x_desired(plant order) = P @ [q_arm(6), q_fingers(2), v_arm(6), v_fingers(2)]."""
    nq, nv = plant.num_positions(), plant.num_velocities()
    columns_q, columns_v = [], []
    for name in (UR3_MODEL_NAME, GRIPPER_MODEL_NAME):
        for joint_index in plant.GetJointIndices(plant.GetModelInstanceByName(name)):
            joint = plant.get_joint(joint_index)
            if joint.num_positions() == 0:
                continue
            columns_q.append(joint.position_start())
            columns_v.append(nq + joint.velocity_start())
    stacked = columns_q + columns_v
    if len(stacked) != nq + nv:
        raise RuntimeError(
            f"the cell plant has {nq} positions and {nv} velocities, but the arm and gripper "
            f"provide {len(columns_q)}: every plant joint must belong to the robot"
        )
    permutation = np.zeros((nq + nv, nq + nv))
    for k, row in enumerate(stacked):
        permutation[row, k] = 1.0
    return permutation


def finger_positions_from_opening(opening: float) -> np.ndarray:
    """Finger joint positions (left, right) of a gripper opening width, metres."""
    closing = (GRIPPER_STROKE_M - float(opening)) / 2
    return np.array([closing, closing])


def _finger_positions_from_opening_system() -> AffineSystem:
    """The stateless system y = finger_positions_from_opening(u)."""
    return AffineSystem(
        A=np.zeros((0, 0)),
        B=np.zeros((0, 1)),
        f0=np.zeros(0),
        C=np.zeros((2, 0)),
        D=np.array([[-0.5], [-0.5]]),
        y0=np.full(2, GRIPPER_STROKE_M / 2),
    )


def _opening_from_finger_state_system() -> AffineSystem:
    """The stateless system opening = stroke - q_left - q_right, from [q_l, q_r, v_l, v_r]."""
    return AffineSystem(
        A=np.zeros((0, 0)),
        B=np.zeros((0, 4)),
        f0=np.zeros(0),
        C=np.zeros((1, 0)),
        D=np.array([[-1.0, -1.0, 0.0, 0.0]]),
        y0=np.array([GRIPPER_STROKE_M]),
    )


def _add_robot_drive(builder: DiagramBuilder, plant: MultibodyPlant) -> None:
    """The UR-like joint controller and the finger drive, with the station's robot ports."""
    n = plant.num_positions()
    controller = builder.AddSystem(
        InverseDynamicsController(
            plant,
            kp=np.full(n, _KP),
            ki=np.zeros(n),
            kd=np.full(n, _KD),
            has_reference_acceleration=False,
        )
    )
    controller.set_name("controller")
    # Opening width -> finger joints (0 = open, GRIPPER_STROKE_M / 2 = closed, each).
    finger_split = builder.AddNamedSystem("finger_split", _finger_positions_from_opening_system())
    finger_velocity = builder.AddNamedSystem("finger_velocity", ConstantVectorSource(np.zeros(2)))
    mux = builder.AddNamedSystem("desired_state_mux", Multiplexer([6, 2, 6, 2]))
    reorder = builder.AddNamedSystem("desired_state", MatrixGain(_desired_state_permutation(plant)))
    builder.ExportInput(mux.get_input_port(0), "ur3.position_commanded")
    builder.ExportInput(mux.get_input_port(2), "ur3.velocity_commanded")
    builder.ExportInput(finger_split.get_input_port(), "gripper.opening_commanded")
    builder.Connect(finger_split.get_output_port(), mux.get_input_port(1))
    builder.Connect(finger_velocity.get_output_port(), mux.get_input_port(3))
    builder.Connect(mux.get_output_port(), reorder.get_input_port())
    builder.Connect(reorder.get_output_port(), controller.get_input_port_desired_state())
    builder.Connect(plant.get_state_output_port(), controller.get_input_port_estimated_state())
    builder.Connect(controller.get_output_port_control(), plant.get_actuation_input_port())

    arm = plant.GetModelInstanceByName(UR3_MODEL_NAME)
    arm_state = builder.AddNamedSystem("ur3_state", Demultiplexer([6, 6]))
    builder.Connect(plant.get_state_output_port(arm), arm_state.get_input_port())
    builder.ExportOutput(arm_state.get_output_port(0), "ur3.position_measured")
    builder.ExportOutput(arm_state.get_output_port(1), "ur3.velocity_estimated")
    gripper = plant.GetModelInstanceByName(GRIPPER_MODEL_NAME)
    opening = builder.AddNamedSystem("gripper_opening", _opening_from_finger_state_system())
    builder.Connect(plant.get_state_output_port(gripper), opening.get_input_port())
    builder.ExportOutput(opening.get_output_port(), "gripper.opening_measured")
    plant_state = builder.AddNamedSystem(
        "plant_state", Demultiplexer([plant.num_positions(), plant.num_velocities()])
    )
    builder.Connect(plant.get_state_output_port(), plant_state.get_input_port())
    builder.ExportOutput(plant_state.get_output_port(0), PLANT_POSITIONS)


def _add_guards(scene_graph, scenario: Scenario) -> None:
    """Registers each guard's pieces as anchored boxes, seen by the cameras and drawn in Meshcat
    (no proximity role: the plant must not meet geometry it does not own, and the judge measures
    operator-robot distance only)."""
    if not scenario.guards:
        return
    source_id = scene_graph.RegisterSource("guards")
    for piece, (start, end, k) in enumerate(guard_segments(scenario.guards)):
        guard = scenario.guards[k]
        d = end - start
        length = float(np.linalg.norm(d))
        if length == 0.0:
            continue
        centre = (start + end) / 2
        X_WG = RigidTransform(
            RollPitchYaw(0.0, 0.0, float(np.arctan2(d[1], d[0]))),
            [centre[0], centre[1], guard.height / 2],
        )
        instance = GeometryInstance(
            X_WG, Box(length, guard.thickness, guard.height), f"guard_{k}_{guard.name}_{piece}"
        )
        instance.set_perception_properties(PerceptionProperties())
        instance.set_illustration_properties(
            MakePhongIllustrationProperties(np.array([0.9, 0.75, 0.1, 1.0]))
        )
        scene_graph.RegisterAnchoredGeometry(source_id, instance)


def _add_kinematic_drive(builder: DiagramBuilder, plant: MultibodyPlant, scene_graph) -> None:
    """The kinematic arm: the station's robot ports with the arm exactly where it is commanded.

    ``ur3.position_measured`` is ``ur3.position_commanded``, ``ur3.velocity_estimated`` is
    ``ur3.velocity_commanded`` and ``gripper.opening_measured`` is
    ``gripper.opening_commanded``; the plant's geometry is posed from the commanded joint
    positions. (The pass-through is direct feedthrough; the safety controller's commands do not
    depend on the measured ports, so no algebraic loop forms.)
    """
    position = builder.AddNamedSystem("ur3_position", PassThrough(6))
    velocity = builder.AddNamedSystem("ur3_velocity", PassThrough(6))
    opening = builder.AddNamedSystem("gripper_opening", PassThrough(1))
    builder.ExportInput(position.get_input_port(), "ur3.position_commanded")
    builder.ExportInput(velocity.get_input_port(), "ur3.velocity_commanded")
    builder.ExportInput(opening.get_input_port(), "gripper.opening_commanded")
    builder.ExportOutput(position.get_output_port(), "ur3.position_measured")
    builder.ExportOutput(velocity.get_output_port(), "ur3.velocity_estimated")
    builder.ExportOutput(opening.get_output_port(), "gripper.opening_measured")
    finger_split = builder.AddNamedSystem("finger_split", _finger_positions_from_opening_system())
    builder.Connect(opening.get_output_port(), finger_split.get_input_port())
    mux = builder.AddNamedSystem("commanded_positions", Multiplexer([6, 2]))
    builder.Connect(position.get_output_port(), mux.get_input_port(0))
    builder.Connect(finger_split.get_output_port(), mux.get_input_port(1))
    nq = plant.num_positions()
    reorder = builder.AddNamedSystem(
        "plant_positions", MatrixGain(_desired_state_permutation(plant)[:nq, :nq])
    )
    to_pose = builder.AddNamedSystem("arm_pose", MultibodyPositionToGeometryPose(plant))
    builder.Connect(mux.get_output_port(), reorder.get_input_port())
    builder.Connect(reorder.get_output_port(), to_pose.get_input_port())
    builder.ExportOutput(reorder.get_output_port(), PLANT_POSITIONS)
    builder.Connect(
        to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id())
    )


def _add_operators(
    builder: DiagramBuilder,
    scene_graph,
    plant_geometries: GeometrySet,
    scenario: Scenario,
    max_operators: int | None,
    operator_bodies: PerceptionBodies | None = None,
) -> OperatorMotion:
    """The operators' OperatorMotion, posing its geometry in ``scene_graph`` and filtered
    against the plant's."""
    operators = builder.AddSystem(
        OperatorMotion(
            shapes=operator_shapes(scenario),
            paths=operator_paths(scenario.operators),
            scene_graph=scene_graph,
            update_period=scenario.rates.control_period,
            num_slots=max_operators,
            perception_bodies=operator_bodies,
        )
    )
    operators.set_name("operators")
    builder.Connect(
        operators.GetOutputPort("geometry_pose"),
        scene_graph.get_source_pose_port(operators.source_id),
    )
    operators.filter_collisions_with(scene_graph, plant_geometries)
    return operators


def make_station(
    scenario: Scenario,
    *,
    meshcat: Meshcat | None = None,
    hardware: bool = False,
    max_operators: int | None = None,
    operator_bodies: PerceptionBodies | None = None,
    depth_errors: DepthErrors | None = None,
) -> Diagram:
    """Builds the station Diagram of a scenario (see the module docstring for its ports).

    Args:
        scenario: the (validated) scenario.
        meshcat: when given, the station's geometry is drawn there.
        hardware: True asks for the real arm and camera behind the same ports.
        max_operators: operator slots (the most operators one trial may have); default the
            scenario's operator count.
        operator_bodies: what the cameras see of the operators (``OperatorMotion``'s
            ``perception_bodies``); None: the cylinder and sphere that the judge uses.
        depth_errors: the cameras' depth error model in place of the scenario's
            ``depth_noise`` (`KinectDepthModel`'s ``errors``, e.g. a held-out scene family's);
            None: the scenario's.

    Returns:
        The station Diagram, named :data:`STATION_NAME`; :func:`station_parts` gives handles to
        its systems.

    Raises:
        NotImplementedError: for ``hardware=True``: no driver exists yet.
    """
    if hardware:
        raise NotImplementedError(
            "hardware=True: the real-hardware station is not available yet (no UR3 RTDE or "
            "depth-camera driver exists in barrierless); run the simulated station instead"
        )
    arm = scenario.station.arm
    if arm not in ARM_MODELS:
        raise ValueError(f"scenario.station.arm={arm!r} must be one of {ARM_MODELS}")
    kinematic = arm == "kinematic"
    builder = DiagramBuilder()
    plant, scene_graph, plant_geometries = _add_plant(builder, scenario, kinematic=kinematic)
    if kinematic:
        _add_kinematic_drive(builder, plant, scene_graph)
    else:
        _add_robot_drive(builder, plant)
    _add_guards(scene_graph, scenario)

    operators = _add_operators(
        builder, scene_graph, plant_geometries, scenario, max_operators, operator_bodies
    )
    builder.ExportOutput(operators.GetOutputPort("operator_states"), "operators.true_states")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")

    if station_cameras(scenario):
        # Render curved shapes as low-poly meshes (as the detector's training frames are).
        simplify_perception_geometry(scene_graph, [plant.get_source_id(), operators.source_id])
    rendered = scene_cameras(scenario) if station_cameras(scenario) else []
    for stream, entry in enumerate(rendered):
        camera_config = entry.config
        camera = add_depth_camera(
            builder,
            scene_graph,
            camera=camera_config,
            noise=entry.depth_noise,
            seed=scenario.random_seed,
            plant=plant,
            stream=stream,
            errors=depth_errors,
        )
        builder.ExportOutput(
            camera.model.GetOutputPort("depth_image_16u"), camera_port_name(camera_config.name)
        )
        builder.ExportOutput(
            camera.model.GetOutputPort("label_image"), label_port_name(camera_config.name)
        )

    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(
            builder,
            scene_graph,
            meshcat,
            MeshcatVisualizerParams(
                role=Role.kIllustration, publish_period=scenario.rates.visualization_period
            ),
        )
    station = builder.Build()
    station.set_name(STATION_NAME)
    return station


def robot_collision_geometries(plant: MultibodyPlant) -> list:
    """The robot's (arm and gripper) collision geometries, the ones a judge measures operators
    against, in the plant's body order."""
    return [
        geometry_id
        for name in (UR3_MODEL_NAME, GRIPPER_MODEL_NAME)
        for body_index in plant.GetBodyIndices(plant.GetModelInstanceByName(name))
        for geometry_id in plant.GetCollisionGeometriesForBody(plant.get_body(body_index))
    ]


def make_judge_geometry(scenario: Scenario, *, max_operators: int) -> Diagram:
    """The geometry a judge measures, without anything that moves it: for separation after a run.

    The station's plant (its robot, table and floor as :func:`make_station` parses them) posed
    from the exported input :data:`PLANT_POSITIONS` (every plant joint position, as the
    station's simulation-only output of that name gives them), the operators'
    :class:`OperatorMotion` with ``max_operators`` slots (posed from its discrete state, which
    the caller sets), and the exported ``query_object``. Set a logged sample's positions and
    operator states in its Context and SceneGraph answers what it answered in the run.
    """
    builder = DiagramBuilder()
    plant, scene_graph, plant_geometries = _add_plant(builder, scenario, kinematic=True)
    to_pose = builder.AddNamedSystem("plant_pose", MultibodyPositionToGeometryPose(plant))
    builder.ExportInput(to_pose.get_input_port(), PLANT_POSITIONS)
    builder.Connect(
        to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id())
    )
    _add_operators(builder, scene_graph, plant_geometries, scenario, max_operators)
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    diagram = builder.Build()
    diagram.set_name("judge_geometry")
    return diagram
