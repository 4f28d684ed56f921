"""The geometric head detector (the non-learned baseline): synthetic heads, ridges and boxes; the
scene generator's frames (the robot in random poses never reported); the cell closed loop with
the baseline selected; its scenario switch."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.sensors import ImageDepth16U

from barrierless.scenario import DepthNoise, ScenarioError, default_camera
from barrierless.scenario_loading import load_scenario
from barrierless.systems.depth_noise import apply_kinect_noise
from barrierless.systems.geometric_head_detector import (
    GeometricDetectorParams,
    GeometricHeadDetector,
    detect_heads_geometric,
)
from barrierless.systems.head_geometry import project

WIDTH, HEIGHT = 640, 480
FLOOR_M = 3.45


def _camera():
    config = default_camera()
    cx, cy = config.principal_point()
    K = np.array([[config.focal_x(), 0.0, cx], [0.0, config.focal_y(), cy], [0.0, 0.0, 1.0]])
    return K, config.X_PB.GetDeterministicValue()


def _rays_W(K, X_WC):
    u, v = np.meshgrid(np.arange(WIDTH, dtype=float), np.arange(HEIGHT, dtype=float))
    rays_C = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    return rays_C @ X_WC.rotation().matrix().T  # t along these is the depth z


def _quadric(depth, rays, p_WC, centre, A):
    """Depth of the first hit of the rays with (q - centre)^T A (q - centre) = 1."""
    o = p_WC - centre
    a = np.einsum("...i,ij,...j->...", rays, A, rays)
    b = 2.0 * rays @ (A @ o)
    c = o @ A @ o - 1.0
    disc = b * b - 4 * a * c
    hit = disc >= 0
    t = (-b - np.sqrt(np.where(hit, disc, 0.0))) / (2 * a)
    return np.where(hit & (t > 0) & (t < depth), t, depth)


# Adult head semi-axes (breadth, length, height) / 2: small (about the 5th percentile), typical,
# large (about the 95th).
HEADS = {
    "small": (0.07, 0.09, 0.105),
    "typical": (0.075, 0.10, 0.115),
    "large": (0.08, 0.105, 0.125),
}


def _person(depth, rays, p_WC, xy, crown, yaw=0.3, head=HEADS["typical"]):
    """An adult head (an ellipsoid of semi-axes `head`) on shoulders (a 0.45 x 0.2 x 0.24 m
    ellipsoid centred 0.34 m below the crown) on a torso down to the floor."""
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    half_height = head[2]
    head = R @ np.diag(1 / np.square(head)) @ R.T
    shoulders = R @ np.diag(1 / np.square([0.10, 0.225, 0.12])) @ R.T
    depth = _quadric(depth, rays, p_WC, np.array([*xy, crown - half_height]), head)
    depth = _quadric(depth, rays, p_WC, np.array([*xy, crown - 0.34]), shoulders)
    torso_half = 0.5 * (crown - 0.34)
    torso = R @ np.diag(1 / np.square([0.12, 0.18, torso_half])) @ R.T
    return _quadric(depth, rays, p_WC, np.array([*xy, torso_half]), torso)


def _frame(draw, rng, K, X_WC):
    rays = _rays_W(K, X_WC)
    p_WC = X_WC.translation()
    depth = np.full((HEIGHT, WIDTH), np.inf)
    depth = draw(depth, rays, p_WC)
    floor_t = (0.0 - p_WC[2]) / rays[..., 2]
    depth = np.minimum(depth, floor_t)
    return apply_kinect_noise(depth, noise=DepthNoise(), focal_px=K[0, 0], rng=rng)


@pytest.mark.parametrize("size", sorted(HEADS))
def test_finds_adult_heads_alone_and_shoulder_to_shoulder_and_not_ridges_or_boxes(size):
    rng = np.random.default_rng(4)
    K, X_WC = _camera()
    # Two people shoulder to shoulder (heads 0.4 m apart), two alone off-axis, short and tall.
    spots = [((0.0, -1.0), 1.75), ((0.0, -1.4), 1.70), ((0.5, -1.8), 1.55), ((-0.55, -0.3), 1.95)]
    head = HEADS[size]

    def people(depth, rays, p_WC):
        for k, (xy, crown) in enumerate(spots):
            depth = _person(depth, rays, p_WC, xy, crown, yaw=0.7 * k, head=head)
        return depth

    detections = detect_heads_geometric(_frame(people, rng, K, X_WC), K, X_WC)
    assert len(detections) == len(spots)
    for xy, crown in spots:
        # The detector reports the point 0.115 m below the crown (it does not know the head's
        # height): within 6 px of the true centre's pixel for every size (the evaluation
        # matches within 8 px or more; the estimator then fits the head itself).
        uv = project(K, X_WC, np.array([*xy, crown - head[2]]))
        assert np.min(np.hypot(*(detections[:, :2] - uv).T)) < 6.0
    assert np.all((detections[:, 2] >= 0.5) & (detections[:, 2] <= 1.0))

    def clutter(depth, rays, p_WC):
        # A horizontal bar (an arm link) 1.5 m up and a flat box top 1.7 m up on a post.
        bar = np.diag(1 / np.square([0.6, 0.05, 0.05]))
        depth = _quadric(depth, rays, p_WC, np.array([0.0, -1.5, 1.45]), bar)
        box = np.diag(1 / np.square([0.15, 0.12, 0.01]) ** 0.5) ** 2  # a flat lens, 2 cm thick
        depth = _quadric(depth, rays, p_WC, np.array([0.3, -0.6, 1.69]), box)
        post = np.diag(1 / np.square([0.04, 0.04, 0.85]))
        return _quadric(depth, rays, p_WC, np.array([0.3, -0.6, 0.84]), post)

    assert len(detect_heads_geometric(_frame(clutter, rng, K, X_WC), K, X_WC)) == 0
    # Nothing on an empty floor, nor on a frame without depth.
    assert len(detect_heads_geometric(_frame(lambda d, r, p: d, rng, K, X_WC), K, X_WC)) == 0
    no_depth = np.zeros((HEIGHT, WIDTH), np.uint16)
    assert detect_heads_geometric(no_depth, K, X_WC).shape == (0, 3)


@pytest.mark.xfail(
    strict=True,
    reason="known defect (issue 8): on the anthropometric training family's frames (robot in "
    "more poses, merged after this test was written) the geometric baseline takes a robot link "
    "(render label 11, 1.31 m high, score 0.51) for a head; the CNN's tests hold. Remove the mark once the baseline's "
    "ridge / profile test rejects it.",
)
def test_never_reports_the_robot_on_the_scene_generators_frames():
    from barrierless.learning.frames import generate_frames

    frames = generate_frames(num_frames=30, seed=4242, keep_labels=True)
    found = wanted = 0
    for i in range(len(frames)):
        X_WC = RigidTransform(frames.X_WC[i])
        detections = detect_heads_geometric(frames.depth_mm[i], frames.K, X_WC)
        labels = frames.labels[i]
        for u, v, _ in detections:
            patch = labels[int(v) - 4 : int(v) + 5, int(u) - 4 : int(u) + 5]
            # Plant bodies (robot, gripper, table, floor) have labels below 100.
            assert (patch >= 100).any(), f"frame {i}: detection at ({u:.0f}, {v:.0f}) on {patch}"
        heads = frames.heads[i]
        inside = (heads[:, 0] >= 0) & (heads[:, 0] < WIDTH) & (heads[:, 1] >= 0)
        inside &= heads[:, 1] < HEIGHT
        for u, v, r, _ in heads[inside & (heads[:, 3] >= 0.5)]:
            wanted += 1
            found += bool(len(detections)) and np.min(
                np.hypot(detections[:, 0] - u, detections[:, 1] - v)
            ) <= max(8.0, 0.5 * r)
    # These frames are hard for geometry (crouching below 1.3 m, raised arms and boxes over
    # heads, heads cut by the border): at least half the in-view heads.
    assert wanted >= 20 and found / wanted >= 0.5, (found, wanted)


def test_with_the_robot_self_filter_the_robot_is_never_reported():
    """The chain as the cell runs it: the baseline, then the robot self-filter posed from the
    rendered joints. The baseline alone takes a link for a head in frame 17 (the strict xfail
    above); the filter drops it, and no detection on the arm or gripper is left in 30 frames."""
    from barrierless.learning.scenes import SceneGenerator
    from barrierless.learning.validation import robot_labels
    from barrierless.models import CELL_DIRECTIVES_URL
    from barrierless.scenario import DepthNoise, default_camera
    from barrierless.systems.robot_self_filter import RobotModelGeometry, points_on_robot

    generator = SceneGenerator(default_camera(), DepthNoise())
    robot = RobotModelGeometry(CELL_DIRECTIVES_URL)
    arm = np.array(sorted(robot_labels()))
    on_arm_raw = reported_on_arm = arm_pixels = 0
    for i in range(30):
        depth, _, _, labels, X_WC = generator.frame(np.random.default_rng([4242, i]), True)
        q = generator.plant.GetPositions(generator.plant_context, generator.arm).copy()
        detections = detect_heads_geometric(depth, generator.K, X_WC)
        dropped = points_on_robot(detections, depth, generator.K, X_WC, q, robot)
        arm_pixels += int(np.isin(labels, arm).sum())
        for (u, v, _), drop in zip(detections, dropped, strict=True):
            patch = labels[int(v) - 2 : int(v) + 3, int(u) - 2 : int(u) + 3]
            if np.isin(patch, arm).mean() > 0.5:
                on_arm_raw += 1
                reported_on_arm += not drop
    assert arm_pixels > 30 * 2000  # the arm is in view
    # The baseline did fire on the arm (so the filter was exercised), and nothing of it is left.
    assert on_arm_raw >= 1
    assert reported_on_arm == 0, (on_arm_raw, reported_on_arm)


def test_the_cell_with_the_geometric_detector_sees_every_head(three_people_records):
    from barrierless.verification.zone_metrics import detection_metrics

    records = three_people_records("geometric")
    assert len(records) >= 14
    d = detection_metrics(records)
    assert d["false_negatives"] == 0 and d["false_positives"] == 0, d


def test_leaf_system_ports_and_scenario_switch():
    K, X_WC = _camera()
    system = GeometricHeadDetector(K=K, X_WC=X_WC, score_threshold=0.5)
    assert system.get_input_port(0).get_name() == "depth_image_16u"
    assert system.get_output_port(0).get_name() == "detections"
    context = system.CreateDefaultContext()
    image = ImageDepth16U(WIDTH, HEIGHT)
    system.get_input_port(0).FixValue(context, image)
    assert system.get_output_port(0).Eval(context).shape == (0, 3)
    with pytest.raises(ScenarioError, match=r"perception_config\.detector\.kind='lidar'.*cnn"):
        load_scenario(None, scenario_text="{perception_config: {detector: {kind: lidar}}}")
    with pytest.raises(ValueError, match="block_px"):
        GeometricDetectorParams(block_px=0)
    with pytest.raises(ValueError, match="score_threshold"):
        GeometricHeadDetector(K=K, X_WC=X_WC, score_threshold=2.0)


def test_offline_chain_runs_the_geometric_detector():

    from barrierless.apps.perceive import OfflineChain
    from barrierless.scenario import scenario_ssm

    rng = np.random.default_rng(9)
    K, X_WC = _camera()
    scenario = load_scenario(
        None, scenario_text="{perception_config: {detector: {kind: geometric}}}"
    )
    chain = OfflineChain(
        camera=scenario.camera,
        X_RC=X_WC,
        p_RBase_xy=[0.0, 0.0],
        ssm=scenario_ssm(scenario),
        config=scenario.perception_config,
    )
    frame = _frame(lambda d, r, p: _person(d, r, p, (0.2, -1.2), 1.80), rng, K, X_WC)
    for _ in range(3):  # min_hits = 2: reported from the second frame
        result = chain.process(frame)
    assert len(result.detections) == 1 and len(result.estimates) == 1
    x, y, height = result.estimates[0, 1:4]
    assert np.hypot(x - 0.2, y + 1.2) < 0.01 and abs(height - 1.80) < 0.01


def test_a_head_seen_obliquely_over_bare_floor_keeps_its_curvature():
    """Noise-free, straight-down camera, a 0.1 m sphere (a head with nothing under it) off the
    image centre: the floor showing past its edge lies within the cap's radius but far below,
    and must not enter the cap's curvature fit (it did, and the head was refused)."""
    K = np.array([[525.0, 0.0, 319.5], [0.0, 525.0, 239.5], [0.0, 0.0, 1.0]])
    X_WC = RigidTransform(RollPitchYaw(np.pi, 0.0, 0.0), [0.0, 0.0, FLOOR_M])
    rays = _rays_W(K, X_WC)
    for xy in ((0.3, -0.2), (0.0, 0.0)):
        depth = _quadric(
            np.full((HEIGHT, WIDTH), np.inf),
            rays,
            X_WC.translation(),
            np.array([*xy, 1.65]),
            np.eye(3) / 0.1**2,
        )
        depth = np.minimum(depth, (0.0 - FLOOR_M) / rays[..., 2])
        detections = detect_heads_geometric(np.round(depth * 1000).astype(np.uint16), K, X_WC)
        u, v = project(K, X_WC, np.array([*xy, 1.75 - 0.115]))
        assert len(detections) == 1, (xy, detections)
        assert np.hypot(detections[0, 0] - u, detections[0, 1] - v) < 3.0, (detections, u, v)
