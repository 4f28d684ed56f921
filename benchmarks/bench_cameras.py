"""Fused perception per frame-set with 1, 2 and 4 cameras, 5 people in view of every camera.

Renders a short recording of 5 people swaying in place under 4 cameras that hang side by side
(5 cm apart, so that every camera sees all 5 heads: the most work per camera; with --spread
the second to fourth hang at the covered cell's poses instead), then runs the
fused chain of the safety controller on the first 1, 2 and 4 cameras' frames of each instant,
interleaved frame by frame: the CNN once per frame-set on the stacked batch
(HeadDetectorModel.detect_batch), one head per person per camera, the world-frame heads per
camera (the ellipsoid fits of all cameras in one batch) and one world-tracker step. Prints the median and 95th-percentile
milliseconds per stage and in total, and the ratio of each camera count's median total to one
camera's. Target (issue "See the whole protective area"): 4 cameras <= 2.5 x 1 camera.

The world heads run both ways of `systems.head_locator.LOCATOR_FITS` on the same detections
(the detector and one-head stages run once per camera count and count in both totals):
``every_camera`` (every detection fitted on its camera) and ``best_camera`` (the chain's
default: each head fitted on the one camera that sees it most nearly overhead), each
with its own world tracker; the fused tracks' horizontal error against the true head positions
(matched tracks within 0.5 m, coasting ones left out) is printed for both, so that no accuracy is
traded silently.

    python benchmarks/bench_cameras.py [--frames 120] [--threads 1] [--spread]
"""

import argparse
import dataclasses
import time

import numpy as np
import torch
from pydrake.common.schema import Rotation, Transform
from pydrake.math import RollPitchYaw
from pydrake.systems.analysis import Simulator
from scipy.optimize import linear_sum_assignment

from barrierless.diagrams.fused_perception import cell_geometry
from barrierless.diagrams.safety_controller import robot_model
from barrierless.diagrams.station import camera_port_name, make_station
from barrierless.scenario import (
    Operator,
    PathPoint,
    SceneCamera,
    StationConfig,
    camera_rate,
    default_camera,
)
from barrierless.scenario_loading import load_scenario
from barrierless.systems.head_detector import HeadDetectorModel
from barrierless.systems.head_locator import LOCATOR_FITS, locate_heads_of_cameras
from barrierless.systems.head_suppression import detection_points, one_head_per_person
from barrierless.systems.world_tracker import (
    WorldTrackerState,
    reported_world_tracks,
    world_step,
)

SPOTS = [(-0.45, -0.75), (0.45, -0.75), (-0.45, -1.30), (0.45, -1.30), (0.0, -1.75)]
STAGES = ("detector", "one_head", "locator", "tracker")
COUNTS = (1, 2, 4)
FITS = LOCATOR_FITS
MATCH_RADIUS_M = 0.5


def scenario_with(frames: int, spread: bool):
    base = load_scenario(None, scenario_text="{cameras: []}")  # one camera; the layouts below
    operators = []
    for i, (x, y) in enumerate(SPOTS):
        sway = [PathPoint(xy=[x + dx, y], speed=0.3) for dx in (0.0, 0.1) * 40]
        operators.append(
            Operator(name=f"op{i}", height=1.60 + 0.08 * i, body_radius=0.2, path=sway)
        )
    cameras = []
    for k in range(max(COUNTS)):
        camera = default_camera()
        camera.name = f"camera_{k}"
        camera.X_PB = Transform(
            base_frame="world",
            translation=[0.05 * k, -1.0, 3.45],
            rotation=Rotation(RollPitchYaw(np.deg2rad([180.0, 0.0, 90.0]))),
        )
        cameras.append(SceneCamera(config=camera))
    if spread:
        # The first camera sees all 5 (the one-camera reference); the others hang where the
        # covered cell's east, north-east and west cameras do and see some of them or none.
        covered = {c.config.name: c for c in load_scenario("covered_cell").cameras}
        cameras[1:] = [covered[name] for name in ("east", "north_east", "west")]
    return dataclasses.replace(
        base,
        perception="rendered",
        operators=operators,
        cameras=cameras,
        duration=frames / 30.0,
        random_seed=7,
    )


def record(scenario, frames: int, q_home: np.ndarray) -> tuple[list, list]:
    """Per instant, every camera's depth frame (uint16 mm), and the true head positions (N, 2),
    the arm held at ``q_home``."""
    station = make_station(dataclasses.replace(scenario, station=StationConfig(arm="kinematic")))
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    station.GetInputPort("ur3.position_commanded").FixValue(context, q_home)
    station.GetInputPort("ur3.velocity_commanded").FixValue(context, np.zeros(6))
    station.GetInputPort("gripper.opening_commanded").FixValue(context, [0.085])
    fps, offset = camera_rate(scenario)
    names = [c.config.name for c in scenario.cameras]
    recording, truth = [], []
    for k in range(frames):
        simulator.AdvanceTo(offset + k / fps + 1e-3)
        recording.append(
            [
                np.array(station.GetOutputPort(camera_port_name(n)).Eval(context).data)[:, :, 0]
                for n in names
            ]
        )
        # The operators stand still within a frame (0.3 m/s sway): the state now is the truth.
        states = station.GetOutputPort("operators.true_states").Eval(context)
        truth.append(np.asarray(states).reshape(len(scenario.operators), -1)[:, :2].copy())
    return recording, truth


def horizontal_errors(tracks: np.ndarray, truth_xy: np.ndarray) -> list[float]:
    """Horizontal errors (m) of the matched, not coasting, reported tracks (WORLD_TRACK_COLUMNS)
    against the true heads (Hungarian, within MATCH_RADIUS_M)."""
    tracks = tracks[tracks[:, 4] < 0.5]
    if not len(tracks) or not len(truth_xy):
        return []
    cost = np.linalg.norm(tracks[:, None, 1:3] - truth_xy[None], axis=2)
    rows, cols = linear_sum_assignment(np.where(cost <= MATCH_RADIUS_M, cost, 1e6))
    return [
        float(cost[r, c]) for r, c in zip(rows, cols, strict=True) if cost[r, c] <= MATCH_RADIUS_M
    ]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument(
        "--spread",
        action="store_true",
        help="cameras 2-4 at the covered cell's poses (each person seen by one or two cameras) "
        "instead of beside the first (every camera sees all 5)",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    scenario = scenario_with(args.frames, args.spread)
    config = scenario.perception_config
    model = robot_model(scenario)
    recording, truth = record(scenario, args.frames, model.q_waypoints[0])
    detector = HeadDetectorModel.load(config.detector.weights)
    poses = [model.camera_poses[c.config.name] for c in scenario.cameras]
    cells = {
        n: cell_geometry(dataclasses.replace(scenario, cameras=scenario.cameras[:n]), model)
        for n in COUNTS
    }
    runs = [(n, fit) for n in COUNTS for fit in FITS]
    states = {
        run: WorldTrackerState(slot_ids=np.full(config.max_operators, -1, np.int64)) for run in runs
    }
    times = {run: {s: [] for s in (*STAGES, "total")} for run in runs}
    tracks = {run: [] for run in runs}
    errors = {run: [] for run in runs}
    period = 1.0 / camera_rate(scenario)[0]
    for k, frames in enumerate(recording):
        # Which camera count (and fit) runs first alternates, so the machine's load hits all.
        for n in COUNTS[:: 1 if k % 2 == 0 else -1]:
            shared = {}
            t0 = time.perf_counter()
            detections = detector.detect_batch(frames[:n], config.detector.score_threshold)
            shared["detector"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            for c in range(n):
                K, X_WC = poses[c]
                points = detection_points(detections[c], frames[c], K, X_WC)
                keep = one_head_per_person(
                    points, min_separation_m=config.detector.min_head_separation
                )
                detections[c] = detections[c][keep]
            shared["one_head"] = time.perf_counter() - t0
            for fit in FITS[:: 1 if (k // 2) % 2 == 0 else -1]:
                run = (n, fit)
                seconds = dict(shared)
                t0 = time.perf_counter()
                heads = locate_heads_of_cameras(
                    frames[:n],
                    poses[:n],
                    detections,
                    head_radius=config.head_radius,
                    fit=fit,
                    merge_radius=config.world_tracker.merge_radius,
                )
                seconds["locator"] = time.perf_counter() - t0
                t0 = time.perf_counter()
                states[run] = world_step(states[run], heads, period, config.world_tracker, cells[n])
                seconds["tracker"] = time.perf_counter() - t0
                for s in STAGES:
                    times[run][s].append(1000 * seconds[s])
                times[run]["total"].append(1000 * sum(seconds.values()))
                tracks[run].append(len([t for t in states[run].tracks if t.hits >= 2]))
                reported = reported_world_tracks(states[run], config.world_tracker, cells[n])
                if k >= 10:
                    errors[run] += horizontal_errors(reported, truth[k])
    header = " | ".join(f"{s:>11}" for s in (*STAGES, "total"))
    print(
        f"{'cameras':>7} | {'fit':>12} | {'tracks':>6} | {header} | horizontal error mean / p95 "
        "/ max mm   (median / p95 ms per frame-set)"
    )
    for run in runs:
        t = times[run]
        cells_text = " | ".join(
            f"{np.median(t[s]):4.1f} / {np.percentile(t[s], 95):4.1f}".rjust(11)
            for s in (*STAGES, "total")
        )
        e = 1000 * np.asarray(errors[run])
        error_text = (
            f"{e.mean():.2f} / {np.percentile(e, 95):.2f} / {e.max():.2f}" if e.size else "-"
        )
        print(
            f"{run[0]:>7} | {run[1]:>12} | {np.mean(tracks[run][10:]):6.2f} | {cells_text} | "
            f"{error_text}"
        )
    one = float(np.median(times[1, "every_camera"]["total"]))
    for n, fit in runs[1:]:
        ratio = np.median(times[n, fit]["total"]) / one
        print(f"{n} cameras ({fit}) / 1 camera (every_camera), median total: {ratio:.2f}")
    print("target: 4 cameras <= 2.5 x 1 camera (5 people)")


if __name__ == "__main__":
    main()
