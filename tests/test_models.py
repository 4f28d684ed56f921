"""Tests of the cell model files (models/) and the routine waypoints (diagrams/routine.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.geometry import QueryObject, Role
from pydrake.multibody.parsing import PackageMap
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.systems.framework import Context

from barrierless import models
from barrierless.diagrams import routine

# Standard DH table of the UR3 (CB3), shared/reference/facts.md: (d, a, alpha) per joint.
DH_D = (0.1519, 0.0, 0.0, 0.11235, 0.08535, 0.0819)
DH_A = (0.0, -0.24365, -0.21325, 0.0, 0.0, 0.0)
DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
UR3_LINK_NAMES = (
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
)
UR3_LINK_MASSES = (2.0, 3.42, 1.26, 0.8, 0.8, 0.35)


def dh_forward_kinematics(q: np.ndarray) -> np.ndarray:
    """X_base_tool0 as a 4x4 matrix: the product of Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    X = np.eye(4)
    for theta, d, a, alpha in zip(q, DH_D, DH_A, DH_ALPHA, strict=True):
        ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
        X = X @ np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
    return X


@pytest.fixture(scope="module")
def cell() -> models.CellPlant:
    return models.make_cell_plant()


@pytest.fixture()
def plant_context(cell: models.CellPlant) -> Context:
    return cell.plant.GetMyContextFromRoot(cell.diagram.CreateDefaultContext())


def _ur3(plant: MultibodyPlant):
    return plant.GetModelInstanceByName(models.UR3_MODEL_NAME)


def _gripper(plant: MultibodyPlant):
    return plant.GetModelInstanceByName(models.GRIPPER_MODEL_NAME)


def _query(plant: MultibodyPlant, plant_context: Context) -> QueryObject:
    return plant.get_geometry_query_input_port().Eval(plant_context)


# (1) Kinematics ---------------------------------------------------------------------------


def test_urdf_forward_kinematics_equals_dh(cell: models.CellPlant, plant_context: Context):
    plant = cell.plant
    base = plant.GetFrameByName("base_link", _ur3(plant))
    tool0 = plant.GetFrameByName(models.TOOL_FRAME_NAME, _ur3(plant))
    rng = np.random.default_rng(20240517)
    for q in [np.zeros(6), *rng.uniform(-2 * np.pi, 2 * np.pi, size=(20, 6))]:
        plant.SetPositions(plant_context, _ur3(plant), q)
        X_BT = plant.CalcRelativeTransform(plant_context, base, tool0).GetAsMatrix4()
        np.testing.assert_allclose(X_BT, dh_forward_kinematics(q), rtol=0, atol=1e-9)


def test_dh_reference_at_zero():
    # The reference itself, checked by hand: all zeros stretches the arm along -x with the
    # wrist offsets along -y, the flange d1 - d5 above the base, facing -y.
    X = dh_forward_kinematics(np.zeros(6))
    np.testing.assert_allclose(X[:3, 3], [-0.4569, -0.19425, 0.06655], atol=1e-15)
    np.testing.assert_allclose(X[:3, 2], [0.0, -1.0, 0.0], atol=1e-15)


def test_tcp_is_gripper_length_along_tool_z(cell: models.CellPlant, plant_context: Context):
    plant = cell.plant
    tool0 = plant.GetFrameByName(models.TOOL_FRAME_NAME, _ur3(plant))
    tcp = plant.GetFrameByName(models.TCP_FRAME_NAME, _gripper(plant))
    X_0T = plant.CalcRelativeTransform(plant_context, tool0, tcp)
    np.testing.assert_allclose(X_0T.GetAsMatrix4()[:3, :3], np.eye(3), atol=1e-15)
    np.testing.assert_allclose(X_0T.translation(), [0, 0, models.GRIPPER_LENGTH_M], atol=1e-15)


def test_finger_stroke(cell: models.CellPlant, plant_context: Context):
    plant = cell.plant
    gripper = _gripper(plant)
    left = plant.GetFrameByName("left_finger", gripper)
    right = plant.GetFrameByName("right_finger", gripper)
    limits = models.gripper_limits()
    for q_finger, opening in ((0.0, models.GRIPPER_STROKE_M), (limits.position_upper[0], 0.0)):
        plant.SetPositions(plant_context, gripper, [q_finger, q_finger])
        p_LR = plant.CalcRelativeTransform(plant_context, left, right).translation()
        np.testing.assert_allclose(p_LR, [0.0, -opening, 0.0], atol=1e-12)


# (2) Limits, masses, inertias ---------------------------------------------------------------


def test_ur3_limits_match_reference():
    limits = models.ur3_limits()
    assert limits.names == models.UR3_JOINT_NAMES
    np.testing.assert_array_equal(limits.position_lower, np.full(6, -2 * np.pi))
    np.testing.assert_array_equal(limits.position_upper, np.full(6, 2 * np.pi))
    np.testing.assert_allclose(limits.velocity, np.deg2rad([180, 180, 180, 360, 360, 360]))
    np.testing.assert_array_equal(limits.effort, [56, 56, 28, 12, 12, 12])
    np.testing.assert_array_equal(models.UR3_VELOCITY_LIMITS, limits.velocity)
    np.testing.assert_array_equal(models.UR3_EFFORT_LIMITS, limits.effort)
    with pytest.raises(ValueError):
        models.UR3_VELOCITY_LIMITS[0] = 1.0
    with pytest.raises(AttributeError):
        _ = models.UR3_NO_SUCH_CONSTANT


def test_cell_plant_limits_match_urdf(cell: models.CellPlant):
    from_cell = models.joint_limits(cell.plant, _ur3(cell.plant), models.UR3_JOINT_NAMES)
    np.testing.assert_array_equal(from_cell.velocity, models.ur3_limits().velocity)
    fingers = models.gripper_limits()
    np.testing.assert_array_equal(fingers.position_lower, [0.0, 0.0])
    np.testing.assert_allclose(fingers.position_upper, [models.GRIPPER_STROKE_M / 2] * 2)
    np.testing.assert_allclose(fingers.velocity, [0.15, 0.15])
    np.testing.assert_allclose(fingers.effort, [100.0, 100.0])


def test_masses_and_inertias(cell: models.CellPlant, plant_context: Context):
    plant = cell.plant
    masses = [plant.GetBodyByName(name, _ur3(plant)).default_mass() for name in UR3_LINK_NAMES]
    np.testing.assert_array_equal(masses, UR3_LINK_MASSES)
    gripper_bodies = [plant.get_body(i) for i in plant.GetBodyIndices(_gripper(plant))]
    assert sum(body.default_mass() for body in gripper_bodies) == pytest.approx(0.9)
    query = _query(plant, plant_context)
    for model_instance in (_ur3(plant), _gripper(plant)):
        for body_index in plant.GetBodyIndices(model_instance):
            body = plant.get_body(body_index)
            if body.default_mass() == 0.0:
                continue  # tool0 and tcp: massless frames welded to their parents.
            M_BBo_B = body.CalcSpatialInertiaInBodyFrame(plant_context)
            assert M_BBo_B.IsPhysicallyValid(), body.name()
            # The centre of mass lies inside one of the body's own collision shapes.
            p_WBcm = body.EvalPoseInWorld(plant_context) @ body.CalcCenterOfMassInBodyFrame(
                plant_context
            )
            own = set(plant.GetCollisionGeometriesForBody(body))
            inside = [
                d.distance
                for d in query.ComputeSignedDistanceToPoint(p_WBcm, threshold=0.0)
                if d.id_G in own
            ]
            assert inside and min(inside) < 0.0, body.name()


# (3) Directives ---------------------------------------------------------------------------


def test_package_paths():
    package_map = PackageMap.MakeEmpty()
    models.add_package_paths(package_map)
    models.add_package_paths(package_map)  # Idempotent.
    assert package_map.GetPath("barrierless") == str(models.MODELS_DIR)
    for name in ("cell.dmd.yaml", "ur3.urdf", "gripper_2f85.urdf", "table.urdf", "floor.urdf"):
        assert (models.MODELS_DIR / name).is_file()
    directives = (models.MODELS_DIR / "cell.dmd.yaml").read_text()
    files = [line.split()[-1] for line in directives.splitlines() if "file:" in line]
    assert len(files) == 4 and all(f.startswith("package://barrierless/") for f in files)


def test_cell_directives(cell: models.CellPlant, plant_context: Context):
    plant = cell.plant
    names = {
        plant.GetModelInstanceName(ModelInstanceIndex(i))
        for i in range(plant.num_model_instances())
    }
    assert {"floor", "table", "ur3", "gripper"} <= names
    assert plant.num_actuated_dofs() == 8
    assert plant.num_positions() == 8
    actuated = [plant.get_joint_actuator(i).joint().name() for i in plant.GetJointActuatorIndices()]
    assert actuated == [*models.UR3_JOINT_NAMES, *models.GRIPPER_JOINT_NAMES]
    X_WB = plant.GetBodyByName("base_link", _ur3(plant)).EvalPoseInWorld(plant_context)
    np.testing.assert_allclose(X_WB.rotation().matrix(), np.eye(3), atol=1e-15)
    np.testing.assert_allclose(X_WB.translation(), [0.0, 0.0, 0.75], atol=1e-15)
    X_WC = plant.GetFrameByName(models.CAMERA_FRAME_NAME).CalcPoseInWorld(plant_context)
    np.testing.assert_allclose(X_WC.translation(), [0.0, -1.0, 3.45], atol=1e-15)
    R_WC = X_WC.rotation().matrix()
    np.testing.assert_allclose(R_WC[:, 2], [0.0, 0.0, -1.0], atol=1e-12)  # Looks down.
    np.testing.assert_allclose(R_WC[:, 0], [0.0, 1.0, 0.0], atol=1e-12)  # Image +x = world +y.
    # The scenario's default camera is the same pose (stated twice: checked here).
    from barrierless.scenario import default_camera

    X_WB = default_camera().X_PB.GetDeterministicValue()
    np.testing.assert_allclose(X_WB.GetAsMatrix4(), X_WC.GetAsMatrix4(), atol=1e-12)


def test_table_and_floor_surfaces(cell: models.CellPlant, plant_context: Context):
    query = _query(cell.plant, plant_context)
    inspector = query.inspector()
    tops = {}
    for geometry_id in inspector.GetAllGeometryIds(Role.kProximity):
        name = inspector.GetName(geometry_id)
        if name in ("table::top", "floor::floor"):
            box = inspector.GetShape(geometry_id)
            X_WG = query.GetPoseInWorld(geometry_id)
            tops[name] = (X_WG.translation()[2] + box.height() / 2, box.width(), box.depth())
    assert tops["table::top"][0] == pytest.approx(0.75)
    assert tops["table::top"][1:] == pytest.approx((1.2, 0.8))
    assert tops["floor::floor"][0] == pytest.approx(0.0)
    assert tops["floor::floor"][1:] == pytest.approx((6.0, 6.0))


def test_collision_pairs_and_shapes(cell: models.CellPlant):
    inspector = cell.scene_graph.model_inspector()
    robot = ("ur3::", "gripper::")
    pairs = [
        (inspector.GetName(a), inspector.GetName(b)) for a, b in inspector.GetCollisionCandidates()
    ]
    assert not [p for p in pairs if p[0].startswith(robot) and p[1].startswith(robot)]
    assert ("table::top", "gripper::left_finger") in pairs or (
        "gripper::left_finger",
        "table::top",
    ) in pairs
    shapes = {
        type(inspector.GetShape(g)).__name__
        for g in inspector.GetAllGeometryIds(Role.kProximity)
        if inspector.GetName(g).startswith(robot)
    }
    assert shapes <= {"Cylinder", "Capsule", "Box", "Sphere"}


# (4) Reach --------------------------------------------------------------------------------


def test_fully_extended_horizontal_reach(cell: models.CellPlant, plant_context: Context):
    plant = cell.plant
    a23, d4, d6 = abs(DH_A[1] + DH_A[2]), DH_D[3], DH_D[5]
    # Arm straight out along -x; wrist 2 turns the tool radially outwards.
    q = np.array([0.0, 0.0, 0.0, 0.0, math.atan2(a23, d4), 0.0])
    tool0_reach = math.hypot(a23, d4) + d6
    plant.SetPositions(plant_context, _ur3(plant), q)
    base = plant.GetBodyByName("base_link", _ur3(plant)).EvalPoseInWorld(plant_context)

    def horizontal(frame_name: str) -> float:
        p_WF = plant.GetFrameByName(frame_name).CalcPoseInWorld(plant_context).translation()
        return float(np.linalg.norm((p_WF - base.translation())[:2]))

    assert horizontal("tool0") == pytest.approx(tool0_reach, abs=1e-12)
    assert tool0_reach == pytest.approx(0.55241, abs=1e-5)
    gripper_adds = horizontal("tcp") - horizontal("tool0")
    assert gripper_adds == pytest.approx(models.GRIPPER_LENGTH_M, abs=1e-12)
    reach = routine.arm_horizontal_reach(plant, plant_context, q)
    assert reach == pytest.approx(tool0_reach + models.GRIPPER_LENGTH_M, abs=1e-12)
    # The context's positions are left as they were.
    np.testing.assert_array_equal(plant.GetPositions(plant_context, _ur3(plant)), q)
    assert routine.arm_horizontal_reach(plant, plant_context, routine.DEFAULT_HOME_Q) < reach


# (5) Routine ------------------------------------------------------------------------------


def _plan(cell: models.CellPlant, plant_context: Context, **overrides) -> routine.RoutinePlan:
    kwargs = dict(
        pick_xyz=routine.DEFAULT_PICK_XYZ,
        place_xyz=routine.DEFAULT_PLACE_XYZ,
        approach_height=routine.DEFAULT_APPROACH_HEIGHT,
        home_q=routine.DEFAULT_HOME_Q,
    )
    kwargs.update(overrides)
    return routine.plan_routine_waypoints(cell.plant, plant_context, **kwargs)


@pytest.mark.parametrize(
    "home_q", [routine.DEFAULT_HOME_Q, np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])]
)
def test_routine_waypoints(cell: models.CellPlant, plant_context: Context, home_q: np.ndarray):
    plant = cell.plant
    q_before = plant.GetPositions(plant_context)
    plan = _plan(cell, plant_context, home_q=home_q)
    np.testing.assert_array_equal(plant.GetPositions(plant_context), q_before)
    assert plan.labels == list(routine.ROUTINE_LABELS)
    assert plan.gripper_closed == [False, False, True, True, True, False, False, False]
    assert plan.q_waypoints.shape == (8, 6)
    np.testing.assert_array_equal(plan.q_waypoints[0], home_q)
    np.testing.assert_array_equal(plan.q_waypoints[-1], home_q)

    pick, place = np.array(routine.DEFAULT_PICK_XYZ), np.array(routine.DEFAULT_PLACE_XYZ)
    up = np.array([0.0, 0.0, routine.DEFAULT_APPROACH_HEIGHT])
    targets = {"above_pick": pick + up, "pick": pick, "above_place": place + up, "place": place}
    tcp = plant.GetFrameByName(models.TCP_FRAME_NAME)
    frames = {name: plant.GetBodyByName(name).body_frame() for name in UR3_LINK_NAMES}
    for label, q in zip(plan.labels, plan.q_waypoints, strict=True):
        plant.SetPositions(plant_context, _ur3(plant), q)
        query = _query(plant, plant_context)
        distances = [d.distance for d in query.ComputeSignedDistancePairwiseClosestPoints(0.2)]
        assert min(distances, default=np.inf) >= 0.01 - 1e-6, label
        # Elbow up: the elbow is above the shoulder-to-wrist-1 chord.
        p_S, p_E, p_W = (
            frames[n].CalcPoseInWorld(plant_context).translation()
            for n in ("upper_arm_link", "forearm_link", "wrist_1_link")
        )
        along = np.dot(p_E - p_S, p_W - p_S) / np.dot(p_W - p_S, p_W - p_S)
        assert p_E[2] > (p_S + along * (p_W - p_S))[2] + 0.05, label
        assert np.sign(q[4]) == np.sign(home_q[4]), label  # No wrist flip.
        if label in targets:
            X_WT = tcp.CalcPoseInWorld(plant_context)
            assert np.linalg.norm(X_WT.translation() - targets[label]) < 1e-3, label
            np.testing.assert_allclose(X_WT.rotation().matrix()[:, 2], [0, 0, -1], atol=1e-3)
    # Continuity between the pick/place waypoints (the first leg may swing the base round).
    steps = np.abs(np.diff(plan.q_waypoints[1:-1], axis=0)).max(axis=1)
    assert steps.max() < 1.2
    # Vertical approaches move the pan and wrist 3 by (almost) nothing.
    for i, j in ((1, 2), (4, 5)):
        np.testing.assert_allclose(
            plan.q_waypoints[i, [0, 5]], plan.q_waypoints[j, [0, 5]], atol=1e-3
        )


def test_routine_is_deterministic(cell: models.CellPlant, plant_context: Context):
    first = _plan(cell, plant_context)
    second = _plan(cell, plant_context)
    np.testing.assert_array_equal(first.q_waypoints, second.q_waypoints)


@pytest.mark.parametrize(
    "overrides, message",
    [
        (dict(pick_xyz=(0.75, 0.0, 0.80)), "pick_xyz"),
        (dict(place_xyz=(0.0, -0.72, 0.80)), "place_xyz"),
        (dict(pick_xyz=(0.30, -0.15, 0.70)), "pick_xyz"),  # Inside the table.
        (dict(approach_height=-0.01), "approach_height"),
        (dict(pick_xyz=(0.3, 0.1)), "pick_xyz"),
        (dict(home_q=np.zeros(5)), "home_q"),
        (dict(home_q=np.full(6, 7.0)), "home_q"),
    ],
)
def test_routine_rejects_bad_targets(
    cell: models.CellPlant, plant_context: Context, overrides: dict, message: str
):
    with pytest.raises(ValueError, match=message):
        _plan(cell, plant_context, **overrides)


def test_make_cell_plant_rejects_negative_time_step():
    with pytest.raises(ValueError, match="time_step"):
        models.make_cell_plant(time_step=-0.001)
