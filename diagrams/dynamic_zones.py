"""The dynamic modes' part of the safety controller: seen operators vs the robot's links.

The safety controller keeps a kinematic model of the robot of its own (the scenario's
directives in a plant that is never simulated, posed from ``ur3.position_measured``) in a
SceneGraph of its own, adds one cylinder per seen-operator slot
(:class:`~barrierless.systems.seen_operators.SeenOperatorGeometry`) and measures the clearance
between them and the monitored links
(:class:`~barrierless.systems.link_clearance.LinkClearanceMonitor`). The station's true
operators are never read.
"""

from __future__ import annotations

import numpy as np
from pydrake.geometry import SceneGraph
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import DiagramBuilder, OutputPort
from pydrake.systems.primitives import MatrixGain, Multiplexer
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from barrierless.models import GRIPPER_MODEL_NAME, UR3_MODEL_NAME, add_package_paths
from barrierless.scenario import Scenario
from barrierless.systems.link_clearance import LinkClearanceMonitor, bounding_radius
from barrierless.systems.seen_operators import SeenOperatorGeometry


def _monitored_geometries(plant: MultibodyPlant, scenario: Scenario) -> list:
    config = scenario.dynamic_mode
    bodies = {}
    for model in (UR3_MODEL_NAME, GRIPPER_MODEL_NAME):
        for index in plant.GetBodyIndices(plant.GetModelInstanceByName(model)):
            body = plant.get_body(index)
            bodies[body.name()] = body
    names = list(bodies) if config.all_links else list(config.monitored_links)
    unknown = [name for name in names if name not in bodies]
    if unknown:
        raise ValueError(
            f"dynamic_mode.monitored_links={config.monitored_links!r}: no robot body named "
            f"{unknown} (bodies: {sorted(bodies)})"
        )
    ids = [g for name in names for g in plant.GetCollisionGeometriesForBody(bodies[name])]
    if not ids:
        raise ValueError(
            f"dynamic_mode.monitored_links={names!r}: these bodies have no collision geometry"
        )
    return ids


def add_link_clearance(
    builder: DiagramBuilder,
    scenario: Scenario,
    seen_states: OutputPort,
    num_slots: int,
    *,
    positions_exported: bool = False,
) -> OutputPort:
    """Adds the controller's robot model, the seen cylinders and the clearance monitor.

    Exports the inputs ``ur3.position_measured`` (unless ``positions_exported``: another part of
    the controller has, e.g. the robot self-filter) and ``ur3.velocity_estimated`` and the
    outputs ``ssm.link_clearance`` and ``ssm.link_zones`` (the replay's spheres); returns the
    clearance port (for the supervisor).
    """
    scene_graph = builder.AddNamedSystem("model_scene_graph", SceneGraph())
    plant = MultibodyPlant(0.0)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    parser = Parser(plant)
    add_package_paths(parser.package_map())
    parser.AddModels(url=scenario.directives_file)
    plant.Finalize()
    arm = plant.GetModelInstanceByName(UR3_MODEL_NAME)
    arm_indices = [
        plant.get_joint(j).position_start()
        for j in plant.GetJointIndices(arm)
        if plant.get_joint(j).num_positions() > 0
    ]
    # Arm positions into the plant's positions; the fingers stay open (0).
    to_plant = np.zeros((plant.num_positions(), len(arm_indices)))
    for k, index in enumerate(arm_indices):
        to_plant[index, k] = 1.0
    positions = builder.AddNamedSystem("model_positions", MatrixGain(to_plant))
    to_pose = builder.AddNamedSystem("model_pose", MultibodyPositionToGeometryPose(plant))
    builder.Connect(positions.get_output_port(), to_pose.get_input_port())
    builder.Connect(
        to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id())
    )
    seen = builder.AddNamedSystem(
        "seen_operator_geometry",
        SeenOperatorGeometry(
            scene_graph=scene_graph,
            num_slots=num_slots,
            radius=scenario.dynamic_mode.operator_radius,
        ),
    )
    builder.Connect(seen_states, seen.GetInputPort("seen_states"))
    builder.Connect(
        seen.GetOutputPort("geometry_pose"), scene_graph.get_source_pose_port(seen.source_id)
    )
    arm_state = builder.AddNamedSystem("model_arm_state", Multiplexer([6, 6]))
    if positions_exported:
        builder.ConnectInput("ur3.position_measured", arm_state.get_input_port(0))
    else:
        builder.ExportInput(arm_state.get_input_port(0), "ur3.position_measured")
    builder.ConnectInput("ur3.position_measured", positions.get_input_port())
    builder.ExportInput(arm_state.get_input_port(1), "ur3.velocity_estimated")
    ssm = scenario.ssm
    robot_ids = _monitored_geometries(plant, scenario)
    inspector = scene_graph.model_inspector()
    monitor = builder.AddNamedSystem(
        "link_clearance",
        LinkClearanceMonitor(
            plant=plant,
            arm_position_indices=arm_indices,
            cylinder_ids=seen.geometry_ids,
            robot_geometry_ids=robot_ids,
            robot_geometry_radii=[bounding_radius(inspector.GetShape(g)) for g in robot_ids],
            robot_geometry_names=[
                inspector.GetName(g).replace("::", "/").replace("/", "_") for g in robot_ids
            ],
            rule="iso" if scenario.mode == "dynamic_iso" else "fixed",
            stop_distance=scenario.dynamic_mode.stop_distance,
            ssm_inputs={
                "human_speed": ssm.human_speed,
                "reaction_time": ssm.reaction_time,
                "stop_time": ssm.stop_time,
                "intrusion_distance": ssm.intrusion_distance,
                "operator_position_uncertainty": ssm.operator_position_uncertainty,
                "robot_position_uncertainty": ssm.robot_position_uncertainty,
            },
            update_period=scenario.rates.control_period,
        ),
    )
    builder.Connect(scene_graph.get_query_output_port(), monitor.GetInputPort("query_object"))
    builder.Connect(seen_states, monitor.GetInputPort("seen_states"))
    builder.Connect(arm_state.get_output_port(), monitor.GetInputPort("arm_state"))
    builder.ExportOutput(monitor.GetOutputPort("clearance"), "ssm.link_clearance")
    builder.ExportOutput(monitor.GetOutputPort("link_zones"), "ssm.link_zones")
    return monitor.GetOutputPort("clearance")
