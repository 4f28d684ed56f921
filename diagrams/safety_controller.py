"""The safety controller: everything a real cell would run, as one Diagram.

It holds the perception chain (depth camera frames -> head detector -> robot self-filter -> one
head per person -> SORT tracker -> position estimator), or in a ground-truth scenario an input of the true operator states sampled at the
camera rate; the zone classifier; the mode supervisor; the routine planner and the
speed-scaled trajectory source. Its inputs are station outputs and its outputs station inputs
(see :mod:`barrierless.diagrams.station`), so the same controller runs against the simulated
station, a stand-in, or real hardware.

It knows the robot from its own model of the cell (the scenario's directives, loaded into a
plant of its own for inverse kinematics, joint limits and the base pose), never from the
station's plant.

Ports:

- inputs: ``camera_<name>.depth_image_16u`` per camera of a rendered-perception scenario; in a
  ground-truth or surrogate scenario ``perception.ground_truth`` instead (the cell feeds it the
  station's simulation-only ``operators.true_states``: a stand-in for perception, named as one;
  the surrogate turns it into what the rendered chain would report); ``ur3.position_measured``
  where the robot self-filter (one-camera rendered chain) or a dynamic mode's own robot model
  needs it (and ``ur3.velocity_estimated`` in the dynamic modes);
- outputs to the station: ``ur3.position_commanded``, ``ur3.velocity_commanded``,
  ``gripper.opening_commanded``;
- monitoring outputs (:data:`MONITOR_OUTPUTS`): ``ssm.seen_states``, ``ssm.zones``,
  ``ssm.distances``, ``ssm.closest``, ``ssm.speed_scale``, ``ssm.protective_stop``,
  ``ssm.stop_count``, ``trajectory.path_speed``, ``trajectory.path_time``,
  ``trajectory.path_switches``, ``trajectory.rejected_paths``, and with rendered
  perception ``perception.detections``, ``perception.tracks``, ``perception.estimates``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ZeroOrderHold

from barrierless.diagrams.avoidance import add_avoidance_replanner
from barrierless.diagrams.dynamic_zones import add_link_clearance
from barrierless.diagrams.fused_perception import (
    add_detection_stages,
    add_fused_perception,
    add_fused_perception_surrogate,
)
from barrierless.diagrams.routine import plan_routine_waypoints
from barrierless.diagrams.station import (
    POSITION_MEASURED,
    camera_port_name,
    scenario_cameras,
    station_cameras,
)
from barrierless.models import (
    ROBOT_BASE_BODY_NAME,
    UR3_MODEL_NAME,
    make_cell_plant,
    resolve_weights_path,
)
from barrierless.scenario import (
    Scenario,
    ScenarioError,
    camera_rate,
    scenario_ssm,
    scene_cameras,
    uses_world_tracker,  # the chain's choice; callers import it from here too
)
from barrierless.systems.camera import make_render_cameras, resolve_camera_pose
from barrierless.systems.nominal_path import plan_nominal_path
from barrierless.systems.one_camera_detector import one_camera_detector
from barrierless.systems.operators import STATE_SIZE
from barrierless.systems.perception_surrogate import PerceptionSurrogate, SurrogateStatistics
from barrierless.systems.pinhole import camera_intrinsics
from barrierless.systems.position_estimator import PositionEstimator
from barrierless.systems.routine_planner import RoutinePlanner
from barrierless.systems.supervisor import ModeSupervisor
from barrierless.systems.tracker import SortTracker
from barrierless.systems.trajectory_source import SpeedScaledTrajectorySource
from barrierless.systems.zones import ZoneClassifier

SAFETY_CONTROLLER_NAME = "safety_controller"
GROUND_TRUTH_INPUT = "perception.ground_truth"
MONITOR_OUTPUTS = (
    "ssm.seen_states",
    "ssm.zones",
    "ssm.distances",
    "ssm.closest",
    "ssm.speed_scale",
    "ssm.protective_stop",
    "ssm.stop_count",
    "ssm.restart_count",
    "ssm.chatter_count",
    "trajectory.path_speed",
    "trajectory.path_time",
    "trajectory.path_switches",
    "trajectory.rejected_paths",
)
PERCEPTION_OUTPUTS = ("perception.detections", "perception.tracks", "perception.estimates")


@dataclasses.dataclass(frozen=True)
class RobotModel:
    """What the safety controller knows of the robot, from its own model of the cell.

    Attributes:
        p_WBase: the robot base position in the world, m.
        arm_velocity_limits: the UR3 joint velocity limits, rad/s.
        q_waypoints: the routine's joint waypoints (K, 6), rad.
        gripper_closed: the gripper state held after each waypoint.
        camera_poses: per camera name, (K, X_WC): intrinsic matrix and the depth frame's pose.
    """

    p_WBase: np.ndarray
    arm_velocity_limits: np.ndarray
    q_waypoints: np.ndarray
    gripper_closed: list[bool]
    camera_poses: dict


def _velocity_limits(plant: MultibodyPlant, instance) -> np.ndarray:
    starts = [
        plant.get_joint(j).velocity_start()
        for j in plant.GetJointIndices(instance)
        if plant.get_joint(j).num_velocities() > 0
    ]
    return np.asarray(plant.GetVelocityUpperLimits()[starts])


def _routine_text(routine) -> str:
    """The routine's poses, as an error message names them."""
    return (
        f"pick_xyz={list(routine.pick_xyz)}, place_xyz={list(routine.place_xyz)}, "
        f"approach_height={routine.approach_height}"
    )


def robot_model(scenario: Scenario) -> RobotModel:
    """Loads the scenario's cell into a plant of the controller's own and reads the robot off it.

    Plans the routine's joint waypoints by inverse kinematics unless the scenario gives them.
    """
    diagram, plant, scene_graph = make_cell_plant(directives_url=scenario.directives_file)
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    arm = plant.GetModelInstanceByName(UR3_MODEL_NAME)
    p_WBase = plant.EvalBodyPoseInWorld(
        plant_context, plant.GetBodyByName(ROBOT_BASE_BODY_NAME, arm)
    ).translation()
    routine = scenario.routine
    if routine.joint_waypoints:
        q_waypoints = np.asarray(routine.joint_waypoints, dtype=float)
        gripper_closed = list(routine.joint_gripper_closed) or [False] * len(q_waypoints)
    else:
        try:
            plan = plan_routine_waypoints(
                plant,
                plant_context,
                pick_xyz=routine.pick_xyz,
                place_xyz=routine.place_xyz,
                approach_height=routine.approach_height,
                home_q=routine.home_q,
            )
        except ValueError as e:  # a pose the arm cannot reach: the scenario's routine says so
            raise ScenarioError(
                "scenario", "routine", _routine_text(routine), " ".join(str(e).split())[:300]
            ) from None
        q_waypoints, gripper_closed = plan.q_waypoints, plan.gripper_closed
    camera_poses = {}
    for camera in scenario_cameras(scenario):
        _, depth_camera = make_render_cameras(camera)
        _, _, X_WB = resolve_camera_pose(camera, scene_graph, plant)
        K = np.asarray(camera_intrinsics(camera).intrinsic_matrix(), dtype=float)
        camera_poses[camera.name] = (K, X_WB @ depth_camera.core().sensor_pose_in_camera_body())
    return RobotModel(
        p_WBase=np.asarray(p_WBase),
        arm_velocity_limits=_velocity_limits(plant, arm),
        q_waypoints=q_waypoints,
        gripper_closed=list(gripper_closed),
        camera_poses=camera_poses,
    )


def _add_rendered_perception(
    builder: DiagramBuilder, scenario: Scenario, model: RobotModel, exported: set[str]
):
    """Depth frames -> head detector -> SORT tracker -> position estimator, world coordinates
    (one camera); or, with several cameras, the fused chain of :func:`add_fused_perception`.

    The tracker and the estimator update ``perception_config.processing_latency`` after each
    capture, standing in for the chain's compute time. The names of the controller inputs it
    exports beside the cameras' are added to ``exported``. Returns the seen-states output port.
    """
    if uses_world_tracker(scenario):
        return add_fused_perception(builder, scenario, model, exported)
    config = scenario.perception_config
    (camera,) = station_cameras(scenario)
    K, X_WC = model.camera_poses[camera.name]
    # With low-score continuation the detector runs down to tracker.continue_score and the
    # tracker tells the full detections (score_threshold and above) from the others.
    head_detector, start_score = one_camera_detector(config, K=K, X_WC=X_WC)
    detector = builder.AddNamedSystem("head_detector", head_detector)
    depth_input = camera_port_name(camera.name)
    builder.ExportInput(detector.GetInputPort("depth_image_16u"), depth_input)
    detections = add_detection_stages(
        builder,
        scenario,
        K=K,
        X_WC=X_WC,
        detections=detector.GetOutputPort("detections"),
        depth_input=depth_input,
        exported=exported,
        start_score=start_score,
    )
    period = 1.0 / camera.fps
    offset = camera.capture_offset + config.processing_latency
    tracker = builder.AddNamedSystem(
        "tracker",
        SortTracker(config=config.tracker, period=period, offset=offset, start_score=start_score),
    )
    estimator = builder.AddNamedSystem(
        "position_estimator",
        PositionEstimator(
            K=K,
            X_RC=X_WC,
            head_radius=config.head_radius,
            max_operators=config.max_operators,
            period=period,
            offset=offset,
            head_shape_hits=config.tracker.head_shape_hits,
        ),
    )
    builder.ConnectInput(depth_input, estimator.GetInputPort("depth_image_16u"))
    builder.Connect(detections, tracker.GetInputPort("detections"))
    builder.Connect(tracker.GetOutputPort("tracks"), estimator.GetInputPort("tracks"))
    builder.ExportOutput(detections, "perception.detections")
    builder.ExportOutput(tracker.GetOutputPort("tracks"), "perception.tracks")
    builder.ExportOutput(estimator.GetOutputPort("estimates"), "perception.estimates")
    return estimator.GetOutputPort("operator_states"), config.max_operators


def _add_perception_surrogate(
    builder: DiagramBuilder, scenario: Scenario, model: RobotModel, num_operators: int
):
    """The rendered chain's stand-in: true states sampled at each capture -> PerceptionSurrogate;
    for the fused chain (several cameras, or ``fusion: world``) its own stand-in
    (:func:`add_fused_perception_surrogate`).

    Returns the seen-states output port and its slot count.
    """
    config = scenario.perception_config
    if uses_world_tracker(scenario):
        true_states, seen, slots = add_fused_perception_surrogate(
            builder, scenario, model, num_operators
        )
        builder.ExportInput(true_states, GROUND_TRUTH_INPUT)
        return seen, slots
    camera = scenario_cameras(scenario)[0]
    K, X_WC = model.camera_poses[camera.name]
    intrinsics = camera_intrinsics(camera)
    period = 1.0 / camera.fps
    at_capture = builder.AddNamedSystem(
        "truth_at_capture",
        ZeroOrderHold(period, STATE_SIZE * num_operators, camera.capture_offset),
    )
    surrogate = builder.AddNamedSystem(
        "perception_surrogate",
        PerceptionSurrogate(
            statistics=SurrogateStatistics.load(resolve_weights_path(config.surrogate)),
            num_operators=num_operators,
            max_operators=config.max_operators,
            K=K,
            X_WC=X_WC,
            width=intrinsics.width(),
            height=intrinsics.height(),
            border_px=scene_cameras(scenario)[0].depth_noise.border_px,
            head_radius=config.head_radius,
            min_hits=config.tracker.min_hits,
            max_age=config.tracker.max_age,
            period=period,
            offset=camera.capture_offset + config.processing_latency,
            seed=scenario.random_seed,
        ),
    )
    builder.ExportInput(at_capture.get_input_port(), GROUND_TRUTH_INPUT)
    builder.Connect(at_capture.get_output_port(), surrogate.GetInputPort("true_states"))
    return surrogate.GetOutputPort("operator_states"), config.max_operators


def make_safety_controller(
    scenario: Scenario,
    *,
    num_operators: int | None = None,
    model: RobotModel | None = None,
) -> Diagram:
    """Builds the safety controller Diagram of a scenario (ports: see the module docstring).

    Args:
        scenario: the (validated) scenario.
        num_operators: with ground-truth perception, the operator slots of the station's
            ``operators.true_states``; default the scenario's operator count.
        model: the robot as :func:`robot_model` reads it (computed when not given).

    Returns:
        The Diagram, named :data:`SAFETY_CONTROLLER_NAME`.
    """
    model = robot_model(scenario) if model is None else model
    ssm = scenario_ssm(scenario)
    rates = scenario.rates
    builder = DiagramBuilder()

    exported: set[str] = set()
    if scenario.perception == "rendered":
        seen_states, num_slots = _add_rendered_perception(builder, scenario, model, exported)
    elif scenario.perception == "surrogate":
        num_operators = len(scenario.operators) if num_operators is None else int(num_operators)
        seen_states, num_slots = _add_perception_surrogate(builder, scenario, model, num_operators)
    else:
        # Ground truth, sampled at the camera rate.
        num_slots = len(scenario.operators) if num_operators is None else int(num_operators)
        sampler = builder.AddNamedSystem(
            "operator_sampler",
            ZeroOrderHold(1.0 / camera_rate(scenario)[0], STATE_SIZE * num_slots),
        )
        builder.ExportInput(sampler.get_input_port(), GROUND_TRUTH_INPUT)
        seen_states = sampler.get_output_port()

    classifier = builder.AddNamedSystem(
        "zone_classifier",
        ZoneClassifier(
            num_slots=num_slots, p_WBase_xy=model.p_WBase[:2], S_a=ssm.S_a_m, S_b=ssm.S_b_m
        ),
    )
    static = scenario.mode == "static"
    avoidance = scenario.mode == "avoidance"
    # Static: red stops. Dynamic modes: red slows, a negative link clearance stops. Avoidance:
    # red slows, the replanner's request (a conflict ahead, no detour) stops.
    table = scenario.static_mode if static else scenario.dynamic_mode
    table = scenario.avoidance_mode if avoidance else table
    supervisor = builder.AddNamedSystem(
        "mode_supervisor",
        ModeSupervisor(
            update_period=rates.control_period,
            green_scale=table.green,
            yellow_scale=table.yellow,
            red_scale=0.0 if static else table.red,
            stop_in_red=static,
            use_clearance=not (static or avoidance),
            use_stop_request=avoidance,
            restart_delay=scenario.stops.restart_delay,
            chatter_window=scenario.stops.chatter_window,
        ),
    )
    if not (static or avoidance):
        clearance = add_link_clearance(
            builder,
            scenario,
            seen_states,
            num_slots,
            positions_exported=POSITION_MEASURED in exported,
        )
        builder.Connect(clearance, supervisor.GetInputPort("clearance"))
    path = plan_nominal_path(
        q_waypoints=model.q_waypoints,
        gripper_closed=model.gripper_closed,
        dwell_s=scenario.routine.dwell,
        velocity_limits=model.arm_velocity_limits,
        acceleration_limits=np.asarray(scenario.robot_limits.acceleration),
        stop_time_s=scenario.ssm.stop_time,
        stop_deceleration_limits=np.asarray(scenario.stops.deceleration),
        update_period_s=rates.control_period,
    )
    planner = builder.AddNamedSystem("routine_planner", RoutinePlanner(path=path))
    trajectory = builder.AddNamedSystem(
        "trajectory",
        SpeedScaledTrajectorySource(
            default_path=path,
            update_period_s=rates.control_period,
            initial_speed_scale=table.green,
        ),
    )
    if avoidance:
        # The replanner feeds the source; the routine planner keeps the routine (for set_trial).
        replanner = add_avoidance_replanner(
            builder,
            scenario,
            seen_states=seen_states,
            num_slots=num_slots,
            routine=path,
            q_waypoints=model.q_waypoints,
            gripper_closed=model.gripper_closed,
            velocity_limits=model.arm_velocity_limits,
            p_WBase=model.p_WBase,
            trajectory=trajectory,
        )
        builder.Connect(
            replanner.GetOutputPort("stop_request"), supervisor.GetInputPort("stop_request")
        )
    else:
        builder.Connect(planner.GetOutputPort("path"), trajectory.GetInputPort("path"))
    builder.Connect(seen_states, classifier.GetInputPort("operator_states"))
    builder.Connect(classifier.GetOutputPort("closest"), supervisor.GetInputPort("closest"))
    builder.Connect(supervisor.GetOutputPort("speed_scale"), trajectory.GetInputPort("speed_scale"))

    builder.ExportOutput(trajectory.GetOutputPort("position"), "ur3.position_commanded")
    builder.ExportOutput(trajectory.GetOutputPort("velocity"), "ur3.velocity_commanded")
    builder.ExportOutput(trajectory.GetOutputPort("gripper_opening"), "gripper.opening_commanded")
    for name, port in (
        ("ssm.seen_states", seen_states),
        ("ssm.zones", classifier.GetOutputPort("zones")),
        ("ssm.distances", classifier.GetOutputPort("distances")),
        ("ssm.closest", classifier.GetOutputPort("closest")),
        ("ssm.speed_scale", supervisor.GetOutputPort("speed_scale")),
        ("ssm.protective_stop", supervisor.GetOutputPort("protective_stop")),
        ("ssm.stop_count", supervisor.GetOutputPort("stop_count")),
        ("ssm.restart_count", supervisor.GetOutputPort("restart_count")),
        ("ssm.chatter_count", supervisor.GetOutputPort("chatter_count")),
        ("trajectory.path_speed", trajectory.GetOutputPort("path_speed")),
        ("trajectory.path_time", trajectory.GetOutputPort("path_time")),
        ("trajectory.path_switches", trajectory.GetOutputPort("path_switches")),
        ("trajectory.rejected_paths", trajectory.GetOutputPort("rejected_paths")),
    ):
        builder.ExportOutput(port, name)
    controller = builder.Build()
    controller.set_name(SAFETY_CONTROLLER_NAME)
    return controller
