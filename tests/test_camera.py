"""The depth camera: the Kinect error model, projection, and a rendered frame of a known head."""

import dataclasses
import math

import numpy as np
import pytest
from pydrake.geometry import (
    Box,
    GeometryInstance,
    PerceptionProperties,
    RenderLabel,
    SceneGraph,
    Sphere,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import CameraConfig, ImageDepth32F, ImageLabel16I

from barrierless.scenario import DepthNoise, default_camera
from barrierless.systems.camera import KinectDepthModel, add_depth_camera
from barrierless.systems.depth_noise import apply_kinect_noise
from barrierless.systems.low_poly import low_poly_shape, simplify_perception_geometry
from barrierless.systems.pinhole import deproject_pixels, project_points

FOCAL = 525.0


def quiet(**changes) -> DepthNoise:
    """A model with only the named effects switched on."""
    base = DepthNoise(
        axial_a=0.0,
        axial_b=0.0,
        disparity_step=0.0,
        edge_hole_probability=0.0,
        dropout_probability=0.0,
        border_px=[0, 0, 0, 0],
        min_range=0.0,
        max_range=100.0,
    )
    return dataclasses.replace(base, **changes)


def plane(z: float, shape=(480, 640)) -> np.ndarray:
    return np.full(shape, z, dtype=np.float32)


def test_disabled_is_millimetre_rounding():
    depth = np.array([[1.2344, 1.2346, np.inf], [0.0, np.nan, 70.0]], dtype=np.float32)
    mm = apply_kinect_noise(
        depth, noise=DepthNoise(enabled=False), focal_px=FOCAL, rng=np.random.default_rng(0)
    )
    assert mm.dtype == np.uint16 and mm.shape == (2, 3)
    np.testing.assert_array_equal(mm, [[1234, 1235, 0], [0, 0, 0]])


def test_shape_dtype_and_drake_layout():
    rng = np.random.default_rng(0)
    mm = apply_kinect_noise(plane(2.0)[:, :, None], noise=DepthNoise(), focal_px=FOCAL, rng=rng)
    assert mm.dtype == np.uint16 and mm.shape == (480, 640)
    with pytest.raises(ValueError, match="focal_px"):
        apply_kinect_noise(plane(2.0), noise=DepthNoise(), focal_px=0.0, rng=rng)
    with pytest.raises(ValueError, match="border_px"):
        apply_kinect_noise(
            plane(2.0), noise=DepthNoise(border_px=[1, 2, 3]), focal_px=FOCAL, rng=rng
        )
    with pytest.raises(ValueError, match="shape"):
        apply_kinect_noise(np.zeros(5), noise=DepthNoise(), focal_px=FOCAL, rng=rng)


@pytest.mark.parametrize("z", [1.0, 2.5, 4.0])
def test_axial_noise_matches_the_formula(z):
    noise = quiet(axial_a=0.0012, axial_b=0.0019, axial_z0=0.4)
    mm = apply_kinect_noise(plane(z), noise=noise, focal_px=FOCAL, rng=np.random.default_rng(1))
    error = mm.astype(float) / 1000.0 - z
    sigma = 0.0012 + 0.0019 * (z - 0.4) ** 2
    # The millimetre rounding adds 1 mm^2 / 12 of variance.
    expected = math.sqrt(sigma**2 + 1e-6 / 12)
    assert abs(error.std() / expected - 1.0) < 0.02
    assert abs(error.mean()) < 0.02 * sigma
    if sigma > 0.005:  # Roughly Gaussian (where the millimetre grid is fine enough to tell).
        assert abs(np.mean(np.abs(error) < sigma) - 0.683) < 0.02


def test_disparity_quantization_step():
    noise = quiet(disparity_step=0.125, baseline=0.075)
    depth = np.linspace(1.0, 4.0, 200_000, dtype=np.float32).reshape(400, 500)
    mm = apply_kinect_noise(depth, noise=noise, focal_px=FOCAL, rng=np.random.default_rng(0))
    z = mm.astype(float) / 1000.0
    scale = FOCAL * 0.075 / 0.125
    # Every level is a whole number of disparity steps (to the millimetre rounding).
    steps = scale / z
    np.testing.assert_allclose(steps, np.rint(steps), atol=scale * 0.0006 / 1.0**2)
    # Level spacing z^2 s / (f b) around 3 m; output within half a step of the input.
    levels = np.unique(mm[(mm > 2900) & (mm < 3100)]).astype(float) / 1000.0
    spacing = np.diff(levels)
    expected = levels[:-1] ** 2 * 0.125 / (FOCAL * 0.075)
    np.testing.assert_allclose(spacing, expected, rtol=0.02, atol=0.0011)
    assert 0.0275 < spacing.mean() < 0.0295
    half_step = np.maximum(z, depth) ** 2 * 0.125 / (FOCAL * 0.075) / 2 + 0.0006
    assert np.all(np.abs(z - depth) <= half_step)


def test_border_band_and_range():
    noise = quiet(axial_a=0.005, border_px=[8, 6, 4, 3], min_range=0.5, max_range=4.5)
    depth = plane(2.0, (60, 80))
    depth[30, 40] = 0.3  # Too close.
    depth[31, 41] = 5.0  # Too far.
    mm = apply_kinect_noise(depth, noise=noise, focal_px=FOCAL, rng=np.random.default_rng(2))
    assert not mm[:, :8].any() and not mm[:, -6:].any()
    assert not mm[:4].any() and not mm[-3:].any()
    inner = mm[4:-3, 8:-6].copy()
    assert inner[26, 32] == 0 and inner[27, 33] == 0
    inner[26, 32] = inner[27, 33] = 2000
    assert np.all(inner > 1900)


def test_holes_at_a_step_edge():
    depth = plane(2.0, (200, 200))
    depth[:, 100:] = 1.5
    noise = quiet(edge_jump=0.05, edge_hole_probability=1.0)
    mm = apply_kinect_noise(depth, noise=noise, focal_px=FOCAL, rng=np.random.default_rng(3))
    assert not mm[:, 99:101].any()
    assert np.all(mm[:, :98] == 2000) and np.all(mm[:, 102:] == 1500)
    half = apply_kinect_noise(
        depth,
        noise=dataclasses.replace(noise, edge_hole_probability=0.5),
        focal_px=FOCAL,
        rng=np.random.default_rng(3),
    )
    assert 0.4 < np.mean(half[:, 99:101] == 0) < 0.6
    # A smaller jump is no edge.
    depth[:, 100:] = 1.97
    mm = apply_kinect_noise(depth, noise=noise, focal_px=FOCAL, rng=np.random.default_rng(3))
    assert mm.all()


def test_dropouts_and_replay():
    noise = quiet(dropout_probability=0.01)
    first = apply_kinect_noise(
        plane(2.0), noise=noise, focal_px=FOCAL, rng=np.random.default_rng(4)
    )
    assert 0.008 < np.mean(first == 0) < 0.011
    again = apply_kinect_noise(
        plane(2.0), noise=noise, focal_px=FOCAL, rng=np.random.default_rng(4)
    )
    other = apply_kinect_noise(
        plane(2.0), noise=noise, focal_px=FOCAL, rng=np.random.default_rng(5)
    )
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)


def test_default_model_on_the_floor():
    """The cell's model at the floor (3.45 m): about 2 cm of noise on 3.8 cm levels."""
    mm = apply_kinect_noise(
        plane(3.45), noise=DepthNoise(), focal_px=FOCAL, rng=np.random.default_rng(6)
    )
    inner = mm[4:-4, 8:-8]
    valid = inner[inner > 0].astype(float) / 1000.0
    assert 0.99 < valid.size / inner.size < 0.999
    assert abs(valid.mean() - 3.45) < 0.002
    assert 0.019 < valid.std() < 0.025
    assert not mm[:, :8].any() and not mm[:4].any()


def random_pose(rng) -> RigidTransform:
    return RigidTransform(RollPitchYaw(rng.uniform(-np.pi, np.pi, 3)), rng.uniform(-3, 3, 3))


def test_projection_round_trip():
    rng = np.random.default_rng(7)
    K = np.array([[525.0, 0.0, 319.5], [0.0, 530.0, 239.5], [0.0, 0.0, 1.0]])
    X_WC = random_pose(rng)
    uv = rng.uniform([-100, -100], [740, 580], size=(500, 2))
    z = rng.uniform(0.2, 8.0, size=500)
    p_W = deproject_pixels(K, X_WC, uv, z)
    np.testing.assert_allclose(project_points(K, X_WC, p_W), uv, atol=1e-9)
    np.testing.assert_allclose(project_points(K, X_WC.GetAsMatrix4(), p_W), uv, atol=1e-9)
    # Depth is along the optical axis.
    p_C = (p_W - X_WC.translation()) @ X_WC.rotation().matrix()
    np.testing.assert_allclose(p_C[:, 2], z, atol=1e-9)
    # The optical axis meets the principal point; points behind the camera do not project.
    ahead = X_WC @ np.array([0.0, 0.0, 2.0])
    behind = X_WC @ np.array([0.1, 0.0, -2.0])
    uv = project_points(K, X_WC, np.array([ahead, behind]))
    np.testing.assert_allclose(uv[0], [319.5, 239.5], atol=1e-9)
    assert np.isnan(uv[1]).all()


def test_camera_axes_on_the_default_camera():
    """+u points along world +y and +v along world +x for the cell's overhead camera."""
    builder = DiagramBuilder()
    scene_graph = builder.AddSystem(SceneGraph())
    camera = add_depth_camera(
        builder, scene_graph, camera=default_camera(), noise=DepthNoise(), seed=0
    )
    np.testing.assert_allclose(camera.X_WC.translation(), [0.0, -1.0, 3.45], atol=1e-12)
    np.testing.assert_allclose(camera.K, [[525, 0, 319.5], [0, 525, 239.5], [0, 0, 1]])
    u0, v0 = project_points(camera.K, camera.X_WC, [[0.0, -1.0, 0.0]])[0]
    u1, v1 = project_points(camera.K, camera.X_WC, [[0.0, -0.9, 0.0]])[0]
    u2, v2 = project_points(camera.K, camera.X_WC, [[0.1, -1.0, 0.0]])[0]
    assert (u0, v0) == pytest.approx((319.5, 239.5))
    assert u1 - u0 == pytest.approx(525 * 0.1 / 3.45) and v1 == pytest.approx(v0)
    assert v2 - v0 == pytest.approx(525 * 0.1 / 3.45) and u2 == pytest.approx(u0)


def test_fov_config_and_renderer_reuse():
    config = default_camera()
    config.focal = CameraConfig.FovDegrees(y=45.0)
    config.center_x = None
    config.center_y = None
    config.name = "fov_camera"
    builder = DiagramBuilder()
    scene_graph = builder.AddSystem(SceneGraph())
    first = add_depth_camera(builder, scene_graph, camera=config, noise=DepthNoise(), seed=0)
    config.name = "second_camera"
    add_depth_camera(builder, scene_graph, camera=config, noise=DepthNoise(), seed=1)
    focal = 240.0 / math.tan(math.radians(22.5))
    np.testing.assert_allclose(first.K, [[focal, 0, 319.5], [0, focal, 239.5], [0, 0, 1]])
    assert scene_graph.HasRenderer(config.renderer_name)
    config.renderer_class = "RenderEngineGl"
    with pytest.raises(ValueError, match="RenderEngineGl"):
        add_depth_camera(builder, scene_graph, camera=config, noise=DepthNoise(), seed=0)


def test_model_ports_and_arguments():
    model = KinectDepthModel(
        width=64, height=48, focal_px=50.0, fps=30.0, noise=DepthNoise(), seed=3
    )
    inputs = [model.get_input_port(i).get_name() for i in range(model.num_input_ports())]
    outputs = [model.get_output_port(i).get_name() for i in range(model.num_output_ports())]
    assert inputs == ["depth_image_32f", "label_image"]
    assert outputs == ["depth_image_16u", "label_image", "frame_time"]
    assert model.period == pytest.approx(1 / 30) and model.frame_index(0.1) == 3
    context = model.CreateDefaultContext()
    assert model.GetOutputPort("frame_time").Eval(context)[0] == -np.inf
    assert not model.GetOutputPort("depth_image_16u").Eval(context).data.any()
    for bad in ({"fps": 0.0}, {"width": 0}, {"seed": -1}, {"focal_px": -1.0}):
        arguments = dict(width=64, height=48, focal_px=50.0, fps=30.0, noise=DepthNoise(), seed=3)
        arguments.update(bad)
        with pytest.raises(ValueError, match=next(iter(bad))):
            KinectDepthModel(**arguments)


def test_seed_is_a_context_parameter():
    """One built model runs trial after trial: the seed set in a Context picks the noise, the
    same seed replays it, the constructor's seed is the default."""
    model = KinectDepthModel(
        width=64, height=48, focal_px=50.0, fps=30.0, noise=DepthNoise(), seed=3
    )

    def first_frame(seed: int | None) -> np.ndarray:
        context = model.CreateDefaultContext()
        model.GetInputPort("depth_image_32f").FixValue(context, ImageDepth32F(64, 48, 2.0))
        model.GetInputPort("label_image").FixValue(context, ImageLabel16I(64, 48))
        if seed is not None:
            model.set_seed(context, seed)
            assert model.get_seed(context) == seed
        simulator = Simulator(model, context)
        simulator.AdvanceTo(0.0)
        return model.GetOutputPort("depth_image_16u").Eval(context).data[:, :, 0].copy()

    default = first_frame(None)
    assert model.get_seed(model.CreateDefaultContext()) == model.seed == 3
    assert default.any()
    np.testing.assert_array_equal(first_frame(3), default)
    np.testing.assert_array_equal(first_frame(7), first_frame(7))
    assert not np.array_equal(first_frame(7), first_frame(8))
    assert not np.array_equal(first_frame(7), default)
    with pytest.raises(ValueError, match="seed"):
        model.set_seed(model.CreateDefaultContext(), -1)


def test_another_error_model_replaces_the_kinect_model():
    """``errors`` is called in place of apply_kinect_noise with the frame's own generator
    (replayable from the seed and frame index); a model that returns the wrong image is
    refused with its shape and type named."""
    calls = []

    def errors(depth_m, focal_px, rng):
        calls.append((depth_m.shape, focal_px))
        return np.full(depth_m.shape, 1000 + int(rng.integers(0, 1000)), np.uint16)

    def frame(model, t: float) -> np.ndarray:
        context = model.CreateDefaultContext()
        model.GetInputPort("depth_image_32f").FixValue(context, ImageDepth32F(64, 48, 2.0))
        model.GetInputPort("label_image").FixValue(context, ImageLabel16I(64, 48))
        Simulator(model, context).AdvanceTo(t)
        return model.GetOutputPort("depth_image_16u").Eval(context).data[:, :, 0].copy()

    arguments = dict(width=64, height=48, focal_px=50.0, fps=30.0, noise=DepthNoise(), seed=3)
    model = KinectDepthModel(**arguments, errors=errors)
    assert model.errors is errors and KinectDepthModel(**arguments).errors is None
    first = frame(model, 0.0)
    assert calls == [((48, 64), 50.0)]
    expected = 1000 + int(np.random.default_rng([3, 0]).integers(0, 1000))
    np.testing.assert_array_equal(first, np.full((48, 64), expected, np.uint16))
    later = frame(model, 0.04)  # frames 0 and 1
    assert later[0, 0] == 1000 + int(np.random.default_rng([3, 1]).integers(0, 1000))
    with pytest.raises(ValueError, match="callable"):
        KinectDepthModel(**arguments, errors="kinect")
    wrong = KinectDepthModel(**arguments, errors=lambda d, f, rng: np.zeros(d.shape, np.float32))
    with pytest.raises(ValueError, match="float32 array of shape \\(48, 64\\)"):
        frame(wrong, 0.0)


HEAD_LABEL = 100
HEAD_XY = (0.05, -1.08)
HEAD_TOP = 1.75
HEAD_RADIUS = 0.11


def head_scene(noise: DepthNoise, *, simplify: bool = False, head_xy=HEAD_XY):
    """The cell camera over a floor and one anchored head sphere (top at 1.75 m)."""
    builder = DiagramBuilder()
    scene_graph = builder.AddSystem(SceneGraph())
    source = scene_graph.RegisterSource("test_scene")
    parts = [
        ("floor", Box(8.0, 8.0, 0.02), [0.0, 0.0, -0.01], 1),
        ("head", Sphere(HEAD_RADIUS), [*head_xy, HEAD_TOP - HEAD_RADIUS], HEAD_LABEL),
    ]
    for name, shape, position, label in parts:
        instance = GeometryInstance(RigidTransform(position), shape, name)
        properties = PerceptionProperties()
        properties.AddProperty("label", "id", RenderLabel(label))
        instance.set_perception_properties(properties)
        scene_graph.RegisterAnchoredGeometry(source, instance)
    if simplify:
        assert simplify_perception_geometry(scene_graph, [source]) == 1
    camera = add_depth_camera(builder, scene_graph, camera=default_camera(), noise=noise, seed=11)
    diagram = builder.Build()
    return diagram, camera


def capture(diagram, camera, t: float):
    simulator = Simulator(diagram)
    simulator.AdvanceTo(t)
    context = camera.model.GetMyContextFromRoot(simulator.get_context())
    depth = camera.model.GetOutputPort("depth_image_16u").Eval(context).data[:, :, 0].copy()
    labels = camera.model.GetOutputPort("label_image").Eval(context).data[:, :, 0].copy()
    frame_time = camera.model.GetOutputPort("frame_time").Eval(context)[0]
    return depth, labels, frame_time


def test_rendered_head_where_it_projects():
    diagram, camera = head_scene(DepthNoise(enabled=False))
    depth, labels, frame_time = capture(diagram, camera, 0.01)
    assert frame_time == 0.0
    p_head = np.array([*HEAD_XY, HEAD_TOP - HEAD_RADIUS])
    u, v = project_points(camera.K, camera.X_WC, p_head[None])[0]
    # The nearest surface of the head (its top: the camera looks straight down) is where the
    # top projects, within 2 px of where the centre projects (the head is 0.09 m off-axis).
    head = labels == HEAD_LABEL
    nearest = head & (depth <= depth[head].min() + 1)
    rows, cols = np.nonzero(nearest)
    u_top, v_top = project_points(camera.K, camera.X_WC, [[*HEAD_XY, HEAD_TOP]])[0]
    assert abs(cols.mean() - u_top) < 0.5 and abs(rows.mean() - v_top) < 0.5
    assert np.hypot(cols.mean() - u, rows.mean() - v) < 2.0
    assert depth[int(round(v)), int(round(u))] == pytest.approx((3.45 - HEAD_TOP) * 1000, abs=2)
    # The head covers its projected disc; the floor is at 3.45 m.
    expected_area = math.pi * (FOCAL * HEAD_RADIUS / (3.45 - HEAD_TOP + HEAD_RADIUS)) ** 2
    assert 0.9 < head.sum() / expected_area < 1.3
    assert depth[10, 10] == pytest.approx(3450, abs=1)


def test_images_follow_the_intrinsics_to_the_pixel():
    """A head on the optical axis is centred on the principal point (319.5, 239.5).

    RenderEngineVtk alone puts it at (319, 239); make_render_cameras compensates. If this
    fails after a Drake upgrade, revisit RENDER_PIXEL_OFFSET.
    """
    diagram, camera = head_scene(DepthNoise(enabled=False), head_xy=(0.0, -1.0))
    depth, labels, _ = capture(diagram, camera, 0.0)
    rows, cols = np.nonzero(labels == HEAD_LABEL)
    assert cols.mean() == pytest.approx(319.5, abs=0.02)
    assert rows.mean() == pytest.approx(239.5, abs=0.02)
    rows, cols = np.nonzero(depth == depth[depth > 0].min())
    assert cols.mean() == pytest.approx(319.5, abs=0.02)
    assert rows.mean() == pytest.approx(239.5, abs=0.02)


def test_noisy_frames_are_held_and_replayable():
    diagram, camera = head_scene(DepthNoise())
    depth, labels, frame_time = capture(diagram, camera, 0.01)
    p_head = np.array([*HEAD_XY, HEAD_TOP - HEAD_RADIUS])
    u, v = np.rint(project_points(camera.K, camera.X_WC, p_head[None])[0]).astype(int)
    assert labels[v, u] == HEAD_LABEL
    window = depth[v - 1 : v + 2, u - 1 : u + 2]
    assert np.median(window[window > 0]) == pytest.approx((3.45 - HEAD_TOP) * 1000, abs=25)
    assert not depth[:, :8].any()
    again, _, _ = capture(diagram, camera, 0.02)  # Still frame 0 (held until 1/30 s).
    np.testing.assert_array_equal(depth, again)
    later, _, later_time = capture(diagram, camera, 0.04)
    assert later_time == pytest.approx(1 / 30)
    assert not np.array_equal(depth, later)


def test_low_poly_shapes_render_like_the_true_ones():
    assert low_poly_shape(Box(1.0, 1.0, 1.0)) is None
    exact, exact_labels, _ = capture(*head_scene(DepthNoise(enabled=False)), 0.0)
    low, low_labels, _ = capture(*head_scene(DepthNoise(enabled=False), simplify=True), 0.0)
    head = exact_labels == HEAD_LABEL
    # Inscribed mesh: the silhouette shrinks by under a pixel, the surface by under 2 mm.
    assert 0.97 < (low_labels == HEAD_LABEL).sum() / head.sum() <= 1.0
    rows, cols = np.nonzero(head)
    radius_px = np.sqrt(head.sum() / np.pi)
    off_centre = np.hypot(rows - rows.mean(), cols - cols.mean()) / radius_px
    difference = low[rows, cols].astype(int) - exact[rows, cols].astype(int)
    # Facets lie up to 1.8 % of the radius (2 mm) inside; more along grazing rays.
    assert -1 <= difference[off_centre < 0.6].min() and difference[off_centre < 0.6].max() <= 3
    assert np.abs(difference[off_centre < 0.9]).max() <= 8
