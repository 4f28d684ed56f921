"""Head position estimation: deprojection, the sphere-centre construction on an analytically
rendered head, the robust depth read, and the PositionEstimator's slots and fallbacks."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.sensors import ImageDepth16U

from barrierless.scenario import PerceptionConfig, default_camera
from barrierless.systems.operators import STATE_SIZE
from barrierless.systems.position_estimator import (
    EMPTY_SLOT,
    NOMINAL_HEIGHT,
    PositionEstimator,
    assign_slots,
    deproject,
    head_centre_from_surface,
    project,
    robust_head_depth,
)

PERIOD = 1.0 / 32.0
WIDTH, HEIGHT = 640, 480
FLOOR_MM = 3450  # the default camera is 3.45 m above the floor, looking straight down


def _camera():
    config = default_camera()
    cx, cy = config.principal_point()
    K = np.array([[config.focal_x(), 0.0, cx], [0.0, config.focal_y(), cy], [0.0, 0.0, 1.0]])
    return K, config.X_PB.GetDeterministicValue()


def _render_heads(K, X_WC, centres_W, radius):
    """Depth image (mm) of spheres over the floor: exact ray-sphere intersection per pixel."""
    u, v = np.meshgrid(np.arange(WIDTH, dtype=float), np.arange(HEIGHT, dtype=float))
    rays_C = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    depth = np.full((HEIGHT, WIDTH), float(FLOOR_MM) / 1000.0)
    X_CW = X_WC.inverse()
    for centre_W in centres_W:
        c = X_CW.multiply(np.asarray(centre_W, dtype=float))
        a = np.sum(rays_C * rays_C, axis=-1)
        b = -2.0 * rays_C @ c
        discriminant = b * b - 4.0 * a * (c @ c - radius**2)
        hit = discriminant >= 0
        t = (-b - np.sqrt(np.where(hit, discriminant, 0.0))) / (2.0 * a)  # z, as rays_C z = 1
        depth = np.where(hit & (t < depth), t, depth)
    return np.round(depth * 1000.0).astype(np.uint16)


def _image(depth_mm):
    image = ImageDepth16U(depth_mm.shape[1], depth_mm.shape[0])
    image.mutable_data[:, :, 0] = depth_mm
    return image


def test_deproject_project_round_trip():
    rng = np.random.default_rng(3)
    K = np.array([[525.0, 0.0, 319.5], [0.0, 530.0, 239.5], [0.0, 0.0, 1.0]])
    X_RC = RigidTransform(RollPitchYaw(3.0, 0.2, 1.4), [0.3, -1.0, 3.45])
    for _ in range(100):
        u, v = rng.uniform([0, 0], [WIDTH, HEIGHT])
        z = rng.uniform(0.3, 5.0)
        p_R = deproject(K, X_RC, u, v, z)
        assert np.allclose(project(K, X_RC, p_R), (u, v), atol=1e-9, rtol=0)
        p_C = X_RC.inverse().multiply(p_R)
        assert p_C[2] == pytest.approx(z, abs=1e-12)  # depth is along the optical axis


def test_head_centre_recovers_an_off_axis_sphere_where_the_naive_read_does_not():
    K, X_WC = _camera()
    radius = 0.11
    # 0.3 m across and 0.6 m along the image from the optical axis: 20 degrees off vertical.
    centre_W = np.array([0.3, -1.6, 1.75 - radius])
    depth_mm = _render_heads(K, X_WC, [centre_W], radius)
    u, v = project(K, X_WC, centre_W)
    z = robust_head_depth(depth_mm, u, v, radius_px=16)
    p_surface_W = deproject(K, X_WC, u, v, z)
    p_head_W = head_centre_from_surface(p_surface_W, X_WC.translation(), radius)
    error_xy = np.linalg.norm(p_head_W[:2] - centre_W[:2])
    naive_error_xy = np.linalg.norm(p_surface_W[:2] - centre_W[:2])
    assert error_xy < 0.01
    assert naive_error_xy > 0.03  # "top of the head straight above the centre"
    assert p_head_W[2] + radius == pytest.approx(1.75, abs=0.01)


def test_robust_head_depth_ignores_holes_and_outliers():
    rng = np.random.default_rng(5)
    depth_mm = np.full((HEIGHT, WIDTH), 1700, dtype=np.uint16)
    window = (slice(224, 257), slice(304, 337))  # the 33 x 33 box around (320, 240)
    patch = depth_mm[window]
    patch[rng.random(patch.shape) < 0.3] = 0  # 30 % holes
    # Scattered near outliers (speckle), about 6 % of the valid pixels, all nearer than the head.
    valid = np.argwhere(patch > 0)
    picked = valid[rng.choice(len(valid), size=40, replace=False)]
    patch[picked[:, 0], picked[:, 1]] = rng.integers(200, 1200, size=40)
    assert robust_head_depth(depth_mm, 320.0, 240.0, radius_px=16) == pytest.approx(1.7, abs=0.003)
    # Even the minimum of the kept depths is the head, not the speckle.
    z_min = robust_head_depth(depth_mm, 320.0, 240.0, radius_px=16, percentile=0.0)
    assert z_min == pytest.approx(1.7, abs=0.003)
    # Half head, half floor: the nearest surface is the head.
    split = np.full((HEIGHT, WIDTH), FLOOR_MM, dtype=np.uint16)
    split[:, :320] = 1700
    assert robust_head_depth(split, 320.0, 240.0, radius_px=16) == pytest.approx(1.7, abs=0.001)


def test_robust_head_depth_returns_none_without_enough_depth():
    assert robust_head_depth(np.zeros((HEIGHT, WIDTH), np.uint16), 320, 240, radius_px=16) is None
    flat = np.full((HEIGHT, WIDTH), 1700, dtype=np.uint16)
    assert robust_head_depth(flat, -6.0, -6.0, radius_px=16) is None  # mostly off the image
    assert robust_head_depth(flat, -40.0, 240.0, radius_px=16) is None  # entirely off
    assert robust_head_depth(flat, 3.0, 240.0, radius_px=16) == pytest.approx(1.7)  # clipped
    with pytest.raises(ValueError, match="radius_px=0"):
        robust_head_depth(flat, 3.0, 240.0, radius_px=0)


def test_assign_slots_keeps_slots_while_tracks_live():
    slots = assign_slots(np.full(3, EMPTY_SLOT), [3, 5])
    assert slots.tolist() == [3, 5, EMPTY_SLOT]
    slots = assign_slots(slots, [5, 7, 8])
    assert slots.tolist() == [7, 5, 8]
    assert assign_slots(slots, [5, 7, 8, 9]).tolist() == [7, 5, 8]  # no free slot for 9


def _estimator(max_operators=3):
    K, X_WC = _camera()
    perception = PerceptionConfig()
    estimator = PositionEstimator(
        K=K,
        X_RC=X_WC,
        head_radius=perception.head_radius,
        max_operators=max_operators,
        period=PERIOD,
    )
    return estimator, K, X_WC, perception.head_radius


def test_estimator_fills_slots_stably_and_keeps_predicted_and_depthless_tracks():
    estimator, K, X_WC, radius = _estimator()
    assert estimator.depth_window_px == 16
    assert [estimator.get_input_port(i).get_name() for i in range(2)] == [
        "tracks",
        "depth_image_16u",
    ]
    assert estimator.GetOutputPort("operator_states").size() == 3 * STATE_SIZE
    heads_W = {
        3: np.array([0.3, -1.6, 1.80 - radius]),
        5: np.array([-0.2, -0.7, 1.60 - radius]),
        7: np.array([0.1, -1.2, 1.90 - radius]),
    }
    pixels = {i: project(K, X_WC, p) for i, p in heads_W.items()}
    depth_mm = _render_heads(K, X_WC, heads_W.values(), radius)

    def tracks(rows):
        return np.array([[i, *pixels[i], 0.0, 0.0, predicted] for i, predicted in rows])

    simulator = Simulator(estimator)
    context = simulator.get_mutable_context()
    estimator.GetInputPort("depth_image_16u").FixValue(context, _image(depth_mm))
    tracks_port = estimator.GetInputPort("tracks")
    states_port = estimator.GetOutputPort("operator_states")
    estimates_port = estimator.GetOutputPort("estimates")

    def advance(frame, rows):
        tracks_port.FixValue(context, tracks(rows))
        simulator.AdvanceTo((frame + 0.5) * PERIOD)
        return states_port.Eval(context).reshape(-1, STATE_SIZE), estimates_port.Eval(context)

    states, estimates = advance(0, [(3, 0), (5, 0)])
    for slot, i in enumerate((3, 5)):
        np.testing.assert_allclose(states[slot, :2], heads_W[i][:2], atol=0.01)
        assert states[slot, 2] == pytest.approx(heads_W[i][2] + radius, abs=0.01)
        assert states[slot, 3] == 1.0
    np.testing.assert_array_equal(states[2], np.zeros(STATE_SIZE))
    assert estimates.shape == (2, 7) and estimates[:, 0].tolist() == [3.0, 5.0]

    # Track 3 ends, 7 starts: 5 keeps slot 1 (sorting by id would move it to slot 0).
    states, estimates = advance(1, [(5, 0), (7, 0)])
    np.testing.assert_allclose(states[0, :2], heads_W[7][:2], atol=0.01)
    np.testing.assert_allclose(states[1, :2], heads_W[5][:2], atol=0.01)
    np.testing.assert_array_equal(states[2], np.zeros(STATE_SIZE))

    # Track 5 coasts (predicted) over a depth hole: still present, its last measured height.
    holed = depth_mm.copy()
    u5, v5 = pixels[5]
    holed[int(v5) - 30 : int(v5) + 30, int(u5) - 30 : int(u5) + 30] = 0
    estimator.GetInputPort("depth_image_16u").FixValue(context, _image(holed))
    states, estimates = advance(2, [(5, 1), (7, 0)])
    assert states[1, 3] == 1.0
    assert states[1, 2] == pytest.approx(1.60, abs=0.01)
    np.testing.assert_allclose(states[1, :2], heads_W[5][:2], atol=0.01)
    row5 = estimates[estimates[:, 0] == 5][0]
    assert row5[4] == 1.0 and row5[5:7] == pytest.approx(pixels[5])

    # A new track over the hole, never measured: present at the nominal height.
    pixels[9] = pixels[5]
    states, estimates = advance(3, [(7, 0), (9, 0)])
    assert states[1, 3] == 1.0 and states[1, 2] == pytest.approx(NOMINAL_HEIGHT)
    assert estimator.get_memory(context).slot_ids.tolist() == [7, 9, EMPTY_SLOT]
    # The nominal height misplaces it by (1.70 - 1.60) tan(20 deg) at most.
    assert np.linalg.norm(states[1, :2] - heads_W[5][:2]) < 0.05


def test_estimator_rejects_bad_arguments():
    K, X_WC = _camera()
    with pytest.raises(ValueError, match="head_radius=0"):
        PositionEstimator(K=K, X_RC=X_WC, head_radius=0, max_operators=2, period=PERIOD)
    with pytest.raises(ValueError, match="K must be"):
        PositionEstimator(K=np.eye(2), X_RC=X_WC, head_radius=0.1, max_operators=2, period=PERIOD)


def test_estimator_before_the_first_image_keeps_tracks_present():
    estimator, K, X_WC, radius = _estimator(max_operators=2)
    context = estimator.CreateDefaultContext()
    estimator.GetInputPort("depth_image_16u").FixValue(context, ImageDepth16U())  # 0 x 0
    estimator.GetInputPort("tracks").FixValue(context, np.array([[4, 320.0, 240.0, 0, 0, 0]]))
    states = estimator.GetOutputPort("operator_states").Eval(context).reshape(-1, STATE_SIZE)
    # Straight below the camera (the principal point), at the nominal height.
    np.testing.assert_allclose(states[0], [0.0, -1.0, NOMINAL_HEIGHT, 1.0], atol=2e-3)
    np.testing.assert_array_equal(states[1], np.zeros(STATE_SIZE))
