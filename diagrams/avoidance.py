"""The avoidance mode's part of the safety controller: the replanner between planner and source.

The routine loop and the trajectory source stay as in the other modes; the source's ``path``
input is fed by an :class:`~barrierless.systems.avoidance_replanner.AvoidanceReplanner`
instead of the routine planner, and the replanner's ``stop_request`` is one of the supervisor's
stop causes. Its obstacles are the seen operators (perception output) in a scratch copy of the
controller's own cell model (:class:`~barrierless.systems.avoidance_planning.ObstacleScene`);
the station's true operators are never read.
"""

from __future__ import annotations

import functools

import numpy as np
from pydrake.systems.framework import DiagramBuilder, LeafSystem, OutputPort

from barrierless.scenario import Scenario
from barrierless.systems.avoidance_planning import ObstacleScene
from barrierless.systems.avoidance_replanner import AvoidanceReplanner
from barrierless.systems.nominal_path import NominalPath, plan_nominal_path


def add_avoidance_replanner(
    builder: DiagramBuilder,
    scenario: Scenario,
    *,
    seen_states: OutputPort,
    num_slots: int,
    routine: NominalPath,
    q_waypoints: np.ndarray,
    gripper_closed: list[bool],
    velocity_limits: np.ndarray,
    p_WBase: np.ndarray,
    trajectory: LeafSystem,
) -> AvoidanceReplanner:
    """Adds the replanner, feeds it the seen states and the source's state, and connects its
    path to the source's ``path`` input. Exports ``avoidance.counts`` and
    ``avoidance.detour_points`` (the replay's detour polyline); returns the replanner
    (its ``stop_request`` goes to the supervisor)."""
    config = scenario.avoidance_mode
    plan_path = functools.partial(
        plan_nominal_path,
        dwell_s=scenario.routine.dwell,
        velocity_limits=velocity_limits,
        acceleration_limits=np.asarray(scenario.robot_limits.acceleration),
        stop_time_s=scenario.ssm.stop_time,
        stop_deceleration_limits=np.asarray(scenario.stops.deceleration),
        update_period_s=scenario.rates.control_period,
    )
    scene = ObstacleScene(
        directives_url=scenario.directives_file,
        num_slots=num_slots,
        radius=scenario.dynamic_mode.operator_radius + config.margin,
    )
    replanner = builder.AddNamedSystem(
        "avoidance_replanner",
        AvoidanceReplanner(
            scene=scene,
            routine=routine,
            q_waypoints=q_waypoints,
            gripper_closed=gripper_closed,
            plan_path=plan_path,
            velocity_limits=velocity_limits,
            p_WBase_xy=np.asarray(p_WBase)[:2],
            reach=scenario.ssm.robot_reach,
            horizon=config.horizon,
            budget_s=config.planning_budget,
            velocity_window=config.velocity_window,
            update_period=scenario.rates.control_period,
            seed=scenario.random_seed,
            keep_out=scene.table_footprint(),
            body_radius=scenario.dynamic_mode.operator_radius,
        ),
    )
    builder.Connect(seen_states, replanner.GetInputPort("seen_states"))
    for source_name, input_name in (
        ("path_time", "path_time"),
        ("path_speed", "path_speed"),
        ("position", "position_commanded"),
        ("path_switches", "path_switches"),
        ("rejected_paths", "rejected_paths"),
    ):
        builder.Connect(trajectory.GetOutputPort(source_name), replanner.GetInputPort(input_name))
    builder.Connect(replanner.GetOutputPort("path"), trajectory.GetInputPort("path"))
    builder.ExportOutput(replanner.GetOutputPort("counts"), "avoidance.counts")
    builder.ExportOutput(replanner.GetOutputPort("detour_points"), "avoidance.detour_points")
    return replanner
