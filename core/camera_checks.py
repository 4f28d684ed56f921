"""The checks of a scenario's cameras and their depth error models (part of
``validate_scenario``; ``perceive`` checks a recorded camera's file with
:func:`validate_camera_config`)."""

import numpy as np
from pydrake.common.yaml import yaml_dump_typed

from barrierless.scenario import DepthNoise, Scenario, ScenarioError, default_camera
from barrierless.scenario_checks import _finite, _require

# A camera's largest frame rate (a depth camera gives 30-90) and its farthest place from the
# robot base (a cell is metres across), for the unit slips (mm for m) that pass every other check.
_MAX_FPS = 1000.0
_MAX_CAMERA_DISTANCE_M = 20.0


def _validate_depth_noise(noise, source: str, where: str) -> None:
    """The depth error model's ranges (systems/depth_noise.check_noise repeats them at build)."""
    for name in ("axial_a", "axial_b", "disparity_step", "edge_jump", "min_range"):
        value = getattr(noise, name)
        _require(_finite(value) and value >= 0, source, f"{where}.{name}", value, "must be >= 0")
    for name in ("edge_hole_probability", "dropout_probability"):
        value = getattr(noise, name)
        _require(
            _finite(value) and 0 <= value <= 1,
            source,
            f"{where}.{name}",
            value,
            "must be in [0, 1]",
        )
    _require(
        _finite(noise.max_range) and noise.max_range > noise.min_range,
        source,
        f"{where}.max_range",
        noise.max_range,
        f"must be > min_range={noise.min_range!r}",
    )
    border = list(noise.border_px)
    _require(
        len(border) == 4 and all(b >= 0 for b in border),
        source,
        f"{where}.border_px",
        noise.border_px,
        "must be 4 integers >= 0 [left, right, top, bottom]",
    )


_DEFAULT_CAMERA_YAML = yaml_dump_typed(default_camera())


def _pose_text(camera) -> str:
    """The camera pose's translation, as an error message shows it."""
    translation = camera.X_PB.translation
    if not isinstance(translation, np.ndarray):  # a random distribution
        return "translation (a random distribution)"
    return f"translation {[float(x) for x in translation.ravel()]}"


def validate_camera_config(camera, source: str, where: str, *, rendered: bool = True) -> None:
    """One camera's image size, intrinsics (focal_x/focal_y, as the station reads them), frame
    rate and pose: what Drake's CameraInfo and the depth model would refuse only once built;
    with ``rendered`` (a camera the simulation renders, not a recorded one's file) also its
    depth and clipping ranges."""
    for name in ("width", "height"):
        value = getattr(camera, name)
        _require(
            isinstance(value, int) and value > 0,
            source,
            f"{where}.{name}",
            value,
            "must be an integer > 0 (pixels)",
        )
    fov = camera.focal
    if isinstance(fov, type(camera).FovDegrees):
        for axis in ("x", "y"):
            angle = getattr(fov, axis)
            # tan() of an angle past 180 degrees wraps to a positive focal length (540 gives
            # 6e-14 px), so the angle itself is held to a lens's range.
            _require(
                angle is None or (_finite(angle) and 0.0 < angle < 180.0),
                source,
                f"{where}.focal.{axis}",
                angle,
                "must be a field of view in (0, 180) degrees",
            )
    try:
        focal_px = (camera.focal_x(), camera.focal_y())
    except (RuntimeError, ValueError) as e:  # a FocalLength or FovDegrees with neither x nor y
        raise ScenarioError(source, f"{where}.focal", camera.focal, str(e)) from None
    _require(
        all(_finite(f) and f > 0 for f in focal_px),
        source,
        f"{where}.focal",
        camera.focal,
        f"gives focal lengths {focal_px[0]:g} x {focal_px[1]:g} px: both must be > 0 and finite",
    )
    for name, size in (("center_x", camera.width), ("center_y", camera.height)):
        value = getattr(camera, name)
        _require(
            value is None or (_finite(value) and 0 < value < size),
            source,
            f"{where}.{name}",
            value,
            f"must be in (0, {size}) px (inside the image) or unset (the image centre)",
        )
    _require(
        _finite(camera.fps) and 0 < camera.fps <= _MAX_FPS,
        source,
        f"{where}.fps",
        camera.fps,
        f"must be in (0, {_MAX_FPS:g}] frames a second",
    )
    ranges = (("z_near", "z_far"), ("clipping_near", "clipping_far")) if rendered else ()
    for near, far in ranges:
        low, high = getattr(camera, near), getattr(camera, far)
        _require(
            _finite(low) and _finite(high) and 0 < low < high,
            source,
            f"{where}.{near}",
            [low, high],
            f"must satisfy 0 < {near} < {far}, both finite (m)",
        )
    if not camera.X_PB.IsDeterministic():  # Drake's GetDeterministicValue exits the process
        raise ScenarioError(
            source, f"{where}.X_PB", _pose_text(camera), "must be a fixed pose, not a random one"
        )
    try:
        X_PB = camera.X_PB.GetDeterministicValue()
        finite = bool(np.all(np.isfinite(X_PB.GetAsMatrix4())))
    except (RuntimeError, ValueError, TypeError) as e:  # NaN angles, a malformed rotation
        raise ScenarioError(source, f"{where}.X_PB", _pose_text(camera), str(e)[:200]) from None
    _require(finite, source, f"{where}.X_PB", _pose_text(camera), "must be finite")
    distance = float(np.linalg.norm(X_PB.translation()))
    _require(
        distance <= _MAX_CAMERA_DISTANCE_M,
        source,
        f"{where}.X_PB",
        _pose_text(camera),
        f"puts the camera {distance:.4g} m from the robot base, over {_MAX_CAMERA_DISTANCE_M:g} m "
        "(metres: a translation in mm?)",
    )


def validate_cameras(s: Scenario, source: str) -> None:
    """The cameras: one `camera`, or `cameras` with unique names, one common rate and offset;
    each with a valid image size, intrinsics and frame rate."""
    if not s.cameras:
        validate_camera_config(s.camera, source, "camera")
        _validate_depth_noise(s.depth_noise, source, "depth_noise")
        return
    # A scenario built in code with a `camera` (or `depth_noise`) of its own but the default
    # cameras left in place would silently run the five: refuse it (files cannot: the loader
    # empties `cameras` when a file sets either).
    _require(
        yaml_dump_typed(s.camera) == _DEFAULT_CAMERA_YAML,
        source,
        "camera",
        s.camera.name,
        "is set, but so are cameras (the default cell's, unless given): set cameras=[] for the "
        "one-camera cell, or give each camera in cameras",
    )
    _require(
        s.depth_noise == DepthNoise(),
        source,
        "depth_noise",
        s.depth_noise,
        "is set, but so are cameras: set cameras=[] for the one-camera cell, or give each "
        "camera in cameras its depth_noise",
    )
    names = {}
    first = s.cameras[0].config
    for i, entry in enumerate(s.cameras):
        where = f"cameras[{i}]"
        camera = entry.config
        _require(bool(camera.name), source, f"{where}.config.name", camera.name, "must be set")
        _require(
            camera.name not in names,
            source,
            f"{where}.config.name",
            camera.name,
            f"is used twice (also cameras[{names.get(camera.name)}])",
        )
        names[camera.name] = i
        validate_camera_config(camera, source, f"{where}.config")
        _require(
            camera.fps == first.fps,
            source,
            f"{where}.config.fps",
            camera.fps,
            f"must equal cameras[0].config.fps={first.fps!r} (one detector pass per instant)",
        )
        _require(
            camera.capture_offset == first.capture_offset,
            source,
            f"{where}.config.capture_offset",
            camera.capture_offset,
            f"must equal cameras[0].config.capture_offset={first.capture_offset!r} "
            "(all cameras capture at the same instant)",
        )
        _require(
            camera.depth, source, f"{where}.config.depth", camera.depth, "must be true (depth)"
        )
        _validate_depth_noise(entry.depth_noise, source, f"{where}.depth_noise")
