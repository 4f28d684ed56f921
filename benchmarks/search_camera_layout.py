"""Search ceiling layouts of N straight-down cameras that cover the protective area.

Each camera has the default camera's geometry (Kinect v1, 3.45 m up, looking down) at a floor
position (x, y) and a yaw of 0 or 90 degrees. A seeded local search moves one camera at a time
(a Gaussian step that shrinks every 40 tries, or a yaw flip) and keeps a move that raises
(least share of the reachable protective area seen over the head heights, its mean, the whole
disc's least share), all from `compute_coverage`. The covered cell's five cameras came from two
runs (N = 5 on a 4 cm grid, then a refinement on the 2 cm grid the CLI uses) and a last 1 cm
move by hand; verify any result with `barrierless coverage`.

    python benchmarks/search_camera_layout.py --cameras 5 [--tries 250] [--grid 0.04]
        [--seed 3] [--start '[[x, y, yaw], ...]'] [--scenario_text YAML]
"""

import argparse
import dataclasses
import json

import numpy as np
from pydrake.common.schema import Rotation, Transform
from pydrake.math import RollPitchYaw

from barrierless.scenario import SceneCamera, default_camera
from barrierless.scenario_loading import load_scenario
from barrierless.verification.coverage import compute_coverage


def ceiling_camera(name: str, x: float, y: float, yaw_deg: float) -> SceneCamera:
    camera = default_camera()
    camera.name = name
    camera.X_PB = Transform(
        base_frame="world",
        translation=[x, y, 3.45],
        rotation=Rotation(RollPitchYaw(np.deg2rad([180.0, 0.0, yaw_deg]))),
    )
    return SceneCamera(config=camera)


def score(base, layout, grid: float) -> tuple[float, float, float]:
    cameras = [ceiling_camera(f"ceiling_{i}", *c) for i, c in enumerate(layout)]
    result = compute_coverage(dataclasses.replace(base, cameras=cameras), grid_step_m=grid)
    reachable = result.covered_fraction_reachable()
    return float(reachable.min()), float(reachable.mean()), float(result.covered_fraction().min())


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--cameras", type=int, required=True)
    parser.add_argument("--tries", type=int, default=250)
    parser.add_argument("--grid", type=float, default=0.04)
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--step", type=float, default=0.25, help="first step, m")
    parser.add_argument("--start", default=None, help="JSON [[x, y, yaw], ...]")
    parser.add_argument(
        "--scenario_text",
        default="{}",
        metavar="YAML",
        help='fields of the cell to cover, e.g. "{ssm: {operator_position_uncertainty: 0.03}}"',
    )
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    base = load_scenario(scenario_text=args.scenario_text)
    base = dataclasses.replace(base, operators=[])
    if args.start:
        best = [list(map(float, c)) for c in json.loads(args.start)]
    else:  # a ring around the base
        angles = np.linspace(0, 2 * np.pi, args.cameras, endpoint=False)
        best = [[float(np.cos(a)), float(np.sin(a)), 0.0] for a in angles]
    if len(best) != args.cameras:
        raise SystemExit(f"--start has {len(best)} cameras, --cameras={args.cameras}")
    best_score = score(base, best, args.grid)
    print("start", best_score, json.dumps(best), flush=True)
    step = args.step
    for attempt in range(args.tries):
        candidate = [list(c) for c in best]
        k = int(rng.integers(len(candidate)))
        if rng.random() < 0.15:
            candidate[k][2] = 90.0 - candidate[k][2]
        else:
            candidate[k][0] = float(np.clip(candidate[k][0] + rng.normal(0, step), -1.6, 1.6))
            candidate[k][1] = float(np.clip(candidate[k][1] + rng.normal(0, step), -1.6, 1.6))
        candidate_score = score(base, candidate, args.grid)
        if candidate_score > best_score:
            best, best_score = candidate, candidate_score
            print(attempt, best_score, json.dumps([[round(v, 3) for v in c] for c in best]))
        if attempt % 40 == 39:
            step *= 0.7
    print("best", best_score, json.dumps([[round(v, 3) for v in c] for c in best]))


if __name__ == "__main__":
    main()
