"""Dynamic modes: seen operators as geometry, link clearance, restart rules, whole runs."""

import numpy as np
import pytest
from pydrake.geometry import ProximityProperties, SceneGraph, Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import RevoluteJoint, SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from barrierless.diagrams.simulate import simulate
from barrierless.scenario_loading import load_scenario
from barrierless.systems.link_clearance import LinkClearanceMonitor, protective_distance
from barrierless.systems.seen_operators import SeenOperatorGeometry
from barrierless.systems.supervisor import ModeSupervisor
from barrierless.zone_names import Zone

SSM = {
    "human_speed": 1.6,
    "reaction_time": 0.0283,
    "stop_time": 0.4,
    "intrusion_distance": 0.0,
    "operator_position_uncertainty": 0.0,
    "robot_position_uncertainty": 0.0,
}


def _hand_scene(sphere_xyz, sphere_radius, cylinder_radius, rule="fixed", turning_axis=None):
    """A plant with one sphere body, one seen-operator slot, and the clearance monitor. The
    body is welded at ``sphere_xyz``, or with ``turning_axis`` it turns on a revolute joint
    about that axis through the world origin (q = 0: the ball at ``sphere_xyz``)."""
    builder = DiagramBuilder()
    scene_graph = builder.AddSystem(SceneGraph())
    plant = MultibodyPlant(0.0)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    body = plant.AddRigidBody("ball", SpatialInertia.SolidSphereWithMass(1.0, sphere_radius))
    X_BG = RigidTransform()
    if turning_axis is None:
        plant.WeldFrames(plant.world_frame(), body.body_frame(), RigidTransform(sphere_xyz))
    else:
        plant.AddJoint(RevoluteJoint("turn", plant.world_frame(), body.body_frame(), turning_axis))
        X_BG = RigidTransform(sphere_xyz)
    plant.RegisterCollisionGeometry(
        body, X_BG, Sphere(sphere_radius), "ball", ProximityProperties()
    )
    plant.Finalize()
    # The plant is not simulated: its pose reaches SceneGraph through its positions (q = 0).
    to_pose = builder.AddSystem(MultibodyPositionToGeometryPose(plant))
    no_q = builder.AddSystem(ConstantVectorSource(np.zeros(plant.num_positions())))
    builder.Connect(no_q.get_output_port(), to_pose.get_input_port())
    builder.Connect(
        to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id())
    )
    seen = builder.AddSystem(
        SeenOperatorGeometry(scene_graph=scene_graph, num_slots=1, radius=cylinder_radius)
    )
    builder.Connect(seen.get_output_port(), scene_graph.get_source_pose_port(seen.source_id))
    monitor = LinkClearanceMonitor(
        plant=plant,
        arm_position_indices=[] if turning_axis is None else [0],
        cylinder_ids=seen.geometry_ids,
        robot_geometry_ids=plant.GetCollisionGeometriesForBody(body),
        rule=rule,
        stop_distance=0.2,
        ssm_inputs=SSM,
        update_period=0.008,
    )
    builder.ExportInput(seen.get_input_port(), "seen_states")
    diagram = builder.Build()
    return diagram, scene_graph, monitor


@pytest.mark.parametrize("gap", [0.05, 0.3, 1.0])
def test_clearance_is_the_hand_computed_distance_between_cylinder_and_link(gap):
    r_ball, r_body = 0.05, 0.25
    diagram, scene_graph, monitor = _hand_scene([0.0, 0.0, 1.0], r_ball, r_body)
    context = diagram.CreateDefaultContext()
    x = r_ball + r_body + gap  # the operator's axis this far from the ball's centre
    states = np.array([x, 0.0, 1.7, 1.0])
    diagram.get_input_port(0).FixValue(context, states)
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    margin, distance, required, slot, _ = monitor.clearance(query, states, np.zeros(0))
    assert distance == pytest.approx(gap, abs=1e-6)
    assert required == 0.2 and slot == 0
    assert margin == pytest.approx(gap - 0.2, abs=1e-6)
    # Nobody seen: no clearance to keep; a present operator at NaN: unknown, stop.
    assert monitor.clearance(query, np.array([x, 0, 1.7, 0.0]), np.zeros(0))[0] == np.inf
    assert monitor.clearance(query, np.array([np.nan, 0, 1.7, 1.0]), np.zeros(0))[0] == -np.inf


# A ball 0.05 m in radius turning at 2 rad/s; D: from the ball's centre to the seen
# operator's axis (the cylinder's radius 0.25 and a 0.3 m gap). Rows: the joint's axis, the
# ball's centre at q = 0, the operator (x, y, seen height) and the speed of the ball's closest
# point toward him, from v = w x p by hand (the joint through the origin).
_D = 0.05 + 0.25 + 0.3
_TURNING = [
    # About z, the ball at (0.5, 0, 1) moving along +y at 1 m/s: the operator at 45 degrees in
    # xy is approached at 1 / sqrt(2); the one on -y is left behind.
    ([0, 0, 1], [0.5, 0, 1], [0.5 + _D / np.sqrt(2), _D / np.sqrt(2), 1.7], 1 / np.sqrt(2)),
    ([0, 0, 1], [0.5, 0, 1], [0.5, -_D, 1.7], -1.0),
    # About x, the ball at (0.3, 0.5, 1): its closest point toward +y, 1 m up, moves along -y
    # at 2 m/s; an operator 0.6 m tall right under it sees it rise at 2 x 0.5 m/s.
    ([1, 0, 0], [0.3, 0.5, 1], [0.3, 0.5 + _D, 1.7], -2.0),
    ([1, 0, 0], [0.3, 0.5, 1], [0.3, 0.5, 0.6], -1.0),
    # About (1, 1, 0) / sqrt(2): w = (sqrt(2), sqrt(2), 0) and the point under the ball rises
    # at sqrt(2) (0.5 - 0.3).
    ([1, 1, 0], [0.3, 0.5, 1], [0.3, 0.5, 0.6], -0.2 * np.sqrt(2)),
]


@pytest.mark.parametrize("axis, ball, operator, expected", _TURNING)
def test_iso_speed_toward_the_operator_is_the_turning_ball_s_by_hand(
    axis, ball, operator, expected
):
    diagram, scene_graph, monitor = _hand_scene(ball, 0.05, 0.25, "iso", turning_axis=axis)
    context = diagram.CreateDefaultContext()
    states = np.array([*operator, 1.0])
    diagram.get_input_port(0).FixValue(context, states)
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    margin, distance, required, _, speed = monitor.clearance(query, states, np.array([0.0, 2.0]))
    assert speed == pytest.approx(expected, abs=1e-9)
    assert required == pytest.approx(protective_distance(expected, ssm_inputs=SSM))
    assert margin == pytest.approx(distance - required)


def test_iso_protective_distance_grows_with_the_links_speed_toward_the_operator():
    at_rest = protective_distance(0.0, ssm_inputs=SSM)
    assert at_rest == pytest.approx(1.6 * (0.0283 + 0.4))
    fast = protective_distance(0.5, ssm_inputs=SSM)
    assert fast - at_rest == pytest.approx(0.5 * (0.0283 + 0.4 / 2))
    assert protective_distance(-0.5, ssm_inputs=SSM) == at_rest  # moving away: no credit
    with_c = protective_distance(0.0, ssm_inputs={**SSM, "intrusion_distance": 0.85})
    assert with_c == pytest.approx(at_rest + 0.85)


def _run(causes, *, restart_delay, period=0.008):
    """The supervisor fed one clearance margin per tick (<0: a cause), the zone green."""
    supervisor = ModeSupervisor(
        update_period=period,
        green_scale=1.0,
        yellow_scale=0.5,
        red_scale=0.25,
        stop_in_red=False,
        use_clearance=True,
        restart_delay=restart_delay,
    )
    simulator = Simulator(supervisor)
    context = simulator.get_mutable_context()
    supervisor.GetInputPort("closest").FixValue(context, [3.0, float(Zone.GREEN), 0.0])
    stops = []
    for k, cause in enumerate(causes):
        supervisor.GetInputPort("clearance").FixValue(
            context, [-0.1 if cause else 0.5, 0.0, 0.2, 0.0, 0.0]
        )
        simulator.AdvanceTo((k + 0.5) * period)
        stops.append(supervisor.GetOutputPort("protective_stop").Eval(context)[0])
    counts = {
        name: supervisor.GetOutputPort(name).Eval(context)[0]
        for name in ("stop_count", "restart_count", "chatter_count")
    }
    return np.array(stops), counts


def test_the_restart_delay_holds_against_a_person_dithering_at_a_boundary():
    dither = [k % 4 < 2 for k in range(100)]  # in for 2 cycles, out for 2: 16 ms each
    dither += [False] * 100
    stops, counts = _run(dither, restart_delay=0.0)
    assert counts["stop_count"] == 25 and counts["chatter_count"] == 24  # chatter at 31 Hz
    stops, counts = _run(dither, restart_delay=0.1)
    assert counts["stop_count"] == 1 and counts["chatter_count"] == 0
    assert np.all(stops[:100] == 1.0)  # held through the dithering
    assert counts["restart_count"] == 1
    released = np.flatnonzero(stops == 0.0)[0]
    # The last cause is at tick 97; 0.1 s (12.5 cycles) later, the stop is released.
    assert released == 97 + 13


def test_the_red_zone_alone_does_not_stop_the_dynamic_modes():
    with pytest.raises(ValueError, match="must stop on something"):
        ModeSupervisor(update_period=0.008, stop_in_red=False, use_clearance=False)


ALONE_IN_RED = (
    "{mode: dynamic, duration: 6, operators: [{name: behind, height: 1.75, "
    "path: [{xy: [-0.72, 0.0]}]}]}"
)


def test_dynamic_slows_in_red_without_stopping_when_far_from_elbow_and_wrist():
    # Behind the base (x = -0.72 m): red, but the arm works over the table at +x.
    log = simulate(scenario=load_scenario(None, scenario_text=ALONE_IN_RED))
    assert np.all(log.closest[log.times > 0.1, 1] == Zone.RED)
    assert log.stop_count == 0
    assert log.speed_scale[log.times > 0.1] == pytest.approx(0.25)


def test_dynamic_stops_beside_the_outstretched_wrist():
    scenario = load_scenario("worst_case_approach", scenario_text="{mode: dynamic}")
    log = simulate(scenario=scenario)
    assert log.stop_count >= 1
    # The stop comes from the outstretched wrist, before the walker is even in red: the zone
    # is still yellow when it begins.
    first = np.argmax(log.protective_stop > 0.5)
    assert log.closest[first, 1] == Zone.YELLOW
    assert log.closest[first, 0] > log.ssm.S_a_m
