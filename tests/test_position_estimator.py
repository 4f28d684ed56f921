"""Head position estimation: deprojection, the sphere-centre construction on an analytically
rendered head, the robust depth read, and the PositionEstimator's slots and fallbacks."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.sensors import ImageDepth16U

from barrierless.scenario import DepthNoise, PerceptionConfig, default_camera
from barrierless.systems.depth_noise import apply_kinect_noise
from barrierless.systems.head_geometry import (
    deproject,
    fit_head_centre,
    head_centre_range,
    head_silhouette_radius,
    project,
)
from barrierless.systems.operators import STATE_SIZE
from barrierless.systems.position_estimator import (
    EMPTY_SLOT,
    NOMINAL_HEIGHT,
    PositionEstimator,
    assign_slots,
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


def _centre_from_range(K, X_WC, u, v, t):
    ray_C = np.linalg.solve(K, np.array([u, v, 1.0]))
    return X_WC.multiply(t * ray_C / np.linalg.norm(ray_C))


def test_head_centre_range_recovers_off_axis_spheres_where_single_depth_reads_do_not():
    K, X_WC = _camera()
    radius = 0.11
    rows, cols = np.mgrid[0:HEIGHT, 0:WIDTH]
    single_read_errors, naive_errors = [], []
    # Under the camera, 20 and 35 degrees off the vertical, and at the image corners.
    for centre_xy in [(0.0, -1.0), (0.3, -1.6), (0.7, -2.1), (-0.6, -0.15), (0.75, -0.1)]:
        centre_W = np.array([*centre_xy, 1.75 - radius])
        depth_mm = _render_heads(K, X_WC, [centre_W], radius)
        u, v = project(K, X_WC, centre_W)
        t = head_centre_range(depth_mm, K, u, v, head_radius=radius, radius_px=16)
        p_head_W = _centre_from_range(K, X_WC, u, v, t)
        assert np.linalg.norm(p_head_W[:2] - centre_W[:2]) < 0.001
        assert p_head_W[2] == pytest.approx(centre_W[2], abs=0.001)
        # The reads this replaces: the 10th-percentile depth of the disc taken as the surface
        # on the centre ray with the centre one radius beyond it, and the surface point's x, y
        # taken as the position ("the top of the head straight above the centre").
        ray_C = np.linalg.solve(K, np.array([u, v, 1.0]))
        disc = (rows - v) ** 2 + (cols - u) ** 2 <= 16**2
        p_surface_W = X_WC.multiply(np.percentile(depth_mm[disc], 10.0) / 1000.0 * ray_C)
        direction_W = X_WC.rotation().multiply(ray_C / np.linalg.norm(ray_C))
        single_read = p_surface_W + radius * direction_W
        single_read_errors.append(np.linalg.norm(single_read[:2] - centre_W[:2]))
        naive_errors.append(np.linalg.norm(p_surface_W[:2] - centre_W[:2]))
    assert max(single_read_errors) > 0.006
    assert max(naive_errors) > 0.05


def test_head_centre_range_ignores_holes_outliers_and_the_floor():
    rng = np.random.default_rng(5)
    K, X_WC = _camera()
    radius = 0.11
    centre_W = np.array([0.2, -1.4, 1.80 - radius])
    clean = _render_heads(K, X_WC, [centre_W], radius)
    u, v = project(K, X_WC, centre_W)
    t_clean = head_centre_range(clean, K, u, v, head_radius=radius, radius_px=16)
    iu, iv = int(round(u)), int(round(v))
    noisy = clean.copy()
    patch = noisy[iv - 16 : iv + 17, iu - 16 : iu + 17]
    patch[rng.random(patch.shape) < 0.3] = 0  # 30 % holes
    valid = np.argwhere(patch > 0)
    picked = valid[rng.choice(len(valid), size=40, replace=False)]
    patch[picked[:, 0], picked[:, 1]] = rng.integers(200, 1200, size=40)  # near speckle
    t = head_centre_range(noisy, K, u, v, head_radius=radius, radius_px=16)
    assert t == pytest.approx(t_clean, abs=0.002)
    # A third of the disc sees the floor (a head at the edge of a window): still the head.
    floor_side = clean.copy()
    floor_side[iv - 16 : iv + 17, iu + 6 : iu + 17] = FLOOR_MM
    t = head_centre_range(floor_side, K, u, v, head_radius=radius, radius_px=16)
    assert t == pytest.approx(t_clean, abs=0.003)


def test_fit_head_centre_corrects_an_offset_detector_pixel_on_noisy_depth():
    # Kinect-like depth of heads all over the view; the detector's pixel 1.5 px off the true
    # centre's projection (5 mm at head height): the centre on that pixel's ray inherits the
    # offset, the sphere fitted to the head's surface does not.
    rng = np.random.default_rng(11)
    K, X_WC = _camera()
    radius = 0.11
    ray_errors, fit_errors = [], []
    for _ in range(12):
        centre_W = np.array([*rng.uniform([-0.7, -2.0], [0.7, -0.1]), rng.uniform(1.5, 1.95)])
        centre_W[2] -= radius
        exact = _render_heads(K, X_WC, [centre_W], radius).astype(float) / 1000.0
        depth_mm = apply_kinect_noise(
            exact, noise=DepthNoise(border_px=[0, 0, 0, 0]), focal_px=K[0, 0], rng=rng
        )
        angle = rng.uniform(0, 2 * np.pi)
        u, v = np.add(project(K, X_WC, centre_W), 1.5 * np.array([np.cos(angle), np.sin(angle)]))
        t = head_centre_range(depth_mm, K, u, v, head_radius=radius, radius_px=16)
        ray_errors.append(np.linalg.norm(_centre_from_range(K, X_WC, u, v, t)[:2] - centre_W[:2]))
        p_head_C = fit_head_centre(depth_mm, K, u, v, head_radius=radius, range_m=t)
        fit_errors.append(np.linalg.norm(X_WC.multiply(p_head_C)[:2] - centre_W[:2]))
    assert min(ray_errors) > 0.003
    assert max(fit_errors) < 0.002


def test_fit_head_centre_recovers_a_pixel_centimetres_off_and_refuses_beyond_its_limits():
    K, X_WC = _camera()
    radius = 0.11
    centre_W = np.array([0.2, -1.3, 1.75 - radius])
    depth_mm = _render_heads(K, X_WC, [centre_W], radius)
    u, v = project(K, X_WC, centre_W + [0.03, 0.0, 0.0])  # 3 cm beside the head centre
    t = head_centre_range(depth_mm, K, u, v, head_radius=radius, radius_px=16)
    p_head_C = fit_head_centre(depth_mm, K, u, v, head_radius=radius, range_m=t)
    assert np.linalg.norm(X_WC.multiply(p_head_C) - centre_W) < 0.0005
    # The same fit, allowed to move the centre 2 cm at most, is refused.
    assert (
        fit_head_centre(depth_mm, K, u, v, head_radius=radius, range_m=t, max_shift_m=0.02) is None
    )
    # 8 cm beside the head centre, too little of the disc lies on the head: refused.
    u, v = project(K, X_WC, centre_W + [0.08, 0.0, 0.0])
    assert fit_head_centre(depth_mm, K, u, v, head_radius=radius, range_m=1.8) is None
    no_depth = np.zeros((HEIGHT, WIDTH), np.uint16)
    assert fit_head_centre(no_depth, K, 320, 240, head_radius=radius, range_m=1.7) is None
    with pytest.raises(ValueError, match="range_m"):
        fit_head_centre(no_depth, K, 320.0, 240.0, head_radius=radius, range_m=0.05)


@pytest.mark.parametrize("true_radius", [0.095, 0.11, 0.125])
def test_sphere_estimator_measures_the_head_radius_and_places_heads_of_any_size(true_radius):
    # The sphere head model (the reference): heads smaller and larger than the assumed 0.11 m,
    # Kinect noise, the detector's pixel a pixel off: the outline gives the radius to a few
    # millimetres, and the estimate stays within 2.5 mm; the sphere fitted with the assumed
    # radius alone is off by more off-axis.
    rng = np.random.default_rng(int(true_radius * 1000))
    estimator, K, X_WC, assumed = _estimator(max_operators=1, head_model="sphere")
    worst, worst_assumed = 0.0, 0.0
    for centre_xy in [(0.3, -1.6), (0.7, -2.0), (-0.6, -0.3), (0.0, -1.0)]:
        centre_W = np.array([*centre_xy, 1.75 - true_radius])
        exact = _render_heads(K, X_WC, [centre_W], true_radius).astype(float) / 1000.0
        depth_mm = apply_kinect_noise(
            exact, noise=DepthNoise(border_px=[0, 0, 0, 0]), focal_px=K[0, 0], rng=rng
        )
        u, v = np.add(project(K, X_WC, centre_W), [0.7, -0.7])
        t = head_centre_range(depth_mm, K, u, v, head_radius=assumed, radius_px=16)
        on_ray = _centre_from_range(K, X_WC, u, v, t)
        radius = head_silhouette_radius(
            depth_mm, K, X_WC.inverse().multiply(on_ray), head_radius=assumed
        )
        assert radius == pytest.approx(true_radius, abs=0.003)
        p_head_W, height, measured = estimator.estimate_track(depth_mm, u, v, False, None)
        assert measured and height == pytest.approx(1.75, abs=0.005)
        worst = max(worst, np.linalg.norm(p_head_W[:2] - centre_W[:2]))
        fitted = fit_head_centre(depth_mm, K, u, v, head_radius=assumed, range_m=t)
        worst_assumed = max(worst_assumed, np.linalg.norm(X_WC.multiply(fitted)[:2] - centre_W[:2]))
    assert worst < 0.0025
    if abs(true_radius - assumed) > 0.01:
        assert worst_assumed > 0.004


def test_head_silhouette_radius_needs_an_outline():
    K, X_WC = _camera()
    centre_C = np.array([0.0, 0.0, 1.7])
    flat = np.full((HEIGHT, WIDTH), 1590, dtype=np.uint16)  # a surface, no head standing out
    assert head_silhouette_radius(flat, K, centre_C, head_radius=0.11) is None
    no_depth = np.zeros((HEIGHT, WIDTH), np.uint16)
    assert head_silhouette_radius(no_depth, K, centre_C, head_radius=0.11) is None
    # A 0.2 m "head" (a ball, say) lies outside the accepted radii.
    centre_W = np.array([0.0, -1.0, 1.3])
    ball = _render_heads(K, X_WC, [centre_W], 0.2)
    ball_C = X_WC.inverse().multiply(centre_W)
    assert head_silhouette_radius(ball, K, ball_C, head_radius=0.11) is None
    with pytest.raises(ValueError, match="radius_range"):
        head_silhouette_radius(flat, K, centre_C, head_radius=0.11, radius_range=(0.2, 0.1))


def test_head_centre_range_returns_none_without_enough_depth():
    K, _ = _camera()
    kwargs = dict(head_radius=0.11, radius_px=16)
    assert head_centre_range(np.zeros((HEIGHT, WIDTH), np.uint16), K, 320, 240, **kwargs) is None
    flat = np.full((HEIGHT, WIDTH), 1700, dtype=np.uint16)
    assert head_centre_range(flat, K, -6.0, -6.0, **kwargs) is None  # mostly off the image
    assert head_centre_range(flat, K, -40.0, 240.0, **kwargs) is None  # entirely off
    assert head_centre_range(flat, K, float("nan"), 240.0, **kwargs) is None
    assert head_centre_range(flat, K, 3.0, 240.0, **kwargs) is not None  # clipped, enough left
    with pytest.raises(ValueError, match="radius_px=0"):
        head_centre_range(flat, K, 3.0, 240.0, head_radius=0.11, radius_px=0)
    with pytest.raises(ValueError, match="head_radius=0"):
        head_centre_range(flat, K, 3.0, 240.0, head_radius=0, radius_px=16)


def test_assign_slots_keeps_slots_while_tracks_live():
    slots = assign_slots(np.full(3, EMPTY_SLOT), [3, 5])
    assert slots.tolist() == [3, 5, EMPTY_SLOT]
    slots = assign_slots(slots, [5, 7, 8])
    assert slots.tolist() == [7, 5, 8]
    assert assign_slots(slots, [5, 7, 8, 9]).tolist() == [7, 5, 8]  # no free slot for 9


def _estimator(max_operators=3, head_model="ellipsoid"):
    K, X_WC = _camera()
    perception = PerceptionConfig()
    estimator = PositionEstimator(
        K=K,
        X_RC=X_WC,
        head_radius=perception.head_radius,
        max_operators=max_operators,
        period=PERIOD,
        head_model=head_model,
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


def test_head_shape_rule_reports_heads_and_not_a_flat_top():
    """``head_shape_hits``: a track is reported once that many of its frames fitted an upright
    head (or gave no depth at all); a box's flat top at chest height never does. Off (0), every
    track is reported at once, as before."""
    K, X_WC = _camera()
    radius = PerceptionConfig().head_radius
    head_W = np.array([0.3, -1.5, 1.75 - radius])
    depth_mm = _render_heads(K, X_WC, [head_W], radius)
    box_uv = project(K, X_WC, np.array([-0.4, -1.0, 1.3]))
    u0, v0 = np.round(box_uv).astype(int)
    depth_mm[v0 - 25 : v0 + 25, u0 - 25 : u0 + 25] = FLOOR_MM - 1300  # a 0.3 m box top
    hole_uv = project(K, X_WC, np.array([0.6, -0.6, 1.7]))
    h0, w0 = np.round(hole_uv).astype(int)
    depth_mm[w0 - 30 : w0 + 30, h0 - 30 : h0 + 30] = 0  # no depth at all there
    tracks = np.array(
        [
            [1, *project(K, X_WC, head_W), 0.0, 0.0, 0.0],
            [2, *box_uv, 0.0, 0.0, 0.0],
            [3, *hole_uv, 0.0, 0.0, 0.0],
        ]
    )
    reported = {}
    for hits in (0, 2):
        estimator = PositionEstimator(
            K=K,
            X_RC=X_WC,
            head_radius=radius,
            max_operators=3,
            period=PERIOD,
            head_shape_hits=hits,
        )
        memory, frames = estimator.initial_memory(), []
        for _ in range(4):
            estimates, states, memory = estimator.estimate_frame(tracks, depth_mm, memory)
            frames.append(sorted(estimates[:, 0].astype(int).tolist()))
            assert int(states.reshape(-1, STATE_SIZE)[:, 3].sum()) == len(frames[-1])
        reported[hits] = frames
    assert reported[0] == [[1, 2, 3]] * 4
    assert reported[2] == [[], [1, 3], [1, 3], [1, 3]]
    # The count is per live track: a track SORT no longer reports is forgotten.
    _, _, memory = estimator.estimate_frame(tracks[:1], depth_mm, memory)
    assert memory.head_shapes == {1: 2}
    with pytest.raises(ValueError, match="head_shape_hits"):
        PositionEstimator(
            K=K,
            X_RC=X_WC,
            head_radius=radius,
            max_operators=3,
            period=PERIOD,
            head_model="sphere",
            head_shape_hits=1,
        )


def test_head_shape_rule_counts_fits_from_the_track_pixel_only():
    """With the head-shape rule the fit runs from one start (the further starts turn refused
    fits into accepted ones, which the rule would count): the lagging pixel that one start
    refuses (tests/test_head_ellipsoid.py) is not reported in its first frame, as it would be
    with the further starts."""
    from test_head_ellipsoid import _camera as ellipsoid_camera
    from test_head_ellipsoid import lagging_heads

    from barrierless.systems.head_ellipsoid import EllipsoidFitParams

    K, X_WC = ellipsoid_camera()
    shaped = {"default": [], "more starts": []}
    for _, depth_mm, uv in lagging_heads():
        tracks = np.array([[1, *uv, 0.0, 0.0, 0.0]])
        for name, params in (("default", None), ("more starts", EllipsoidFitParams())):
            estimator = PositionEstimator(
                K=K,
                X_RC=X_WC,
                head_radius=0.11,
                max_operators=1,
                period=PERIOD,
                head_shape_hits=1,
                ellipsoid_params=params,
            )
            estimates, _, _ = estimator.estimate_frame(tracks, depth_mm, estimator.initial_memory())
            shaped[name].append(len(estimates))
    assert sum(shaped["more starts"]) == 30
    assert sum(shaped["default"]) == 29
