"""Head-centre accuracy of the position estimator's stages on synthetic Kinect-noise frames.

One person per frame, anywhere in the default camera's view (1.50-1.95 m tall), rendered by
exact ray intersection: a head (a sphere, or an upright ellipsoid of adult proportions at any
yaw) on the flat top of a 0.22 m-radius body over the floor,
with the cell's Kinect error model (no border band), and the detector's pixel drawn 0.7 px
(per axis, Gaussian) off the true centre's projection, as the shipped detector's spread.
Prints the horizontal error (mean / 95th percentile / max, mm) of:

- single read: the 10th-percentile depth of a 16 px disc taken as the surface on the pixel's
  ray, the centre one radius beyond it (this project's first estimator);
- centre on the ray: `head_centre_range` alone;
- sphere fit: `fit_head_centre` with the assumed radius;
- sphere estimator: `PositionEstimator(head_model="sphere")`, which measures the radius from
  the head's outline (`head_silhouette_radius`) and fits the sphere of that radius (the
  estimator before the ellipsoid model);
- ellipsoid estimator: `PositionEstimator()` (today's), the upright ellipsoid of the stated
  0.115 m half-height fitted to the head (`fit_head_ellipsoids`),

for spheres whose radius matches the assumed 0.11 m, spheres 1 cm smaller or larger, and
ellipsoids of adult proportions (breadth 0.14-0.16 m, length 0.19-0.21 m, height 0.23 m, any
yaw); and, for the two estimators, the 3-D error of the centre (mean / max).

    .venv/bin/python benchmarks/bench_estimator.py [--frames 60] [--seed 0]
"""

import argparse

import numpy as np
from pydrake.math import RigidTransform

from barrierless.scenario import DepthNoise, default_camera
from barrierless.systems.depth_noise import apply_kinect_noise
from barrierless.systems.head_geometry import fit_head_centre, head_centre_range, project
from barrierless.systems.position_estimator import PositionEstimator

ASSUMED_RADIUS = 0.11
FLOOR_M = 3.45
BODY_RADIUS = 0.22


def render_person(K, X_WC: RigidTransform, centre_W, axes, yaw, width, height):
    """Depth (m, along the optical axis) of an upright ellipsoidal head (semi-axes `axes`, its
    first axis turned `yaw` from world x) on a body's flat top (a disc of BODY_RADIUS at the
    bottom of the head) over the floor plane."""
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    X_CW = X_WC.inverse()
    R_CW = X_CW.rotation().matrix()
    c, s = np.cos(yaw), np.sin(yaw)
    R_yaw = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    A = R_CW @ R_yaw @ np.diag(1.0 / np.square(axes)) @ R_yaw.T @ R_CW.T
    centre_C = X_CW.multiply(np.asarray(centre_W, dtype=float))
    a = np.einsum("...i,ij,...j->...", rays, A, rays)
    b = -2.0 * rays @ (A @ centre_C)
    discriminant = b * b - 4.0 * a * (centre_C @ A @ centre_C - 1.0)
    hit = discriminant >= 0
    t = (-b - np.sqrt(np.where(hit, discriminant, 0.0))) / (2.0 * a)
    depth = np.where(hit & (t < FLOOR_M), t, FLOOR_M)
    rays_W = rays @ X_WC.rotation().matrix().T
    p_WC = X_WC.translation()
    top_z = centre_W[2] - axes[2]
    t_top = (top_z - p_WC[2]) / rays_W[..., 2]
    on_top = np.hypot(*(p_WC[:2] + rays_W[..., :2] * t_top[..., None] - centre_W[:2]).T).T
    return np.where((on_top <= BODY_RADIUS) & (t_top < depth), t_top, depth)


HEADS = (
    ("sphere 0.11 m", lambda rng: (np.full(3, 0.11), 0.0)),
    ("sphere 0.10 m", lambda rng: (np.full(3, 0.10), 0.0)),
    ("sphere 0.12 m", lambda rng: (np.full(3, 0.12), 0.0)),
    (
        "adult ellipsoid",
        lambda rng: (
            np.array([rng.uniform(0.07, 0.08), rng.uniform(0.095, 0.105), 0.115]),
            rng.uniform(0.0, np.pi),
        ),
    ),
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=60, help="heads per radius (default 60)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    args = parser.parse_args()

    camera = default_camera()
    cx, cy = camera.principal_point()
    K = np.array([[camera.focal_x(), 0.0, cx], [0.0, camera.focal_y(), cy], [0.0, 0.0, 1.0]])
    X_WC = camera.X_PB.GetDeterministicValue()
    rows, cols = np.mgrid[0 : camera.height, 0 : camera.width]
    noise = DepthNoise(border_px=[0, 0, 0, 0])
    print(f"horizontal head-centre error, mm (mean / p95 / max), {args.frames} heads each")
    print(
        "| head | single read | centre on the ray | sphere fit, assumed radius "
        "| sphere estimator | ellipsoid estimator | 3-D centre error, sphere / ellipsoid "
        "estimator (mean / max) |"
    )
    print("|---|---|---|---|---|---|---|")
    estimators = {
        model: PositionEstimator(
            K=K,
            X_RC=X_WC,
            head_radius=ASSUMED_RADIUS,
            max_operators=1,
            period=1.0 / camera.fps,
            head_model=model,
        )
        for model in ("sphere", "ellipsoid")
    }
    names = ("single", "ray", "fit", "sphere", "ellipsoid")
    for label, draw in HEADS:
        rng = np.random.default_rng(args.seed)
        errors = {name: [] for name in names}
        errors_3d = {"sphere": [], "ellipsoid": []}
        for _ in range(args.frames):
            xy = rng.uniform([-0.7, -2.0], [0.7, -0.1])
            axes, yaw = draw(rng)
            centre_W = np.array([*xy, rng.uniform(1.50, 1.95) - axes[2]])
            exact = render_person(K, X_WC, centre_W, axes, yaw, camera.width, camera.height)
            depth_mm = apply_kinect_noise(exact, noise=noise, focal_px=K[0, 0], rng=rng)
            u, v = np.add(project(K, X_WC, centre_W), rng.normal(0.0, 0.7, size=2))
            ray_C = np.linalg.solve(K, np.array([u, v, 1.0]))
            unit_C = ray_C / np.linalg.norm(ray_C)

            disc = ((rows - v) ** 2 + (cols - u) ** 2 <= 16**2) & (depth_mm > 0)
            z = np.percentile(depth_mm[disc], 10.0) / 1000.0
            single_C = z * ray_C + ASSUMED_RADIUS * unit_C
            t = head_centre_range(depth_mm, K, u, v, head_radius=ASSUMED_RADIUS, radius_px=16)
            fit_C = fit_head_centre(depth_mm, K, u, v, head_radius=ASSUMED_RADIUS, range_m=t)
            if fit_C is None:
                fit_C = t * unit_C
            for name, p_C in (("single", single_C), ("ray", t * unit_C), ("fit", fit_C)):
                errors[name].append(np.linalg.norm(X_WC.multiply(p_C)[:2] - centre_W[:2]))
            for model, estimator in estimators.items():
                p_head_W, _, _ = estimator.estimate_track(depth_mm, u, v, False, None)
                errors[model].append(np.linalg.norm(p_head_W[:2] - centre_W[:2]))
                errors_3d[model].append(np.linalg.norm(p_head_W - centre_W))
        cells = []
        for name in names:
            e = 1000.0 * np.asarray(errors[name])
            cells.append(f"{e.mean():.2f} / {np.percentile(e, 95):.2f} / {e.max():.2f}")
        e3 = {m: 1000.0 * np.asarray(v) for m, v in errors_3d.items()}
        cells.append(
            f"{e3['sphere'].mean():.1f} / {e3['sphere'].max():.1f}, "
            f"{e3['ellipsoid'].mean():.1f} / {e3['ellipsoid'].max():.1f}"
        )
        print(f"| {label} | " + " | ".join(cells) + " |")
    print(
        "(a sphere's 3-D error under the ellipsoid model includes the stated point: the centre "
        "of a 0.115 m half-height ellipsoid, 0.115 - r below a sphere's)"
    )


if __name__ == "__main__":
    main()
