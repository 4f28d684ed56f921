"""The ellipsoid head model: all heads of a frame fitted at once, on analytically rendered
upright ellipsoids (adult proportions, any yaw) and spheres with the cell's Kinect noise, against
the sphere model it replaced."""

import dataclasses

import numpy as np
import pytest
from pydrake.math import RigidTransform

from barrierless.scenario import DepthNoise, default_camera
from barrierless.systems.depth_noise import apply_kinect_noise
from barrierless.systems.head_ellipsoid import EllipsoidFitParams, fit_head_ellipsoids
from barrierless.systems.head_geometry import project
from barrierless.systems.position_estimator import PositionEstimator

WIDTH, HEIGHT = 640, 480
FLOOR_M = 3.45
NOISE = DepthNoise(border_px=[0, 0, 0, 0])


def _camera():
    config = default_camera()
    cx, cy = config.principal_point()
    K = np.array([[config.focal_x(), 0.0, cx], [0.0, config.focal_y(), cy], [0.0, 0.0, 1.0]])
    return K, config.X_PB.GetDeterministicValue()


def render_ellipsoids(K, X_WC: RigidTransform, heads) -> np.ndarray:
    """Depth (m, along the optical axis) of upright ellipsoids over the floor, by exact
    ray-ellipsoid intersection. heads: (centre_W, (a, b, h) semi-axes, yaw) per head."""
    u, v = np.meshgrid(np.arange(WIDTH, dtype=float), np.arange(HEIGHT, dtype=float))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    depth = np.full((HEIGHT, WIDTH), FLOOR_M)
    X_CW = X_WC.inverse()
    R_CW = X_CW.rotation().matrix()
    for centre_W, axes, yaw in heads:
        c, s = np.cos(yaw), np.sin(yaw)
        R_yaw = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        A = R_CW @ R_yaw @ np.diag(1.0 / np.square(axes)) @ R_yaw.T @ R_CW.T
        centre_C = X_CW.multiply(np.asarray(centre_W, dtype=float))
        a = np.einsum("...i,ij,...j->...", rays, A, rays)
        b = -2.0 * rays @ (A @ centre_C)
        discriminant = b * b - 4.0 * a * (centre_C @ A @ centre_C - 1.0)
        hit = discriminant >= 0
        t = (-b - np.sqrt(np.where(hit, discriminant, 0.0))) / (2.0 * a)
        depth = np.where(hit & (t < depth), t, depth)
    return depth


def _adult_head(rng, xy):
    """An adult head (breadth 0.14-0.16 m, length 0.19-0.21 m, height 0.23 m) at any yaw,
    its crown 1.50-1.95 m above the floor."""
    axes = np.array([rng.uniform(0.07, 0.08), rng.uniform(0.095, 0.105), 0.115])
    crown = rng.uniform(1.50, 1.95)
    return np.array([*xy, crown - axes[2]]), axes, rng.uniform(0.0, np.pi)


def _estimator(head_model):
    K, X_WC = _camera()
    return PositionEstimator(
        K=K, X_RC=X_WC, head_radius=0.11, max_operators=5, period=1 / 32, head_model=head_model
    )


def test_ellipsoid_heads_centre_within_a_centimetre_where_the_sphere_model_is_not():
    rng = np.random.default_rng(8)
    K, X_WC = _camera()
    ellipsoid, sphere = _estimator("ellipsoid"), _estimator("sphere")
    errors = {"ellipsoid": [], "sphere": [], "crown": [], "sphere horizontal": []}
    for _ in range(24):
        centre_W, axes, yaw = _adult_head(rng, rng.uniform([-0.7, -2.0], [0.7, -0.1]))
        exact = render_ellipsoids(K, X_WC, [(centre_W, axes, yaw)])
        depth_mm = apply_kinect_noise(exact, noise=NOISE, focal_px=K[0, 0], rng=rng)
        u, v = np.add(project(K, X_WC, centre_W), rng.normal(0.0, 0.7, size=2))
        p_head, height, measured = ellipsoid.estimate_track(depth_mm, u, v, False, None)
        assert measured
        errors["ellipsoid"].append(np.linalg.norm(p_head - centre_W))
        errors["crown"].append(abs(height - (centre_W[2] + axes[2])))
        p_sphere, _, _ = sphere.estimate_track(depth_mm, u, v, False, None)
        errors["sphere horizontal"].append(np.linalg.norm(p_sphere[:2] - centre_W[:2]))
    assert max(errors["ellipsoid"]) < 0.01
    assert max(errors["crown"]) < 0.005
    # The sphere model puts a sphere's centre under a narrower, more curved top: centimetres.
    assert max(errors["sphere horizontal"]) > 0.01


@pytest.mark.parametrize("radius", [0.095, 0.11, 0.125])
def test_ellipsoid_model_places_spheres_as_well_as_the_sphere_model(radius):
    # On spheres (what the sphere model assumes) the ellipsoid model's horizontal error is as
    # small on average; its worst case, 35 degrees off the vertical, is up to ~1 mm larger.
    rng = np.random.default_rng(int(radius * 1000))
    K, X_WC = _camera()
    models = {m: _estimator(m) for m in ("ellipsoid", "sphere")}
    errors = {m: [] for m in models}
    for _ in range(30):
        centre_W = np.array([*rng.uniform([-0.7, -2.0], [0.7, -0.1]), 0.0])
        centre_W[2] = rng.uniform(1.50, 1.95) - radius
        exact = render_ellipsoids(K, X_WC, [(centre_W, np.full(3, radius), 0.0)])
        depth_mm = apply_kinect_noise(exact, noise=NOISE, focal_px=K[0, 0], rng=rng)
        u, v = np.add(project(K, X_WC, centre_W), rng.normal(0.0, 0.7, size=2))
        for name, estimator in models.items():
            p_head, height, measured = estimator.estimate_track(depth_mm, u, v, False, None)
            assert measured and height == pytest.approx(centre_W[2] + radius, abs=0.005)
            errors[name].append(np.linalg.norm(p_head[:2] - centre_W[:2]))
    assert np.mean(errors["ellipsoid"]) <= np.mean(errors["sphere"]) + 0.0002
    assert max(errors["ellipsoid"]) < 0.0035


def test_one_batched_fit_equals_the_fits_one_head_at_a_time():
    rng = np.random.default_rng(3)
    K, X_WC = _camera()
    spots = [(-0.45, -0.75), (0.45, -0.75), (-0.45, -1.30), (0.45, -1.30), (0.0, -1.75)]
    heads = [_adult_head(rng, xy) for xy in spots]
    depth_mm = apply_kinect_noise(
        render_ellipsoids(K, X_WC, heads), noise=NOISE, focal_px=K[0, 0], rng=rng
    )
    pixels = np.array([project(K, X_WC, centre) for centre, _, _ in heads])
    together = fit_head_ellipsoids(depth_mm, K, X_WC, pixels)
    assert together.fitted.all()
    for i, (centre_W, axes, _) in enumerate(heads):
        alone = fit_head_ellipsoids(depth_mm, K, X_WC, pixels[i : i + 1])
        # The same points, the same steps (the padding of the batch changes nothing) ...
        np.testing.assert_allclose(together.centre_R[i], alone.centre_R[0], atol=1e-9)
        # ... and each head found: breadth and length to 5 mm, the centre to 5 mm.
        np.testing.assert_allclose(np.sort(together.semi_axes[i, :2]), np.sort(axes[:2]), atol=5e-3)
        assert np.linalg.norm(together.centre_R[i] - centre_W) < 0.005


def _lagging_pixel(rng, K, X_WC, centre_W, lag_m=0.06):
    """The pixel of a point lag_m from the head's centre, in a random direction."""
    angle = rng.uniform(0.0, 2.0 * np.pi)
    return project(K, X_WC, centre_W + lag_m * np.array([np.cos(angle), np.sin(angle), 0.0]))


def lagging_heads(count=30, seed=1):
    """(centre_W, depth_mm, pixel (2,)) of ``count`` adult heads alone in the default camera's
    view, each with a pixel lagging it by 6 cm: one of the 30 of seed 1 is refused from one
    start (the tests of the further starts, here and in test_head_locator and
    test_position_estimator, use them)."""
    rng = np.random.default_rng(seed)
    K, X_WC = _camera()
    for _ in range(count):
        centre_W, axes, yaw = _adult_head(rng, rng.uniform([-0.6, -1.8], [0.6, -0.3]))
        exact = render_ellipsoids(K, X_WC, [(centre_W, axes, yaw)])
        depth_mm = apply_kinect_noise(exact, noise=NOISE, focal_px=K[0, 0], rng=rng)
        yield centre_W, depth_mm, _lagging_pixel(rng, K, X_WC, centre_W)


def test_more_starts_find_a_head_that_a_pixel_far_off_its_centre_misses():
    # A tracker's pixel lagging a walking head by 6 cm (5 cm a frame at 1.6 m/s): from one
    # start one head of these 30 is refused (its centre stays on the pixel's ray, 6 cm off);
    # from five starts every head is within 3 mm.
    K, X_WC = _camera()
    single = dataclasses.replace(EllipsoidFitParams(), extra_starts=0)
    errors = {"single": [], "five": []}
    for centre_W, depth_mm, uv in lagging_heads():
        pixel = np.array([uv])
        for name, params in (("single", single), ("five", EllipsoidFitParams())):
            fit = fit_head_ellipsoids(depth_mm, K, X_WC, pixel, params=params)
            errors[name].append(np.linalg.norm(fit.centre_R[0] - centre_W))
    assert max(errors["single"]) > 0.05
    assert max(errors["five"]) < 0.003


def test_heads_fitted_again_in_a_batch_are_each_as_fitted_alone():
    # Good pixels and lagging ones in one frame: the heads fitted again (a second batch) and
    # those that are not each end as when fitted alone, to a fraction of a millimetre (the
    # batch rounds differently, and two starts' answers 0.2 mm apart cost nearly the same);
    # with every head fitted again (the smallest misfit threshold) they keep their answer too.
    rng = np.random.default_rng(5)
    K, X_WC = _camera()
    spots = [(-0.45, -0.75), (0.45, -0.75), (-0.45, -1.30), (0.45, -1.30), (0.0, -1.75)]
    heads = [_adult_head(rng, xy) for xy in spots]
    depth_mm = apply_kinect_noise(
        render_ellipsoids(K, X_WC, heads), noise=NOISE, focal_px=K[0, 0], rng=rng
    )
    pixels = np.array(
        [
            _lagging_pixel(rng, K, X_WC, centre) if i % 2 else project(K, X_WC, centre)
            for i, (centre, _, _) in enumerate(heads)
        ]
    )
    together = fit_head_ellipsoids(depth_mm, K, X_WC, pixels)
    always = fit_head_ellipsoids(
        depth_mm, K, X_WC, pixels, params=EllipsoidFitParams(refit_misfit=1e-9)
    )
    assert together.fitted.all() and always.fitted.all()
    for i, (centre_W, _, _) in enumerate(heads):
        alone = fit_head_ellipsoids(depth_mm, K, X_WC, pixels[i : i + 1])
        assert np.linalg.norm(together.centre_R[i] - alone.centre_R[0]) < 0.0005
        assert np.linalg.norm(together.centre_R[i] - centre_W) < 0.005
        assert np.linalg.norm(always.centre_R[i] - together.centre_R[i]) < 0.001


def test_more_starts_leave_a_head_without_depth_refused_and_check_their_settings():
    rng = np.random.default_rng(3)
    K, X_WC = _camera()
    heads = [_adult_head(rng, xy) for xy in [(-0.45, -0.75), (0.45, -1.30)]]
    depth_mm = apply_kinect_noise(
        render_ellipsoids(K, X_WC, heads), noise=NOISE, focal_px=K[0, 0], rng=rng
    )
    pixels = np.array([project(K, X_WC, centre) for centre, _, _ in heads])
    # A pixel with no depth near it among them: no start, the first start's answer (refused).
    pixels = np.vstack([pixels, [5.0, 5.0]])
    depth_mm[:20, :20] = 0
    fit = fit_head_ellipsoids(depth_mm, K, X_WC, pixels)
    assert fit.fitted.tolist() == [True, True, False] and not fit.measured[2]
    for i, (centre_W, _, _) in enumerate(heads):
        assert np.linalg.norm(fit.centre_R[i] - centre_W) < 0.005
    for bad in (-1, 17, 2.0, True):
        with pytest.raises(ValueError, match="extra_starts"):
            EllipsoidFitParams(extra_starts=bad)
    with pytest.raises(ValueError, match="refit_misfit"):
        EllipsoidFitParams(refit_misfit=0.0)
    EllipsoidFitParams(refit_misfit=float("inf"))  # refit refused fits only


def test_ellipsoid_fit_refuses_what_is_not_a_head():
    K, X_WC = _camera()
    no_depth = np.zeros((HEIGHT, WIDTH), np.uint16)
    fit = fit_head_ellipsoids(no_depth, K, X_WC, np.array([[320.0, 240.0]]))
    assert not fit.measured[0] and not fit.fitted[0]
    # A flat table top at 0.75 m: a start (there is depth) but no head-shaped surface.
    table = np.full((HEIGHT, WIDTH), 2700, np.uint16)
    fit = fit_head_ellipsoids(table, K, X_WC, np.array([[320.0, 240.0]]))
    assert fit.measured[0] and not fit.fitted[0]
    empty = fit_head_ellipsoids(table, K, X_WC, np.zeros((0, 2)))
    assert empty.centre_R.shape == (0, 3)
    with pytest.raises(ValueError, match="stride_px"):
        EllipsoidFitParams(stride_px=0)
    with pytest.raises(ValueError, match="head_model"):
        PositionEstimator(
            K=K, X_RC=X_WC, head_radius=0.1, max_operators=1, period=1.0, head_model="cube"
        )
