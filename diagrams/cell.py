"""The cell: station + safety controller + judge + loggers, connected by port name in one loop.

The station (:mod:`barrierless.diagrams.station`) stands for the hardware, the safety controller
(:mod:`barrierless.diagrams.safety_controller`) for everything a real cell would run; the judge
(SeparationMonitor) and the loggers see the simulation's truth. :meth:`CellDiagram.set_trial`
resets one built cell for the next trial (operators, seed), so trials need no rebuild.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, OutputPort
from pydrake.systems.primitives import LogVectorOutput, Multiplexer, VectorLogSink

from barrierless.diagrams.safety_controller import (
    GROUND_TRUTH_INPUT,
    RobotModel,
    make_safety_controller,
    robot_model,
    uses_world_tracker,
)
from barrierless.diagrams.station import (
    PLANT_POSITIONS,
    camera_port_name,
    finger_positions_from_opening,
    is_simulation_only,
    label_port_name,
    make_station,
    operator_paths,
    operator_shapes,
    robot_collision_geometries,
    station_cameras,
    station_parts,
)
from barrierless.models import GRIPPER_MODEL_NAME, UR3_MODEL_NAME
from barrierless.scenario import Operator, Scenario, scenario_ssm
from barrierless.scenario_checks import validate_operators
from barrierless.ssm import SsmResult
from barrierless.systems.camera import DepthErrors
from barrierless.systems.low_poly import low_poly_shape
from barrierless.systems.nominal_path import NominalPath
from barrierless.systems.operators import OperatorMotion, PerceptionBodies
from barrierless.systems.routine_planner import RoutinePlanner
from barrierless.systems.separation import SeparationMonitor
from barrierless.systems.supervisor import ModeSupervisor
from barrierless.systems.trajectory_source import SpeedScaledTrajectorySource
from barrierless.systems.visualization import (
    AvoidanceMeshcatVisualizer,
    DynamicZoneMeshcatVisualizer,
    ZoneMeshcatVisualizer,
)
from barrierless.systems.zones import ZoneClassifier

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
    "plant_positions",  # every plant joint position (plant order): what poses the robot
)
# The separation monitor may use SceneGraph's broad phase (CellDiagram.open_judge_broad_phase)
# if every operator is farther than this from the robot after Initialize. The kinematic arm's
# plant steps once, at t = 0, with the arm where the trajectory source's first update puts it:
# at most one control period at the joint speed limits from where it is now. A point moves at
# most dt sum_j v_j r_j, r_j its distance from joint j's axis, which passes through the robot:
# r_j <= twice the robot's reach from its base. For the UR3: 0.008 s x 28.3 rad/s (the limits'
# sum) x 2 x 0.79 m = 0.36 m, plus the fingers' millimetres (tests/test_separation.py
# recomputes it from the cell).
JUDGE_CLEARANCE_M = 0.5


@dataclasses.dataclass
class PerceptionChain:
    """The rendered perception chain of a cell, as ports of the cell's builder and handles.

    Attributes:
        K: the camera's 3x3 intrinsic matrix.
        X_WC: the camera's depth frame in the world.
        depth_image: the station's noisy depth output (uint16 mm).
        label_image: the station's simulation-only label image (which operator is where).
        detections: the safety controller's head detections.
        estimates: the safety controller's position estimates.
        detector, tracker, estimator: the systems inside the safety controller.
    """

    K: np.ndarray
    X_WC: object
    depth_image: OutputPort
    label_image: OutputPort
    detections: OutputPort
    estimates: OutputPort
    detector: object
    tracker: object
    estimator: object


@dataclasses.dataclass
class CellDiagram:
    """The built cell and handles to its parts.

    Attributes:
        diagram: the cell Diagram.
        station: the station Diagram inside it.
        controller: the safety controller Diagram inside it.
        scenario: the scenario it was built from.
        robot: what the safety controller knows of the robot.
        plant: the station's MultibodyPlant (UR3, gripper, table, floor).
        scene_graph: the station's SceneGraph.
        operators: the station's OperatorMotion system.
        classifier: the ZoneClassifier.
        supervisor: the ModeSupervisor.
        planner: the RoutinePlanner feeding the trajectory source its path.
        trajectory: the SpeedScaledTrajectorySource.
        monitor: the SeparationMonitor (the judge), or None in a cell judged after its runs
            (``build_cell(separation_monitor=False)``).
        loggers: name -> VectorLogSink, for the LOGGED_SIGNALS it was built to log.
        perception: the rendered perception chain, or None with ground-truth perception.
        ssm: the zone boundaries in force.
        p_WBase: the robot base position in the world frame.
        arm_velocity_limits: the UR3 joint velocity limits read from the model, rad/s.
    """

    diagram: Diagram
    station: Diagram
    controller: Diagram
    scenario: Scenario
    robot: RobotModel
    plant: object
    scene_graph: object
    operators: OperatorMotion
    classifier: ZoneClassifier
    supervisor: ModeSupervisor
    planner: RoutinePlanner
    trajectory: SpeedScaledTrajectorySource
    monitor: SeparationMonitor | None
    loggers: dict[str, VectorLogSink]
    perception: PerceptionChain | None
    ssm: SsmResult
    p_WBase: np.ndarray
    arm_velocity_limits: np.ndarray

    def set_trial(
        self,
        context: Context,
        *,
        operators: Sequence[Operator] | None = None,
        seed: int | None = None,
        path: NominalPath | None = None,
    ) -> None:
        """Resets ``context`` (a Context of :attr:`diagram`) to the start of a new trial.

        Every state and parameter goes back to its default, then the trial's operators and
        seed are set, the arm is put at the routine's start pose and the logs are cleared. Call
        ``Simulator.Initialize()`` afterwards.

        Args:
            context: the cell's root Context (e.g. ``simulator.get_mutable_context()``).
            operators: who walks in this trial (scenario Operator entries, validated as a
                scenario's); None keeps the scenario's. At most the cell's operator slots.
            seed: the seed of the depth noise (rendered perception) or of the perception
                surrogate; None keeps the scenario's ``random_seed``.
            path: the robot's routine for this trial (see ``plan_nominal_path``); None keeps
                the planned routine. The arm starts at its first point. In avoidance mode the
                replanner takes it too (its waypoints are read off the path and the rest of
                the routine from each planned anew, with the scenario's dwell and limits).

        Raises:
            ValueError: an operator entry is invalid, or there are more operators than slots.
        """
        self.diagram.SetDefaultContext(context)
        context.SetTime(0.0)
        if operators is not None:
            trial = dataclasses.replace(self.scenario, operators=list(operators))
            validate_operators(trial)
            self.operators.set_operators(
                context,
                shapes=operator_shapes(trial),
                paths=operator_paths(trial.operators),
                perception_shape=low_poly_shape if self.perception is not None else None,
            )
        if seed is not None:
            seeded = list(station_parts(self.station, self.scenario).camera_models.values())
            if self.scenario.perception == "surrogate":
                seeded.append(self.controller.GetSubsystemByName("perception_surrogate"))
            for system in seeded:
                system.set_seed(system.GetMyMutableContextFromRoot(context), int(seed))
        planner_context = self.planner.GetMyMutableContextFromRoot(context)
        if path is not None:
            self.planner.set_path(planner_context, path)
            if self.controller.HasSubsystemNamed("avoidance_replanner"):
                # In avoidance mode the replanner feeds the source: detours rejoin this path.
                replanner = self.controller.GetSubsystemByName("avoidance_replanner")
                replanner.set_routine(replanner.GetMyMutableContextFromRoot(context), path)
        path = self.planner.get_path(planner_context)
        plant_context = self.plant.GetMyMutableContextFromRoot(context)
        self.plant.SetPositions(
            plant_context, self.plant.GetModelInstanceByName(UR3_MODEL_NAME), path.start
        )
        opening = path.gripper_opening(0.0)
        self.plant.SetPositions(
            plant_context,
            self.plant.GetModelInstanceByName(GRIPPER_MODEL_NAME),
            finger_positions_from_opening(float(opening)),
        )
        for logger in self.loggers.values():
            logger.FindMutableLog(context).Clear()

    def open_judge_broad_phase(self, context: Context) -> bool:
        """Lets the separation monitor search with SceneGraph's broad phase in this trial.

        Call it after ``Simulator.Initialize()``. The monitor's results are the same
        (:meth:`SeparationMonitor.open_scene_broad_phase`), at one C++ call a control step
        instead of its Python broad phase. It needs the operator-robot pairs unfiltered in the
        Context, which only a plant that computes no contact can bear: so only with the
        kinematic arm (its plant steps once, at t = 0, and not again within a trial) and only
        if every operator is farther than :data:`JUDGE_CLEARANCE_M` from the robot now, so that
        the plant's one step sees no contact. :meth:`set_trial` undoes it.

        Returns:
            Whether the monitor now uses SceneGraph's broad phase.
        """
        if self.scenario.station.arm != "kinematic" or self.monitor is None:
            return False
        return self.monitor.open_scene_broad_phase(
            context, self.scene_graph, clearance=JUDGE_CLEARANCE_M
        )


def connect_station_and_controller(
    builder: DiagramBuilder, station: Diagram, controller: Diagram
) -> None:
    """Controller outputs -> station inputs and station outputs -> controller inputs, by name.

    The one exception is the ground-truth stand-in for perception, which reads the station's
    simulation-only ``operators.true_states``; no other simulation-only output may feed the
    safety controller.
    """
    station_outputs = {
        station.get_output_port(i).get_name(): station.get_output_port(i)
        for i in range(station.num_output_ports())
    }
    for i in range(station.num_input_ports()):
        name = station.get_input_port(i).get_name()
        builder.Connect(controller.GetOutputPort(name), station.get_input_port(i))
    for i in range(controller.num_input_ports()):
        port = controller.get_input_port(i)
        name = port.get_name()
        if name == GROUND_TRUTH_INPUT:
            builder.Connect(station_outputs["operators.true_states"], port)
        elif name in station_outputs and not is_simulation_only(name):
            builder.Connect(station_outputs[name], port)
        else:
            raise ValueError(f"safety controller input {name!r} has no station output to read")


def _add_judge(builder: DiagramBuilder, station: Diagram, scenario: Scenario, num_slots: int):
    """The SeparationMonitor: true separation between operator and robot geometry."""
    parts = station_parts(station, scenario)
    plant = parts.plant
    robot_geometry_ids = robot_collision_geometries(plant)
    monitor = builder.AddNamedSystem(
        "separation_monitor",
        SeparationMonitor(
            operator_geometry_ids=[
                parts.operators.operator_geometry_ids(i) for i in range(num_slots)
            ],
            robot_geometry_ids=robot_geometry_ids,
            update_period=scenario.rates.control_period,
        ),
    )
    builder.Connect(station.GetOutputPort("query_object"), monitor.GetInputPort("query_object"))
    return monitor


def _signals(builder: DiagramBuilder, station: Diagram, controller: Diagram, monitor) -> dict:
    """The cell's signals by name: what the loggers record and the cell exports (no
    ``separation`` without a monitor)."""
    arm_state = builder.AddNamedSystem("ur3_state_measured", Multiplexer([6, 6]))
    builder.Connect(station.GetOutputPort("ur3.position_measured"), arm_state.get_input_port(0))
    builder.Connect(station.GetOutputPort("ur3.velocity_estimated"), arm_state.get_input_port(1))
    return {
        "operator_states": station.GetOutputPort("operators.true_states"),
        "seen_states": controller.GetOutputPort("ssm.seen_states"),
        "zones": controller.GetOutputPort("ssm.zones"),
        "distances": controller.GetOutputPort("ssm.distances"),
        "closest": controller.GetOutputPort("ssm.closest"),
        "speed_scale": controller.GetOutputPort("ssm.speed_scale"),
        "protective_stop": controller.GetOutputPort("ssm.protective_stop"),
        "path_speed": controller.GetOutputPort("trajectory.path_speed"),
        "arm_state": arm_state.get_output_port(),
        "arm_position_commanded": controller.GetOutputPort("ur3.position_commanded"),
        "plant_positions": station.GetOutputPort(PLANT_POSITIONS),
    } | ({"separation": monitor.GetOutputPort("separation")} if monitor is not None else {})


def _export(builder: DiagramBuilder, station: Diagram, controller: Diagram, signals: dict):
    """The cell's exported outputs (see :func:`build_cell`)."""
    exported = {
        "ur3.position_commanded": controller.GetOutputPort("ur3.position_commanded"),
        "ur3.velocity_commanded": controller.GetOutputPort("ur3.velocity_commanded"),
        "ur3.state_measured": signals["arm_state"],
        "ur3.position_measured": station.GetOutputPort("ur3.position_measured"),
        "ur3.velocity_estimated": station.GetOutputPort("ur3.velocity_estimated"),
        "gripper.opening_commanded": controller.GetOutputPort("gripper.opening_commanded"),
        "operators.states": signals["operator_states"],
        "ssm.zones": signals["zones"],
        "ssm.closest": signals["closest"],
        "ssm.speed_scale": signals["speed_scale"],
        "ssm.protective_stop": signals["protective_stop"],
        "separation": signals.get("separation"),
        "query_object": station.GetOutputPort("query_object"),
    }
    for name, port in exported.items():
        if port is not None:  # no separation without a monitor
            builder.ExportOutput(port, name)


def _add_zone_visualizer(
    builder, meshcat, scenario: Scenario, robot: RobotModel, signals, controller
):
    """Draws the true and the seen operators in Meshcat, coloured by zone, with the rings; in
    the dynamic modes the links' stop zones, in the avoidance mode obstacles and detours."""
    ssm = scenario_ssm(scenario)
    visualizer = builder.AddNamedSystem(
        "zone_visualizer",
        ZoneMeshcatVisualizer(
            meshcat=meshcat,
            shapes=operator_shapes(scenario),
            num_slots=signals["zones"].size(),
            p_WBase_xy=robot.p_WBase[:2],
            boundaries=(ssm.S_a_m, ssm.S_b_m),
            publish_period=scenario.rates.visualization_period,
        ),
    )
    for signal, port in (
        ("operator_states", "true_states"),
        ("seen_states", "seen_states"),
        ("zones", "zones"),
    ):
        builder.Connect(signals[signal], visualizer.GetInputPort(port))
    period = scenario.rates.visualization_period
    if controller.HasOutputPort("ssm.link_zones"):  # dynamic, dynamic_iso
        names = controller.GetSubsystemByName("link_clearance").geometry_names()
        zones = builder.AddNamedSystem(
            "dynamic_zone_visualizer",
            DynamicZoneMeshcatVisualizer(meshcat=meshcat, names=names, publish_period=period),
        )
        builder.Connect(controller.GetOutputPort("ssm.link_zones"), zones.get_input_port())
    if controller.HasOutputPort("avoidance.detour_points"):  # avoidance
        avoidance = builder.AddNamedSystem(
            "avoidance_visualizer",
            AvoidanceMeshcatVisualizer(
                meshcat=meshcat,
                num_slots=signals["zones"].size(),
                obstacle_radius=scenario.dynamic_mode.operator_radius
                + scenario.avoidance_mode.margin,
                publish_period=period,
            ),
        )
        builder.Connect(signals["seen_states"], avoidance.GetInputPort("seen_states"))
        builder.Connect(
            controller.GetOutputPort("avoidance.detour_points"),
            avoidance.GetInputPort("detour_points"),
        )


def _perception_chain(station, controller, scenario: Scenario, robot: RobotModel):
    cameras = station_cameras(scenario)
    if not cameras or uses_world_tracker(scenario):
        # The fused chain has no per-image tracker or estimator (`evaluate zones` is one-camera).
        return None
    name = cameras[0].name
    K, X_WC = robot.camera_poses[name]
    return PerceptionChain(
        K=K,
        X_WC=X_WC,
        depth_image=station.GetOutputPort(camera_port_name(name)),
        label_image=station.GetOutputPort(label_port_name(name)),
        detections=controller.GetOutputPort("perception.detections"),
        estimates=controller.GetOutputPort("perception.estimates"),
        detector=controller.GetSubsystemByName("head_detector"),
        tracker=controller.GetSubsystemByName("tracker"),
        estimator=controller.GetSubsystemByName("position_estimator"),
    )


def build_cell(
    scenario: Scenario,
    *,
    meshcat: Meshcat | None = None,
    max_operators: int | None = None,
    prebuild_callback: Callable[[DiagramBuilder, CellDiagram], None] | None = None,
    operator_bodies: PerceptionBodies | None = None,
    depth_errors: DepthErrors | None = None,
    logged_signals: Sequence[str] | None = None,
    separation_monitor: bool = True,
) -> CellDiagram:
    """Builds the cell Diagram of a scenario: station, safety controller, judge, loggers.

    Exported ports: ``ur3.position_commanded``, ``ur3.velocity_commanded``,
    ``ur3.state_measured``, ``ur3.position_measured``, ``ur3.velocity_estimated``,
    ``gripper.opening_commanded``, ``operators.states``, ``ssm.zones``, ``ssm.closest``,
    ``ssm.speed_scale``, ``ssm.protective_stop``, ``separation``, ``query_object``.

    Args:
        scenario: the (validated) scenario.
        meshcat: when given, the robot and the SSM layer are drawn there.
        max_operators: operator slots, the most operators a trial may have (default: the
            scenario's count).
        prebuild_callback: called with the builder and the (not yet built) CellDiagram handles
            just before the Diagram is built; add or connect systems there.
        operator_bodies: what the cameras see of the operators (see :func:`make_station`);
            None: the cylinder and sphere.
        depth_errors: the cameras' depth error model in place of the scenario's (see
            :func:`make_station`).
        logged_signals: which of :data:`LOGGED_SIGNALS` get a logger (default: all the cell
            has). A verification cell logs only what its judgement reads: an output nobody
            logs or reads is not computed, and a logger costs its samples (about 4 % of a
            default-cell trial's instructions for the seven the judge does not read).
        separation_monitor: False leaves the SeparationMonitor out (and with it the
            ``separation`` signal and export): for a cell whose trials are judged after the
            run from ``plant_positions`` (``diagrams.trial_judge``).

    Returns:
        The built cell.

    Raises:
        ValueError: a name in ``logged_signals`` that is not in :data:`LOGGED_SIGNALS`.
    """
    signals_here = [n for n in LOGGED_SIGNALS if separation_monitor or n != "separation"]
    if logged_signals is None:
        logged_signals = signals_here
    unknown = [name for name in logged_signals if name not in signals_here]
    if unknown or not logged_signals:
        raise ValueError(
            f"logged_signals={list(logged_signals)!r}: {unknown or 'none'} (choose from "
            f"{', '.join(signals_here)})"
        )
    num_slots = len(scenario.operators) if max_operators is None else int(max_operators)
    robot = robot_model(scenario)
    builder = DiagramBuilder()
    station = builder.AddSystem(
        make_station(
            scenario,
            meshcat=meshcat,
            max_operators=num_slots,
            operator_bodies=operator_bodies,
            depth_errors=depth_errors,
        )
    )
    controller = builder.AddSystem(
        make_safety_controller(scenario, num_operators=num_slots, model=robot)
    )
    connect_station_and_controller(builder, station, controller)
    monitor = _add_judge(builder, station, scenario, num_slots) if separation_monitor else None
    signals = _signals(builder, station, controller, monitor)
    _export(builder, station, controller, signals)
    loggers = {}
    for name in (name for name in signals_here if name in logged_signals):
        loggers[name] = LogVectorOutput(signals[name], builder, scenario.rates.log_period)
        loggers[name].set_name(f"log_{name}")
    if meshcat is not None:
        _add_zone_visualizer(builder, meshcat, scenario, robot, signals, controller)
    parts = station_parts(station, scenario)
    cell = CellDiagram(
        diagram=None,  # type: ignore[arg-type]  (set below, after the callback)
        station=station,
        controller=controller,
        scenario=scenario,
        robot=robot,
        plant=parts.plant,
        scene_graph=parts.scene_graph,
        operators=parts.operators,
        classifier=controller.GetSubsystemByName("zone_classifier"),
        supervisor=controller.GetSubsystemByName("mode_supervisor"),
        planner=controller.GetSubsystemByName("routine_planner"),
        trajectory=controller.GetSubsystemByName("trajectory"),
        monitor=monitor,
        loggers=loggers,
        perception=_perception_chain(station, controller, scenario, robot),
        ssm=scenario_ssm(scenario),
        p_WBase=np.asarray(robot.p_WBase),
        arm_velocity_limits=np.asarray(robot.arm_velocity_limits),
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
