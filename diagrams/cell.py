"""The one builder of the cell Diagram: UR3 + gripper, operators, zones, supervisor, loggers."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
from pydrake.geometry import (
    CollisionFilterDeclaration,
    GeometrySet,
    Meshcat,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Role,
)
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.controllers import InverseDynamicsController
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    AffineSystem,
    ConstantVectorSource,
    Demultiplexer,
    LogVectorOutput,
    MatrixGain,
    Multiplexer,
    VectorLogSink,
    ZeroOrderHold,
)

from barrierless.diagrams.routine import plan_routine_waypoints
from barrierless.models import GRIPPER_MODEL_NAME as GRIPPER_MODEL
from barrierless.models import GRIPPER_STROKE_M, add_package_paths
from barrierless.models import ROBOT_BASE_BODY_NAME as ROBOT_BASE_BODY
from barrierless.models import UR3_MODEL_NAME as ARM_MODEL
from barrierless.scenario import Scenario, scenario_ssm
from barrierless.ssm import SsmResult
from barrierless.systems.camera import add_depth_camera
from barrierless.systems.low_poly import simplify_perception_geometry
from barrierless.systems.operators import OperatorMotion, OperatorShape, WalkingPath
from barrierless.systems.position_estimator import PositionEstimator
from barrierless.systems.separation import SeparationMonitor
from barrierless.systems.supervisor import ModeSupervisor
from barrierless.systems.tracker import SortTracker
from barrierless.systems.trajectory_source import SpeedScaledTrajectorySource
from barrierless.systems.visualization import ZoneMeshcatVisualizer
from barrierless.systems.zones import ZoneClassifier

# Joint-space tracking gains of the simulated UR controller (per joint, 1/s^2 and 1/s).
_KP, _KD = 400.0, 40.0

# Names of the VectorLogSinks that `build_cell` adds (see CellDiagram.loggers).
LOGGED_SIGNALS = (
    "operator_states",  # ground truth x, y, height, present per operator
    "seen_states",  # x, y, height, present per slot, as the safety function sees them
    "zones",  # zone per slot, as the safety function sees it
    "distances",  # horizontal base distance per slot, as the safety function sees it
    "closest",  # [distance, zone, index] of the closest operator
    "speed_scale",  # commanded speed scale
    "protective_stop",  # 1 while a category-2 stop is requested
    "path_speed",  # actual path speed sigma of the trajectory source
    "arm_state",  # ur3 joint positions and velocities (measured)
    "arm_position_commanded",  # ur3 joint positions commanded by the trajectory source
    "separation",  # [current, minimum so far, operator index] least operator-robot distance
)


@dataclasses.dataclass
class PerceptionChain:
    """Handles to the rendered perception chain of a cell.

    Attributes:
        camera: the depth camera (RgbdSensor + Kinect error model) handles.
        detector: the HeadDetector.
        tracker: the SortTracker.
        estimator: the PositionEstimator (its ``operator_states`` feed the ZoneClassifier).
    """

    camera: object
    detector: object
    tracker: object
    estimator: object


def _add_rendered_perception(builder, scene_graph, plant, scenario: Scenario) -> PerceptionChain:
    """Depth camera -> head detector -> SORT tracker -> position estimator, in world coordinates.

    The camera captures at ``camera.fps`` (offset ``camera.capture_offset``); the tracker and
    the estimator update ``perception_config.processing_latency`` later, standing in for the
    chain's compute time.
    """
    # Deferred: torch (seconds), needed by rendered perception only.
    from barrierless.systems.head_detector import HeadDetector, HeadDetectorModel

    config = scenario.perception_config
    camera = add_depth_camera(
        builder,
        scene_graph,
        camera=scenario.camera,
        noise=scenario.depth_noise,
        seed=scenario.random_seed,
        plant=plant,
    )
    detector = builder.AddSystem(
        HeadDetector(
            model=HeadDetectorModel.load(config.detector.weights),
            score_threshold=config.detector.score_threshold,
        )
    )
    detector.set_name("head_detector")
    period = 1.0 / scenario.camera.fps
    tracker_offset = scenario.camera.capture_offset + config.processing_latency
    tracker = builder.AddSystem(
        SortTracker(config=config.tracker, period=period, offset=tracker_offset)
    )
    tracker.set_name("tracker")
    estimator = builder.AddSystem(
        PositionEstimator(
            K=camera.K,
            X_RC=camera.X_WC,
            head_radius=config.head_radius,
            max_operators=config.max_operators,
            period=period,
            offset=tracker_offset,
        )
    )
    estimator.set_name("position_estimator")
    depth = camera.model.GetOutputPort("depth_image_16u")
    builder.Connect(depth, detector.GetInputPort("depth_image_16u"))
    builder.Connect(detector.GetOutputPort("detections"), tracker.GetInputPort("detections"))
    builder.Connect(tracker.GetOutputPort("tracks"), estimator.GetInputPort("tracks"))
    builder.Connect(depth, estimator.GetInputPort("depth_image_16u"))
    return PerceptionChain(camera=camera, detector=detector, tracker=tracker, estimator=estimator)


@dataclasses.dataclass
class CellDiagram:
    """The built cell and handles to its parts.

    Attributes:
        diagram: the cell Diagram.
        plant: the MultibodyPlant (UR3, gripper, table, floor).
        scene_graph: the SceneGraph.
        operators: the OperatorMotion system.
        classifier: the ZoneClassifier.
        supervisor: the ModeSupervisor.
        trajectory: the SpeedScaledTrajectorySource.
        monitor: the SeparationMonitor.
        loggers: LOGGED_SIGNALS name -> VectorLogSink.
        perception: the camera-to-positions chain when the scenario's perception is
            "rendered", else None.
        ssm: the zone boundaries in force.
        p_WBase: the robot base position in the world frame.
        arm_velocity_limits: the UR3 joint velocity limits read from the model, rad/s.
    """

    diagram: Diagram
    plant: MultibodyPlant
    scene_graph: object
    operators: OperatorMotion
    classifier: ZoneClassifier
    supervisor: ModeSupervisor
    trajectory: SpeedScaledTrajectorySource
    monitor: SeparationMonitor
    loggers: dict[str, VectorLogSink]
    perception: PerceptionChain | None
    ssm: SsmResult
    p_WBase: np.ndarray
    arm_velocity_limits: np.ndarray


def _add_robot(builder: DiagramBuilder, scenario: Scenario):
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
    plant.Finalize()
    scene_graph.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeWithin(plant_geometries)
    )
    return plant, scene_graph, plant_geometries


def _robot_geometry_ids(plant: MultibodyPlant) -> list:
    ids = []
    for model_name in (ARM_MODEL, GRIPPER_MODEL):
        instance = plant.GetModelInstanceByName(model_name)
        for body_index in plant.GetBodyIndices(instance):
            ids.extend(plant.GetCollisionGeometriesForBody(plant.get_body(body_index)))
    return ids


def _desired_state_permutation(plant: MultibodyPlant) -> np.ndarray:
    """Matrix P with x_desired(plant order) = P @ [q_arm(6), q_fingers(2), v_arm(6), v_fingers(2)]."""
    nq, nv = plant.num_positions(), plant.num_velocities()
    arm = plant.GetModelInstanceByName(ARM_MODEL)
    gripper = plant.GetModelInstanceByName(GRIPPER_MODEL)
    columns_q, columns_v = [], []
    for instance in (arm, gripper):
        for joint_index in plant.GetJointIndices(instance):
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


def finger_positions_from_opening_system() -> AffineSystem:
    """The stateless system y = finger_positions_from_opening(u)."""
    return AffineSystem(
        A=np.zeros((0, 0)),
        B=np.zeros((0, 1)),
        f0=np.zeros(0),
        C=np.zeros((2, 0)),
        D=np.array([[-0.5], [-0.5]]),
        y0=np.full(2, GRIPPER_STROKE_M / 2),
    )


def build_cell(
    scenario: Scenario,
    *,
    meshcat: Meshcat | None = None,
    prebuild_callback: Callable[[DiagramBuilder, CellDiagram], None] | None = None,
) -> CellDiagram:
    """Builds the cell Diagram of a scenario.

    Exported ports (namespaced as in a hardware station):
    ``ur3.position_commanded``, ``ur3.velocity_commanded``, ``ur3.state_measured``,
    ``gripper.opening_commanded``, ``operators.states``, ``ssm.zones``, ``ssm.closest``,
    ``ssm.speed_scale``, ``ssm.protective_stop``, ``separation``, ``query_object``.

    Args:
        scenario: the (validated) scenario.
        meshcat: when given, the robot and the SSM layer are drawn there.
        prebuild_callback: called with the builder and the (not yet built) CellDiagram handles
            just before the Diagram is built; add or connect systems there.

    Returns:
        The built cell.
    """
    builder = DiagramBuilder()
    ssm = scenario_ssm(scenario)
    rates = scenario.rates
    plant, scene_graph, plant_geometries = _add_robot(builder, scenario)
    arm = plant.GetModelInstanceByName(ARM_MODEL)
    plant_context = plant.CreateDefaultContext()
    p_WBase = plant.EvalBodyPoseInWorld(
        plant_context, plant.GetBodyByName(ROBOT_BASE_BODY, arm)
    ).translation()
    arm_velocity_limits = plant.GetVelocityUpperLimits()[
        [
            plant.get_joint(j).velocity_start()
            for j in plant.GetJointIndices(arm)
            if plant.get_joint(j).num_velocities() > 0
        ]
    ]

    # Operators.
    shapes = [
        OperatorShape(
            name=op.name, height=op.height, body_radius=op.body_radius, head_radius=op.head_radius
        )
        for op in scenario.operators
    ]
    paths = [
        WalkingPath.from_waypoints(
            xy=[p.xy for p in op.path],
            speeds=[p.speed for p in op.path],
            pauses=[p.pause for p in op.path],
            start_time=op.start_time,
        )
        for op in scenario.operators
    ]
    operators = builder.AddSystem(
        OperatorMotion(
            shapes=shapes, paths=paths, scene_graph=scene_graph, update_period=rates.control_period
        )
    )
    operators.set_name("operators")
    builder.Connect(
        operators.GetOutputPort("geometry_pose"),
        scene_graph.get_source_pose_port(operators.source_id),
    )
    operators.filter_collisions_with(scene_graph, plant_geometries)

    # Routine and trajectory source.
    routine = scenario.routine
    if routine.joint_waypoints:
        q_waypoints = np.asarray(routine.joint_waypoints, dtype=float)
        gripper_closed = list(routine.joint_gripper_closed) or [False] * len(q_waypoints)
    else:
        # IK needs geometry queries: plan on a plant of the same directives in its own diagram.
        planning_builder = DiagramBuilder()
        planning_plant, _ = AddMultibodyPlantSceneGraph(planning_builder, time_step=0.0)
        planning_parser = Parser(planning_plant)
        add_package_paths(planning_parser.package_map())
        planning_parser.AddModels(url=scenario.directives_file)
        planning_plant.Finalize()
        planning_diagram = planning_builder.Build()
        planning_context = planning_diagram.CreateDefaultContext()
        plan = plan_routine_waypoints(
            planning_plant,
            planning_plant.GetMyMutableContextFromRoot(planning_context),
            pick_xyz=routine.pick_xyz,
            place_xyz=routine.place_xyz,
            approach_height=routine.approach_height,
            home_q=routine.home_q,
        )
        q_waypoints, gripper_closed = plan.q_waypoints, plan.gripper_closed
    trajectory = builder.AddSystem(
        SpeedScaledTrajectorySource(
            q_waypoints=q_waypoints,
            gripper_closed=gripper_closed,
            dwell_s=routine.dwell,
            velocity_limits=arm_velocity_limits,
            acceleration_limits=np.asarray(scenario.robot_limits.acceleration),
            stop_time_s=scenario.ssm.stop_time,
            update_period_s=rates.control_period,
            initial_speed_scale=scenario.static_mode.green,
        )
    )
    trajectory.set_name("trajectory")

    # Controller: inverse dynamics on the whole robot (arm + fingers).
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
    finger_split = builder.AddSystem(finger_positions_from_opening_system())
    finger_velocity = builder.AddSystem(ConstantVectorSource(np.zeros(2)))
    mux = builder.AddSystem(Multiplexer([6, 2, 6, 2]))
    reorder = builder.AddSystem(MatrixGain(_desired_state_permutation(plant)))
    builder.Connect(trajectory.GetOutputPort("gripper_opening"), finger_split.get_input_port())
    builder.Connect(trajectory.GetOutputPort("position"), mux.get_input_port(0))
    builder.Connect(finger_split.get_output_port(), mux.get_input_port(1))
    builder.Connect(trajectory.GetOutputPort("velocity"), mux.get_input_port(2))
    builder.Connect(finger_velocity.get_output_port(), mux.get_input_port(3))
    builder.Connect(mux.get_output_port(), reorder.get_input_port())
    builder.Connect(reorder.get_output_port(), controller.get_input_port_desired_state())
    builder.Connect(plant.get_state_output_port(), controller.get_input_port_estimated_state())
    builder.Connect(controller.get_output_port_control(), plant.get_actuation_input_port())

    # SSM: seen operator positions -> zones -> supervisor -> speed scale.
    num_operators = len(shapes)
    if scenario.perception == "rendered":
        # Render curved shapes as low-poly meshes (as the detector's training frames are).
        simplify_perception_geometry(scene_graph, [plant.get_source_id(), operators.source_id])
        perception = _add_rendered_perception(builder, scene_graph, plant, scenario)
        seen_states = perception.estimator.GetOutputPort("operator_states")
        num_slots = scenario.perception_config.max_operators
    else:
        # Ground truth, sampled at the camera rate.
        sampler = builder.AddSystem(ZeroOrderHold(1.0 / scenario.camera.fps, 4 * num_operators))
        sampler.set_name("operator_sampler")
        builder.Connect(operators.GetOutputPort("operator_states"), sampler.get_input_port())
        perception = None
        seen_states = sampler.get_output_port()
        num_slots = num_operators
    classifier = builder.AddSystem(
        ZoneClassifier(num_slots=num_slots, p_WBase_xy=p_WBase[:2], S_a=ssm.S_a_m, S_b=ssm.S_b_m)
    )
    classifier.set_name("zone_classifier")
    supervisor = builder.AddSystem(
        ModeSupervisor(
            update_period=rates.control_period,
            green_scale=scenario.static_mode.green,
            yellow_scale=scenario.static_mode.yellow,
        )
    )
    supervisor.set_name("mode_supervisor")
    builder.Connect(seen_states, classifier.GetInputPort("operator_states"))
    builder.Connect(classifier.GetOutputPort("closest"), supervisor.GetInputPort("closest"))
    builder.Connect(supervisor.GetOutputPort("speed_scale"), trajectory.GetInputPort("speed_scale"))

    # The judge: true separation between operator and robot geometry.
    monitor = builder.AddSystem(
        SeparationMonitor(
            operator_geometry_ids=[
                operators.operator_geometry_ids(i) for i in range(num_operators)
            ],
            robot_geometry_ids=_robot_geometry_ids(plant),
            update_period=rates.control_period,
        )
    )
    monitor.set_name("separation_monitor")
    builder.Connect(scene_graph.get_query_output_port(), monitor.GetInputPort("query_object"))

    arm_state = builder.AddSystem(Demultiplexer([6, 6]))
    builder.Connect(plant.get_state_output_port(arm), arm_state.get_input_port())

    # Exported ports.
    builder.ExportOutput(trajectory.GetOutputPort("position"), "ur3.position_commanded")
    builder.ExportOutput(trajectory.GetOutputPort("velocity"), "ur3.velocity_commanded")
    builder.ExportOutput(plant.get_state_output_port(arm), "ur3.state_measured")
    builder.ExportOutput(arm_state.get_output_port(0), "ur3.position_measured")
    builder.ExportOutput(arm_state.get_output_port(1), "ur3.velocity_estimated")
    builder.ExportOutput(trajectory.GetOutputPort("gripper_opening"), "gripper.opening_commanded")
    builder.ExportOutput(operators.GetOutputPort("operator_states"), "operators.states")
    builder.ExportOutput(classifier.GetOutputPort("zones"), "ssm.zones")
    builder.ExportOutput(classifier.GetOutputPort("closest"), "ssm.closest")
    builder.ExportOutput(supervisor.GetOutputPort("speed_scale"), "ssm.speed_scale")
    builder.ExportOutput(supervisor.GetOutputPort("protective_stop"), "ssm.protective_stop")
    builder.ExportOutput(monitor.GetOutputPort("separation"), "separation")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")

    # Loggers.
    sources = {
        "operator_states": operators.GetOutputPort("operator_states"),
        "seen_states": seen_states,
        "zones": classifier.GetOutputPort("zones"),
        "distances": classifier.GetOutputPort("distances"),
        "closest": classifier.GetOutputPort("closest"),
        "speed_scale": supervisor.GetOutputPort("speed_scale"),
        "protective_stop": supervisor.GetOutputPort("protective_stop"),
        "path_speed": trajectory.GetOutputPort("path_speed"),
        "arm_state": plant.get_state_output_port(arm),
        "arm_position_commanded": trajectory.GetOutputPort("position"),
        "separation": monitor.GetOutputPort("separation"),
    }
    loggers = {}
    for name in LOGGED_SIGNALS:
        logger = LogVectorOutput(sources[name], builder, rates.log_period)
        logger.set_name(f"log_{name}")
        loggers[name] = logger

    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(
            builder,
            scene_graph,
            meshcat,
            MeshcatVisualizerParams(
                role=Role.kIllustration, publish_period=rates.visualization_period
            ),
        )
        visualizer = builder.AddSystem(
            ZoneMeshcatVisualizer(
                meshcat=meshcat,
                shapes=shapes,
                num_slots=num_slots,
                p_WBase_xy=p_WBase[:2],
                boundaries=(ssm.S_a_m, ssm.S_b_m),
                publish_period=rates.visualization_period,
            )
        )
        visualizer.set_name("zone_visualizer")
        builder.Connect(
            operators.GetOutputPort("operator_states"), visualizer.GetInputPort("true_states")
        )
        builder.Connect(seen_states, visualizer.GetInputPort("seen_states"))
        builder.Connect(classifier.GetOutputPort("zones"), visualizer.GetInputPort("zones"))

    cell = CellDiagram(
        diagram=None,  # type: ignore[arg-type]  (set below, after the callback)
        plant=plant,
        scene_graph=scene_graph,
        operators=operators,
        classifier=classifier,
        supervisor=supervisor,
        trajectory=trajectory,
        monitor=monitor,
        loggers=loggers,
        perception=perception,
        ssm=ssm,
        p_WBase=np.asarray(p_WBase),
        arm_velocity_limits=np.asarray(arm_velocity_limits),
    )
    if prebuild_callback is not None:
        prebuild_callback(builder, cell)
    cell.diagram = builder.Build()
    cell.diagram.set_name("barrierless_cell")
    return cell


def initial_arm_positions(cell: CellDiagram) -> np.ndarray:
    """The commanded start pose of the routine (for the plant's initial state)."""
    q, _, _ = cell.trajectory.eval_nominal(0.0)
    return np.asarray(q)
