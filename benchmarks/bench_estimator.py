"""Head-centre accuracy of the position estimator's stages on synthetic Kinect-noise frames.

One person per frame, anywhere in the default camera's view (1.50-1.95 m tall), rendered by
exact ray intersection: a head sphere on the flat top of a 0.22 m-radius body over the floor,
with the cell's Kinect error model (no border band), and the detector's pixel drawn 0.7 px
(per axis, Gaussian) off the true centre's projection, as the shipped detector's spread.
Prints the horizontal error (mean / 95th percentile / max, mm) of:

- single read: the 10th-percentile depth of a 16 px disc taken as the surface on the pixel's
  ray, the centre one radius beyond it (this project's first estimator);
- centre on the ray: `head_centre_range` alone;
- sphere fit: `fit_head_centre` with the assumed radius;
- estimator: `PositionEstimator.estimate_track`, which measures the radius from the head's
  outline (`head_silhouette_radius`) and fits the sphere of that radius,

for heads whose radius matches the assumed 0.11 m and for heads 1 cm smaller or larger, and
the mean measured radius.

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


def render_person(K, X_WC: RigidTransform, centre_W, radius, width, height):
    """Depth (m, along the optical axis) of a head sphere on a body's flat top (a disc of
    BODY_RADIUS at the bottom of the head) over the floor plane."""
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    c = X_WC.inverse().multiply(np.asarray(centre_W, dtype=float))
    a = np.sum(rays * rays, axis=-1)
    b = -2.0 * rays @ c
    discriminant = b * b - 4.0 * a * (c @ c - radius**2)
    hit = discriminant >= 0
    t = (-b - np.sqrt(np.where(hit, discriminant, 0.0))) / (2.0 * a)
    depth = np.where(hit & (t < FLOOR_M), t, FLOOR_M)
    rays_W = rays @ X_WC.rotation().matrix().T
    p_WC = X_WC.translation()
    top_z = centre_W[2] - radius
    t_top = (top_z - p_WC[2]) / rays_W[..., 2]
    on_top = np.hypot(*(p_WC[:2] + rays_W[..., :2] * t_top[..., None] - centre_W[:2]).T).T
    return np.where((on_top <= BODY_RADIUS) & (t_top < depth), t_top, depth)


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
        "| true head radius | single read | centre on the ray | sphere fit, assumed radius "
        "| estimator | radius the estimator measured (mean) |"
    )
    print("|---|---|---|---|---|---|")
    estimator = PositionEstimator(
        K=K, X_RC=X_WC, head_radius=ASSUMED_RADIUS, max_operators=1, period=1.0 / camera.fps
    )
    for true_radius in (0.11, 0.10, 0.12):
        rng = np.random.default_rng(args.seed)
        errors = {"single": [], "ray": [], "fit": [], "estimator": []}
        radii = []
        for _ in range(args.frames):
            xy = rng.uniform([-0.7, -2.0], [0.7, -0.1])
            centre_W = np.array([*xy, rng.uniform(1.50, 1.95) - true_radius])
            exact = render_person(K, X_WC, centre_W, true_radius, camera.width, camera.height)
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
            p_head_W, height, _ = estimator.estimate_track(depth_mm, u, v, False, None)
            radii.append(height - p_head_W[2])
            estimates = (
                ("single", single_C),
                ("ray", t * unit_C),
                ("fit", fit_C),
            )
            errors["estimator"].append(np.linalg.norm(p_head_W[:2] - centre_W[:2]))
            for name, p_C in estimates:
                errors[name].append(np.linalg.norm(X_WC.multiply(p_C)[:2] - centre_W[:2]))
        cells = []
        for name in ("single", "ray", "fit", "estimator"):
            e = 1000.0 * np.asarray(errors[name])
            cells.append(f"{e.mean():.2f} / {np.percentile(e, 95):.2f} / {e.max():.2f}")
        cells.append(f"{1000 * np.mean(radii):.1f} mm")
        print(f"| {true_radius:.2f} m | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
