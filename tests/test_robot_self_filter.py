"""The robot self-filter: detections on the arm's or the gripper's surface are dropped, heads
(even beside the arm) are kept; the LeafSystem's ports and the scenario field's check."""

import cv2
import numpy as np
import pytest
from pydrake.systems.sensors import ImageDepth16U

from barrierless.learning.scenes import SceneGenerator
from barrierless.learning.validation import robot_labels
from barrierless.models import CELL_DIRECTIVES_URL
from barrierless.scenario import DepthNoise, default_camera
from barrierless.scenario_loading import load_scenario
from barrierless.systems.robot_self_filter import (
    RobotModelGeometry,
    RobotSelfFilter,
    points_on_robot,
)

FIRST_HEAD_LABEL = 200


@pytest.fixture(scope="module")
def frames():
    """Training-family frames (the robot in random poses, people around and under it) with the
    arm's joint positions each was rendered with."""
    generator = SceneGenerator(default_camera(), DepthNoise())
    out = []
    for i in range(12):
        depth, _, _, labels, X_WC = generator.frame(np.random.default_rng([4711, i]), True)
        q = generator.plant.GetPositions(generator.plant_context, generator.arm).copy()
        out.append((depth, labels, X_WC, q))
    return generator.K, out


@pytest.fixture(scope="module")
def robot():
    return RobotModelGeometry(CELL_DIRECTIVES_URL)


def _interior_pixels(mask: np.ndarray, depth: np.ndarray, rng, count: int) -> np.ndarray:
    """Up to ``count`` pixels whose whole 5 x 5 window belongs to ``mask`` and has depth, as
    detection rows [u, v, 1]."""
    window = np.ones((5, 5), np.uint8)
    inner = cv2.erode((mask & (depth > 0)).astype(np.uint8), window).astype(bool)
    v, u = np.nonzero(inner)
    if len(u) == 0:
        return np.zeros((0, 3))
    k = rng.choice(len(u), size=min(count, len(u)), replace=False)
    return np.column_stack([u[k], v[k], np.ones(len(k))]).astype(float)


def test_points_on_the_robot_are_dropped_and_heads_kept(frames, robot):
    K, rendered = frames
    arm_labels = np.array(sorted(robot_labels()))
    rng = np.random.default_rng(0)
    on_robot, heads_dropped, robot_pixels, head_pixels = 0, 0, 0, 0
    for depth, labels, X_WC, q in rendered:
        arm = _interior_pixels(np.isin(labels, arm_labels), depth, rng, 30)
        head = _interior_pixels(labels >= FIRST_HEAD_LABEL, depth, rng, 30)
        on_robot += points_on_robot(arm, depth, K, X_WC, q, robot).sum()
        heads_dropped += points_on_robot(head, depth, K, X_WC, q, robot).sum()
        robot_pixels += len(arm)
        head_pixels += len(head)
    assert robot_pixels >= 150 and head_pixels >= 150, (robot_pixels, head_pixels)
    # The rendered surface is the model's (noise of a few mm at 1-2 m): all but a handful.
    assert on_robot >= 0.98 * robot_pixels, (on_robot, robot_pixels)
    assert heads_dropped == 0


def test_a_pose_that_is_not_the_rendered_one_keeps_the_detections(frames, robot):
    """The filter reads the measured joints: with the arm posed elsewhere, the same pixels are
    not on it (so it cannot work from the image alone)."""
    K, rendered = frames
    arm_labels = np.array(sorted(robot_labels()))
    rng = np.random.default_rng(1)
    kept = total = 0
    for depth, labels, X_WC, q in rendered:
        arm = _interior_pixels(np.isin(labels, arm_labels), depth, rng, 20)
        elsewhere = q + np.array([np.pi / 2, 0.6, 0.0, 0.0, 0.0, 0.0])
        kept += (~points_on_robot(arm, depth, K, X_WC, elsewhere, robot)).sum()
        total += len(arm)
    assert kept >= 0.5 * total, (kept, total)


def test_leaf_system_drops_only_the_detection_on_the_robot(frames):
    K, rendered = frames
    arm_labels = np.array(sorted(robot_labels()))
    rng = np.random.default_rng(2)
    chosen = None
    for frame in rendered:
        arm = _interior_pixels(np.isin(frame[1], arm_labels), frame[0], rng, 1)
        head = _interior_pixels(frame[1] >= FIRST_HEAD_LABEL, frame[0], rng, 1)
        if len(arm) and len(head):
            chosen = frame
            break
    assert chosen is not None, "no frame with both the arm and a head in view"
    depth, _, X_WC, q = chosen
    system = RobotSelfFilter(K=K, X_WC=X_WC, directives_url=CELL_DIRECTIVES_URL)
    context = system.CreateDefaultContext()
    image = ImageDepth16U(depth.shape[1], depth.shape[0])
    image.mutable_data[:, :, 0] = depth
    system.GetInputPort("detections").FixValue(context, np.vstack([arm, head]))
    system.GetInputPort("depth_image_16u").FixValue(context, image)
    system.GetInputPort("ur3.position_measured").FixValue(context, q)
    out = system.GetOutputPort("detections").Eval(context)
    np.testing.assert_array_equal(out, head)
    system.GetInputPort("detections").FixValue(context, np.zeros((0, 3)))
    assert system.GetOutputPort("detections").Eval(context).shape == (0, 3)


def test_bad_margins_are_refused():
    with pytest.raises(ValueError, match="margin_m=0"):
        RobotSelfFilter(K=np.eye(3), X_WC=None, directives_url=CELL_DIRECTIVES_URL, margin_m=0.0)
    with pytest.raises(ValueError, match=r"perception_config\.detector\.robot_margin.*0\.5"):
        load_scenario(scenario_text="{perception_config: {detector: {robot_margin: 0.5}}}")


@pytest.mark.parametrize("scenario_name", ["two_operators", "covered_cell"])
def test_every_camera_chain_has_the_filter_and_reads_the_measured_joints(scenario_name):
    """One filter per camera (the one-camera chain and the fused chain of five cameras), fed
    by the controller's input ``ur3.position_measured``; ``robot_margin: 0`` removes them."""
    from barrierless.diagrams.safety_controller import make_safety_controller
    from barrierless.scenario import scene_cameras

    def build(text=""):
        scenario = load_scenario(scenario_name, scenario_text=text)
        controller = make_safety_controller(scenario)
        names = {s.get_name() for s in controller.GetSystems()}
        inputs = {
            controller.get_input_port(i).get_name() for i in range(controller.num_input_ports())
        }
        return scenario, names, inputs

    scenario, names, inputs = build()
    filters = {n for n in names if n.startswith("robot_self_filter")}
    assert len(filters) == len(scene_cameras(scenario)), filters
    assert "ur3.position_measured" in inputs
    _, names, inputs = build("{perception_config: {detector: {robot_margin: 0}}}")
    assert not any(n.startswith("robot_self_filter") for n in names)
    assert "ur3.position_measured" not in inputs


def _arm_and_head_frame(frames):
    """The first rendered frame that shows both the arm and a head, with one interior pixel
    of each as detection rows."""
    K, rendered = frames
    arm_labels = np.array(sorted(robot_labels()))
    rng = np.random.default_rng(3)
    for depth, labels, X_WC, q in rendered:
        arm = _interior_pixels(np.isin(labels, arm_labels), depth, rng, 1)
        head = _interior_pixels(labels >= FIRST_HEAD_LABEL, depth, rng, 1)
        if len(arm) and len(head):
            return depth, X_WC, q, arm, head
    raise AssertionError("no frame with both the arm and a head in view")


def test_offline_chain_filters_the_robot_with_the_frames_joints(frames, robot):
    """`perceive`'s chain: with the cell model and the frame's joints the detection on the arm
    is dropped and the head kept; without the model both stay; joints are then required."""
    from barrierless.apps.perceive import OfflineChain
    from barrierless.scenario import scenario_ssm

    depth, X_WC, q, arm, head = _arm_and_head_frame(frames)
    scenario = load_scenario(
        scenario_text="{perception_config: {detector: {min_head_separation: 0}}}"
    )
    common = dict(
        camera=default_camera(),
        X_RC=X_WC,
        p_RBase_xy=[0.0, 0.0],
        ssm=scenario_ssm(scenario),
        config=scenario.perception_config,
    )
    filtered = OfflineChain(**common, robot=robot, X_WC_robot=X_WC)
    plain = OfflineChain(**common)
    for chain in (filtered, plain):
        chain._raw_detect = lambda _depth: np.vstack([arm, head])
    np.testing.assert_array_equal(filtered.detect(depth, q), head)
    assert filtered.dropped_on_robot == 1
    np.testing.assert_array_equal(plain.detect(depth), np.vstack([arm, head]))
    with pytest.raises(ValueError, match="q_arm"):
        filtered.detect(depth)


def test_perceive_folder_runs_the_filter_from_a_joints_file(frames, tmp_path, monkeypatch):
    """End to end through `perceive_folder`: frames as PNG, the camera file in the robot base
    frame, the joints CSV; a detector that fires on the arm and a head in every frame."""
    from pydrake.common.schema import Transform
    from pydrake.common.yaml import yaml_dump_typed

    import barrierless.apps.perceive as perceive
    from barrierless.scenario import scenario_ssm

    depth, X_WC, q, arm, head = _arm_and_head_frame(frames)
    folder = tmp_path / "frames"
    folder.mkdir()
    for k in range(3):
        cv2.imwrite(str(folder / f"f{k}.png"), depth)
    camera = default_camera()
    _, depth_camera = camera.MakeCameras()
    X_BaseBody = (
        RobotModelGeometry(CELL_DIRECTIVES_URL).X_WBase.inverse()
        @ X_WC
        @ depth_camera.core().sensor_pose_in_camera_body().inverse()
    )
    camera.X_PB = Transform(X_BaseBody)
    camera_file = tmp_path / "camera.yaml"
    camera_file.write_text(yaml_dump_typed(camera))
    joints_file = tmp_path / "joints.csv"
    joints_file.write_text(
        "file,q0,q1,q2,q3,q4,q5\n"
        + "".join(f"f{k}.png," + ",".join(f"{v:.12g}" for v in q) + "\n" for k in range(3))
    )

    from barrierless.systems.head_detector import HeadDetectorModel

    class FiresOnTheArm(HeadDetectorModel):
        def __init__(self):  # no weights of its own
            pass

        def detect(self, _depth, _threshold):
            return np.vstack([arm, head])

    monkeypatch.setattr(HeadDetectorModel, "load", staticmethod(lambda _w: FiresOnTheArm()))
    scenario = load_scenario()
    kwargs = dict(
        frames_dir=folder,
        camera_file=camera_file,
        ssm=scenario_ssm(scenario),
        config=scenario.perception_config,
        progress=False,
    )
    summary = perceive.perceive_folder(out_dir=tmp_path / "with", joints_file=joints_file, **kwargs)
    assert summary["robot_filter"]["dropped_on_robot"] == 3
    assert summary["tracks"] == 1
    without = perceive.perceive_folder(out_dir=tmp_path / "without", **kwargs)
    assert without["robot_filter"] is None


@pytest.mark.parametrize(
    "text, field, value",
    [
        ("file,q0,q1,q2,q3,q4\nf0.png,0,0,0,0,0\n", "header", "q5"),
        ("file,q0,q1,q2,q3,q4,q5\nf0.png,0,0,x,0,0,0\n", "q2", "x"),
        ("file,q0,q1,q2,q3,q4,q5\nf0.png,0,0,0,0,0,nan\n", "q5", "nan"),
        ("file,q0,q1,q2,q3,q4,q5\nf0.png,0,0,0,0,0,0\nf0.png,0,0,0,0,0,0\n", "file", "twice"),
        ("file,q0,q1,q2,q3,q4,q5\nf0.png,0,0,0,0,0,0\n", "file", "f1.png"),
    ],
)
def test_bad_joints_files_are_refused_naming_the_field(tmp_path, text, field, value):
    from barrierless.apps.perceive import read_joints_csv
    from barrierless.scenario import ScenarioError

    path = tmp_path / "joints.csv"
    path.write_text(text)
    with pytest.raises(ScenarioError) as caught:
        read_joints_csv(path, ["f0.png", "f1.png"])
    assert "joints.csv" in str(caught.value)
    assert field in str(caught.value) and value in str(caught.value), str(caught.value)
    with pytest.raises(ScenarioError, match="no such file"):
        read_joints_csv(tmp_path / "none.csv", ["f0.png"])
