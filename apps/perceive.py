"""The perception chain without the simulator: recorded depth frames in, tracks and zones out.

`barrierless perceive` runs it on a folder of 16-bit PNG depth frames (millimetres) from a real
Kinect or RealSense with a camera file in Drake's CameraConfig YAML form; the latency benchmark
runs the same chain on rendered frames. The stages are the same functions the cell's
LeafSystems call.
"""

import contextlib
import csv
import dataclasses
import io
import math
import os
import pathlib
import time

import cv2
import numpy as np
import yaml
from pydrake.common.yaml import yaml_load_typed
from pydrake.math import RigidTransform
from pydrake.systems.sensors import CameraConfig
from tqdm import tqdm

from barrierless.camera_checks import validate_camera_config
from barrierless.scenario import PerceptionConfig, ScenarioError
from barrierless.ssm import SsmResult
from barrierless.systems.head_suppression import suppress_duplicate_heads
from barrierless.systems.one_camera_detector import one_camera_detector
from barrierless.systems.pinhole import camera_pose, intrinsic_matrix
from barrierless.systems.position_estimator import PositionEstimator
from barrierless.systems.robot_self_filter import RobotModelGeometry, points_on_robot
from barrierless.systems.tracker import (
    TrackerState,
    reported_tracks,
    sort_step,
)
from barrierless.zone_names import ZONE_NAMES, classify_distances

STAGES = ("detector", "tracker", "estimator", "classifier")


def load_camera_file(path: pathlib.Path):
    """A CameraConfig from YAML (width, height, focal, center_x, center_y, X_PB = the camera pose
    in the robot base frame, fps).

    Raises:
        ScenarioError: missing or unreadable file, fields Drake's loader rejects, or an image
            size, intrinsics or frame rate a camera cannot have.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        problem = "is a folder, not a file" if path.is_dir() else "no such file"
        raise ScenarioError(str(path), "camera", str(path), problem)
    if not os.access(path, os.R_OK):
        raise ScenarioError(str(path), "camera", str(path), "cannot be read (permission denied)")
    try:
        camera = yaml_load_typed(schema=CameraConfig, filename=str(path), defaults=CameraConfig())
    except AssertionError as e:  # pydrake's loader, on a scalar where a mapping belongs
        raise ScenarioError(
            str(path), "camera", path.name, f"a field holds {e} where a mapping belongs"
        ) from None
    # yaml.YAMLError: not YAML; UnicodeDecodeError (a ValueError): not text.
    except (RuntimeError, ValueError, TypeError, yaml.YAMLError) as e:
        raise ScenarioError(
            str(path), "camera", path.name, " ".join(str(e).split())[:300]
        ) from None
    # Image size, intrinsics and rate as a scenario's camera is checked.
    validate_camera_config(camera, str(path), "camera", rendered=False)  # never rendered
    return camera


@dataclasses.dataclass
class ChainOutput:
    """One frame's result: estimates (M, 7) [track_id, x, y, height, predicted, u, v] in the
    reference frame, their zones, the detections (K, 3) and per-stage seconds."""

    estimates: np.ndarray
    zones: list[str]
    detections: np.ndarray
    seconds: dict[str, float]


class OfflineChain:
    """Detector -> SORT -> position estimator -> zone classifier, frame by frame.

    ``head_model`` is the estimator's (:class:`PositionEstimator`): "ellipsoid" (default) or
    "sphere" (the reference the benchmarks compare against). With ``robot`` (the controller's
    model of the cell) and ``X_WC_robot`` (the camera's pose in that model's world), the robot
    self-filter runs after the detector, posed by the joint positions each frame is given.
    ``ellipsoid_params`` (an `EllipsoidFitParams`) replaces the ellipsoid fit's defaults.
    """

    def __init__(
        self,
        *,
        camera,
        X_RC,
        p_RBase_xy,
        ssm: SsmResult,
        config: PerceptionConfig,
        head_model: str = "ellipsoid",
        robot: RobotModelGeometry | None = None,
        X_WC_robot: RigidTransform | None = None,
        ellipsoid_params=None,
    ):
        if (robot is None) != (X_WC_robot is None):
            raise ValueError("robot and X_WC_robot go together")
        self._robot, self._X_WC_robot = robot, X_WC_robot
        self.dropped_on_robot = 0
        self._camera = camera
        self._K = intrinsic_matrix(camera)
        self._X_RC = X_RC
        self._p_RBase_xy = np.asarray(p_RBase_xy, dtype=float)
        self._ssm = ssm
        self._config = config
        # The safety controller's detector, built by the same function (low-score
        # continuation: it runs down to tracker.continue_score).
        detector, self._start_score = one_camera_detector(config, K=self._K, X_WC=X_RC)
        self._raw_detect = detector.detect
        self._tracker_state = TrackerState()
        self._dt = 1.0 / camera.fps
        self._estimator = PositionEstimator(
            K=self._K,
            X_RC=X_RC,
            head_radius=config.head_radius,
            max_operators=config.max_operators,
            period=self._dt,
            head_model=head_model,
            head_shape_hits=config.tracker.head_shape_hits if head_model == "ellipsoid" else 0,
            ellipsoid_params=ellipsoid_params,
        )
        self._memory = self._estimator.initial_memory()

    def detect(self, depth_mm: np.ndarray, q_arm: np.ndarray | None = None) -> np.ndarray:
        """The detector's (K, 3) ``[u, v, score]`` of one frame, without those on the robot
        (when the chain has its model; ``q_arm`` is then the arm's joint positions at the
        frame) and one head per person (unless ``detector.min_head_separation`` is 0)."""
        detections = self._raw_detect(depth_mm)
        if self._robot is not None:
            if q_arm is None:
                raise ValueError("this chain filters the robot: give the frame's q_arm")
            on_robot = points_on_robot(
                detections,
                depth_mm,
                self._K,
                self._X_WC_robot,
                q_arm,
                self._robot,
                margin_m=self._config.detector.robot_margin,
            )
            # Counted as before continuation: the detections at the detector's threshold.
            self.dropped_on_robot += int((on_robot & (detections[:, 2] >= self._start_score)).sum())
            detections = detections[~on_robot]
        separation = self._config.detector.min_head_separation
        if separation > 0:
            detections = suppress_duplicate_heads(
                detections,
                depth_mm,
                self._K,
                self._X_RC,
                min_separation_m=separation,
                start_score=self._start_score,
            )
        return detections

    def process(
        self,
        depth_mm: np.ndarray,
        detections: np.ndarray | None = None,
        q_arm: np.ndarray | None = None,
    ) -> ChainOutput:
        """Runs one frame through every stage; with ``detections`` given (this chain's
        :meth:`detect` of the frame, e.g. shared between chains that differ after the
        detector) the detector is not run again and its time counts as 0."""
        seconds = {}
        t0 = time.perf_counter()
        if detections is None:
            detections = self.detect(depth_mm, q_arm)
        t1 = time.perf_counter()
        self._tracker_state = sort_step(
            self._tracker_state,
            detections,
            self._dt,
            self._config.tracker,
            start_score=self._start_score,
        )
        tracks = reported_tracks(self._tracker_state, self._config.tracker)
        t2 = time.perf_counter()
        estimates, _, self._memory = self._estimator.estimate_frame(tracks, depth_mm, self._memory)
        t3 = time.perf_counter()
        d = np.linalg.norm(estimates[:, 1:3] - self._p_RBase_xy, axis=1)
        zones = [
            ZONE_NAMES[int(z)]
            for z in classify_distances(d, S_a=self._ssm.S_a_m, S_b=self._ssm.S_b_m)
        ]
        t4 = time.perf_counter()
        seconds = {
            "detector": t1 - t0,
            "tracker": t2 - t1,
            "estimator": t3 - t2,
            "classifier": t4 - t3,
        }
        return ChainOutput(estimates=estimates, zones=zones, detections=detections, seconds=seconds)


def read_depth_png(path: pathlib.Path, *, width: int, height: int) -> tuple[np.ndarray | None, str]:
    """(frame, "") or (None, why it was skipped)."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        return None, "unreadable"
    if image.dtype != np.uint16:
        return None, f"dtype {image.dtype}, expected uint16 millimetres"
    if image.ndim != 2:
        return None, f"shape {image.shape}, expected a single channel"
    if image.shape != (height, width):
        return None, f"size {image.shape[1]}x{image.shape[0]}, expected {width}x{height}"
    return image, ""


JOINT_COLUMNS = ("q0", "q1", "q2", "q3", "q4", "q5")
# A UR3 joint turns at most one turn either way (models/ur3.urdf: +-2 pi): a value past it is
# not radians (degrees, most likely).
_MAX_JOINT_RAD = 2 * math.pi + 1e-6


def read_joints_csv(path: pathlib.Path, frame_names: list[str]) -> dict[str, np.ndarray]:
    """The arm's joint positions per frame from a CSV with the header ``file,q0,...,q5`` (the
    PNG's name, then the six UR3 joint positions in radians, base to wrist 3, as the robot
    measured them when the frame was taken).

    Raises:
        ScenarioError: no such file, a missing column, a value that is not a finite number, a
            file named twice, or a frame of ``frame_names`` without a row (named).
    """
    path = pathlib.Path(path)
    if not path.is_file():
        problem = "is a folder, not a file" if path.is_dir() else "no such file"
        raise ScenarioError(str(path), "joints", str(path), problem)
    try:
        text = path.read_text()
    except UnicodeDecodeError as e:
        raise ScenarioError(str(path), "joints", str(path), f"is not a text file ({e})") from None
    except OSError as e:  # unreadable (permission denied, a device)
        raise ScenarioError(
            str(path), "joints", str(path), f"cannot be read ({e.strerror})"
        ) from None
    with io.StringIO(text, newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in ("file", *JOINT_COLUMNS) if c not in (reader.fieldnames or [])]
        if missing:
            raise ScenarioError(
                str(path),
                "header",
                ",".join(reader.fieldnames or []),
                f"lacks {', '.join(missing)}",
            )
        joints = {}
        for line, row in enumerate(reader, start=2):
            try:
                q = np.array([float(row[c]) for c in JOINT_COLUMNS])
            except (TypeError, ValueError):
                bad = next(c for c in JOINT_COLUMNS if not _is_number(row[c]))
                raise ScenarioError(
                    f"{path}:{line}", bad, row[bad], "must be a number (radians)"
                ) from None
            if not np.isfinite(q).all():
                bad = JOINT_COLUMNS[int(np.argmin(np.isfinite(q)))]
                raise ScenarioError(f"{path}:{line}", bad, row[bad], "must be finite")
            if np.abs(q).max() > _MAX_JOINT_RAD:
                bad = JOINT_COLUMNS[int(np.argmax(np.abs(q)))]
                raise ScenarioError(
                    f"{path}:{line}",
                    bad,
                    row[bad],
                    f"is past one turn ({_MAX_JOINT_RAD:.2f} rad, the arm's joint limit): "
                    "radians, not degrees",
                )
            if row["file"] in joints:
                raise ScenarioError(f"{path}:{line}", "file", row["file"], "named twice")
            joints[row["file"]] = q
    lacking = [name for name in frame_names if name not in joints]
    if lacking:
        more = f" and {len(lacking) - 3} more" if len(lacking) > 3 else ""
        raise ScenarioError(
            str(path), "file", ", ".join(lacking[:3]) + more, "no joint positions for these frames"
        )
    return joints


def _is_number(text) -> bool:
    try:
        float(text)
    except (TypeError, ValueError):
        return False
    return True


def perceive_folder(
    *,
    frames_dir: pathlib.Path,
    camera_file: pathlib.Path,
    out_dir: pathlib.Path,
    ssm: SsmResult,
    config: PerceptionConfig,
    base_height: float = 0.75,
    progress: bool = True,
    joints_file: pathlib.Path | None = None,
    directives_url: str | None = None,
) -> dict:
    """Runs the chain over ``frames_dir/*.png`` (sorted by name) and writes out_dir/tracks.csv.

    Columns: frame (index in name order), track_id, x_m, y_m (head position in the robot base
    frame), height_m (standing height above the floor, which lies `base_height` below the
    base), zone, predicted (1 = coasting through missed detections). Frames that cannot be
    read, or have the wrong dtype or size, are reported and skipped; when none can be read,
    neither ``out_dir`` nor tracks.csv is created (``tracks_csv`` is None).

    With ``joints_file`` (:func:`read_joints_csv`) the robot self-filter runs: a detection on
    the arm or the gripper of the cell model ``directives_url``, posed by the frame's joint
    positions, is dropped (unless ``detector.robot_margin`` is 0).

    Returns:
        A summary: frame counts, skipped frames with reasons, track count, rows per zone,
        median seconds per stage, and with joints the detections dropped on the robot.
    """
    camera = load_camera_file(camera_file)
    frames_dir = pathlib.Path(frames_dir)
    if not frames_dir.is_dir():
        problem = "is a file, not a folder" if frames_dir.exists() else "no such folder"
        raise ScenarioError(str(frames_dir), "frames", str(frames_dir), problem)
    paths = sorted(frames_dir.glob("*.png"))
    if not paths:
        raise ScenarioError(str(frames_dir), "frames", str(frames_dir), "holds no .png frames")
    if not (np.isfinite(base_height) and base_height >= 0.0):
        raise ScenarioError(
            "command line",
            "base-height",
            base_height,
            "must be a number >= 0 (the robot base's height above the floor, m)",
        )
    # Work in the frame F under the base, on the floor: x, y as in the base frame, z from the
    # floor (heights are standing heights).
    X_FC = RigidTransform([0.0, 0.0, float(base_height)]) @ camera_pose(camera)
    joints, robot, X_WC_robot = None, None, None
    if joints_file is not None:
        joints = read_joints_csv(joints_file, [p.name for p in paths])
        if config.detector.robot_margin > 0:
            from barrierless.models import CELL_DIRECTIVES_URL

            robot = RobotModelGeometry(directives_url or CELL_DIRECTIVES_URL)
            X_WC_robot = robot.X_WBase @ camera_pose(camera)
    chain = OfflineChain(
        camera=camera,
        X_RC=X_FC,
        p_RBase_xy=[0.0, 0.0],
        ssm=ssm,
        config=config,
        robot=robot,
        X_WC_robot=X_WC_robot,
    )
    out_dir = pathlib.Path(out_dir)
    skipped, timings, track_ids = [], {stage: [] for stage in STAGES}, set()
    rows_per_zone = dict.fromkeys(ZONE_NAMES.values(), 0)
    iterator = paths
    if progress:
        iterator = tqdm(paths, desc="perceive", unit="frame")
    # Written beside tracks.csv and put in its place once every frame is done: an interrupted
    # run leaves no part that looks whole, and an earlier run's file stays as it was.
    partial = out_dir / "tracks.csv.partial"
    partial.unlink(missing_ok=True)  # a killed run's (SIGKILL leaves it): never renamed in
    try:
        with contextlib.ExitStack() as files:
            writer = None  # tracks.csv is opened at the first readable frame: none, no file
            for index, path in enumerate(iterator):
                depth, why = read_depth_png(path, width=camera.width, height=camera.height)
                if depth is None:
                    skipped.append({"frame": index, "file": path.name, "reason": why})
                    continue
                if writer is None:
                    out_dir.mkdir(parents=True, exist_ok=True)
                    writer = csv.writer(files.enter_context(open(partial, "w", newline="")))
                    writer.writerow(
                        ["frame", "track_id", "x_m", "y_m", "height_m", "zone", "predicted"]
                    )
                result = chain.process(depth, q_arm=None if joints is None else joints[path.name])
                for stage in STAGES:
                    timings[stage].append(result.seconds[stage])
                for estimate, zone in zip(result.estimates, result.zones, strict=True):
                    track_id, x, y, height, predicted = estimate[:5]
                    writer.writerow(
                        [
                            index,
                            int(track_id),
                            f"{x:.4f}",
                            f"{y:.4f}",
                            f"{height:.4f}",
                            zone,
                            int(predicted > 0.5),
                        ]
                    )
                    track_ids.add(int(track_id))
                    rows_per_zone[zone] += 1
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    if partial.exists():
        os.replace(partial, out_dir / "tracks.csv")
    return {
        "frames": len(paths),
        "processed": len(paths) - len(skipped),
        "skipped": skipped,
        "tracks": len(track_ids),
        "rows_per_zone": rows_per_zone,
        "median_ms": {
            s: 1000 * float(np.median(v)) if v else float("nan") for s, v in timings.items()
        },
        "tracks_csv": str(out_dir / "tracks.csv") if len(skipped) < len(paths) else None,
        "robot_filter": (
            {"joints": str(joints_file), "dropped_on_robot": chain.dropped_on_robot}
            if robot is not None
            else None
        ),
    }
