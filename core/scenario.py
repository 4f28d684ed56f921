"""The typed Scenario: the single source of truth for one run of the cell.

A scenario is a YAML file loaded with Drake's ``yaml_load_typed`` into :class:`Scenario`, then
optionally overridden by YAML text (``--scenario_text``). Before Drake sees the data, the raw YAML
is walked against the dataclass schema so that an unknown field or a wrong type is reported with
its file, its field path (``operators[0].path[2].speed``) and its value; after loading,
:func:`validate_scenario` checks the values (speeds >= 0, S_b > S_a, paths on the floor ...).

All quantities are SI: metres, seconds, radians. The world frame W has its origin on the floor
directly below the robot base, +z up.
"""

import dataclasses as dc
import functools
import math
import pathlib
import types
import typing

import numpy as np
import yaml
from pydrake.common.schema import Rotation, Transform
from pydrake.math import RollPitchYaw
from pydrake.multibody.plant import MultibodyPlantConfig
from pydrake.systems.sensors import CameraConfig

from barrierless.ssm import SsmResult, compute_ssm

MODELS_DIR = pathlib.Path(__file__).resolve().parent.parent / "models"
SCENARIOS_DIR = MODELS_DIR / "scenarios"

MODES = ("static",)  # "dynamic" and "avoidance" arrive with their own issue.
PERCEPTIONS = ("ground_truth", "rendered")


@dc.dataclass
class PathPoint:
    """One waypoint of an operator's walking path."""

    # Horizontal position [x, y] of the operator's body axis in the world frame, metres.
    xy: list[float] = dc.field(default_factory=lambda: [2.5, 0.0])
    # Walking speed from this waypoint to the next one, m/s (unused on the last waypoint).
    speed: float = 1.2
    # Time to stand still at this waypoint before walking on, s.
    pause: float = 0.0


@dc.dataclass
class Operator:
    """A person walking in the cell, modelled as a cylinder body with a sphere head."""

    # A name for plots and reports.
    name: str = "operator"
    # Standing height (top of the head above the floor), metres.
    height: float = 1.75
    # Radius of the body cylinder (half the shoulder width), metres.
    body_radius: float = 0.22
    # Radius of the head sphere, metres.
    head_radius: float = 0.11
    # Simulation time at which the operator leaves the first waypoint, s.
    start_time: float = 0.0
    # The walking path; the operator stands at the first waypoint until start_time and at the
    # last one after arriving.
    path: list[PathPoint] = dc.field(default_factory=list)


@dc.dataclass
class RobotRoutine:
    """The robot's pick-and-place routine."""

    # Joint positions of the home pose, rad (UR3 joint order, base to wrist 3). The default
    # holds the tool pointing down over the work area, elbow up.
    home_q: list[float] = dc.field(
        default_factory=lambda: [
            math.pi,
            -math.pi / 2,
            math.pi / 2,
            -math.pi / 2,
            -math.pi / 2,
            0.0,
        ]
    )
    # Tool-centre-point position where the part is picked, world frame, metres.
    pick_xyz: list[float] = dc.field(default_factory=lambda: [0.30, -0.15, 0.80])
    # Tool-centre-point position where the part is placed, world frame, metres.
    place_xyz: list[float] = dc.field(default_factory=lambda: [0.30, 0.20, 0.80])
    # Height of the approach poses above pick and place, metres.
    approach_height: float = 0.10
    # Time held at pick and at place while the gripper closes or opens, s.
    dwell: float = 0.3
    # Optional joint-space routine that replaces the pick/place poses above: a closed loop of
    # joint positions (rad), first == last. Used e.g. for the arm extended toward an operator.
    joint_waypoints: list[list[float]] = dc.field(default_factory=list)
    # With joint_waypoints: the gripper state held after arriving at each waypoint.
    joint_gripper_closed: list[bool] = dc.field(default_factory=list)


@dc.dataclass
class SsmParameters:
    """Speed and Separation Monitoring inputs (ISO/TS 15066, ISO 13855), SI units."""

    # v_h: operator approach speed (ISO 13855), m/s.
    human_speed: float = 1.6
    # v_r: robot speed toward the operator before a stop, m/s.
    robot_speed: float = 0.5
    # T_r: reaction time (operator entry -> stop begins), s.
    reaction_time: float = 0.0283
    # T_s: robot stopping time, s. The category-2 stop of the trajectory source must meet it.
    stop_time: float = 0.4
    # S_b - S_a: depth of the yellow zone (ISO/TS 15066 asks at least 0.5 m), metres.
    clearance: float = 0.75
    # Horizontal reach of the arm with its gripper (500 mm + 162.8 mm), metres.
    robot_reach: float = 0.6628
    # C: intrusion distance (ISO 13855), metres.
    intrusion_distance: float = 0.0
    # Z_d: position uncertainty of the operator as measured by the sensor, metres.
    operator_position_uncertainty: float = 0.0
    # Z_r: position uncertainty of the robot, metres.
    robot_position_uncertainty: float = 0.0


@dc.dataclass
class StaticModeTable:
    """Speed scales (share of nominal path speed) of the static SSM mode; red always stops."""

    # Speed scale while the closest operator is in the green zone (or nobody is in the cell).
    green: float = 1.0
    # Speed scale while the closest operator is in the yellow zone.
    yellow: float = 0.5


@dc.dataclass
class RobotLimits:
    """Joint acceleration limits used to time-parameterize the routine (velocity limits come
    from the robot model)."""

    # Joint acceleration limits, rad/s^2, UR3 joint order.
    acceleration: list[float] = dc.field(
        default_factory=lambda: [10.0, 10.0, 10.0, 20.0, 20.0, 20.0]
    )


@dc.dataclass
class Rates:
    """Every period of the run, stated once."""

    # UR controller cycle: trajectory source, supervisor and separation monitor, s (125 Hz).
    control_period: float = 0.008
    # How often the log samples the cell (reports, plots, metrics), s.
    log_period: float = 0.0078125
    # How often Meshcat draws the cell (and the frame rate of replay.html), s.
    visualization_period: float = 0.03125


def default_camera() -> CameraConfig:
    """The paper's Kinect v1 geometry, placed so that heads in all three zones are in view.

    640 x 480 at 30 Hz, fx = fy = 525 px, principal point at the image centre, 3.45 m above the
    floor looking straight down. At head height (1.75 m) the image covers about 2.07 m x 1.55 m,
    so a camera centred over the robot base could never see a head in the green zone: the
    camera sits 1.0 m off the base along -y with the image's long (u) axis along world +y,
    covering y in [-2.03, 0.03] m and x in [-0.78, 0.78] m at head height: red, yellow and the
    inner green zone on the -y side of the table. The pose is the `camera` frame of
    models/cell.dmd.yaml (tests/test_models.py checks that the two agree).
    """
    return CameraConfig(
        width=640,
        height=480,
        focal=CameraConfig.FocalLength(x=525.0, y=525.0),
        center_x=319.5,
        center_y=239.5,
        clipping_near=0.1,
        clipping_far=10.0,
        z_near=0.1,
        z_far=10.0,
        X_PB=Transform(
            base_frame="world",
            translation=[0.0, -1.0, 3.45],
            rotation=Rotation(RollPitchYaw(np.deg2rad([180.0, 0.0, 90.0]))),
        ),
        renderer_name="vtk",
        renderer_class="RenderEngineVtk",
        name="overhead_camera",
        fps=30.0,
        rgb=False,
        depth=True,
        label=True,
    )


@dc.dataclass
class DepthNoise:
    """Kinect v1-like depth error model applied to the rendered depth (SI units)."""

    # Apply the model at all (false: perfect depth, still quantized to millimetres).
    enabled: bool = True
    # Axial noise sigma_z = axial_a + axial_b (z - axial_z0)^2 (Nguyen, Izadi & Lovell 2012), m.
    axial_a: float = 0.0012
    axial_b: float = 0.0019
    axial_z0: float = 0.4
    # Disparity quantization: depth steps of z^2 * disparity_step / (focal_px * baseline), with
    # the Kinect's 7.5 cm baseline and 1/8-pixel disparity resolution.
    baseline: float = 0.075
    disparity_step: float = 0.125
    # Holes at depth edges: a pixel whose 3x3 neighbourhood spans more than edge_jump metres is
    # dropped with probability edge_hole_probability.
    edge_jump: float = 0.05
    edge_hole_probability: float = 0.5
    # Random isolated dropouts, probability per pixel.
    dropout_probability: float = 0.002
    # A band without depth at the image border, pixels: [left, right, top, bottom] (the
    # "disparity effect" that caused the paper's green-zone misses).
    border_px: list[int] = dc.field(default_factory=lambda: [8, 8, 4, 4])
    # Measurable range; outside it the Kinect reports no depth (0), m.
    min_range: float = 0.5
    max_range: float = 4.5


@dc.dataclass
class DetectorConfig:
    """The CNN head detector."""

    # Weights file (package:// or a path), loaded with torch.load(..., weights_only=True).
    weights: str = "package://barrierless/head_detector.pt"
    # Detections scoring below this are dropped.
    score_threshold: float = 0.5


@dc.dataclass
class TrackerConfig:
    """SORT: constant-velocity Kalman filter per head, Hungarian association."""

    # A track survives this many missed frames in a row, coasting on its prediction (marked
    # predicted); it is deleted at the next miss.
    max_age: int = 10
    # Frames a new track must be matched before it is reported.
    min_hits: int = 2
    # Largest distance between a track's prediction and a detection that may be matched, px.
    gating_px: float = 60.0
    # Kalman filter noise: measurement sigma (px) and acceleration sigma (px/s^2). The detector's
    # sub-pixel centres are good to about a pixel. The filter predicts for association and for
    # coasting through missed frames; a matched track reports its detection, not the filter.
    measurement_sigma_px: float = 1.5
    acceleration_sigma_px: float = 800.0


@dc.dataclass
class PerceptionConfig:
    """The rendered perception chain (used when Scenario.perception == "rendered")."""

    # Head radius, m: where the estimator starts, and what it keeps when a head's outline gives
    # no radius of its own (no clear depth edge; see position_estimator.head_silhouette_radius).
    head_radius: float = 0.11
    # Slots in the estimator's operator_states output (the most operators tracked at once).
    max_operators: int = 6
    # Time from frame capture to estimated positions (the chain's compute time), s.
    processing_latency: float = 0.015625
    detector: DetectorConfig = dc.field(default_factory=DetectorConfig)
    tracker: TrackerConfig = dc.field(default_factory=TrackerConfig)


@dc.dataclass
class Scenario:
    """One run of the cell. Every field of every run lives here."""

    # Model directives of the cell (floor, table, UR3, gripper, camera frame).
    directives_file: str = "package://barrierless/cell.dmd.yaml"
    # The robot's routine.
    routine: RobotRoutine = dc.field(default_factory=RobotRoutine)
    # The robot's acceleration limits.
    robot_limits: RobotLimits = dc.field(default_factory=RobotLimits)
    # People in the cell.
    operators: list[Operator] = dc.field(default_factory=list)
    # Operation mode: "static" (green 100 %, yellow 50 %, red category-2 stop).
    mode: str = "static"
    # Speed scales of the static mode.
    static_mode: StaticModeTable = dc.field(default_factory=StaticModeTable)
    # SSM inputs; the zone boundaries are computed from them.
    ssm: SsmParameters = dc.field(default_factory=SsmParameters)
    # Where the operator positions come from: "ground_truth" (the scene itself, sampled at the
    # camera's fps) or "rendered" (depth camera -> head detector -> tracker -> estimator).
    perception: str = "ground_truth"
    # The overhead depth camera (Drake's CameraConfig schema).
    camera: CameraConfig = dc.field(default_factory=default_camera)
    # The camera's depth error model.
    depth_noise: DepthNoise = dc.field(default_factory=DepthNoise)
    # Detector, tracker and estimator settings.
    perception_config: PerceptionConfig = dc.field(default_factory=PerceptionConfig)
    # Periods.
    rates: Rates = dc.field(default_factory=Rates)
    # The MultibodyPlant (Drake's schema). A 4 ms step (two per controller cycle): the cell
    # has no contact (the robot's own pairs are filtered, see diagrams/cell.py), and the
    # position-tracking error matches the 1 ms step's (benchmarks/bench_simulate.py).
    plant_config: MultibodyPlantConfig = dc.field(
        default_factory=lambda: MultibodyPlantConfig(
            time_step=0.004, discrete_contact_approximation="lagged"
        )
    )
    # Simulated time, s.
    duration: float = 20.0
    # Seed of every random draw of the run.
    random_seed: int = 0


class ScenarioError(ValueError):
    """A scenario that cannot be run. The message names the source, the field and the value."""

    def __init__(self, source: str, field: str, value: object, problem: str):
        self.source = source
        self.field = field
        self.value = value
        self.problem = problem
        super().__init__(f"{source}: {field}={value!r}: {problem}")


def resolve_scenario_path(name_or_file: str) -> pathlib.Path:
    """Maps a scenario name (``one_operator``) or a file path to an existing YAML file.

    Raises:
        ScenarioError: neither a shipped scenario name nor a readable file.
    """
    path = pathlib.Path(name_or_file)
    if path.suffix not in (".yaml", ".yml"):
        shipped = SCENARIOS_DIR / f"{name_or_file}.yaml"
        if shipped.is_file():
            return shipped
    if path.is_file():
        return path
    known = ", ".join(sorted(p.stem for p in SCENARIOS_DIR.glob("*.yaml")))
    raise ScenarioError(
        str(name_or_file),
        "scenario",
        name_or_file,
        f"no such file, and not a shipped scenario (shipped: {known})",
    )


def _type_name(tp: object) -> str:
    return getattr(tp, "__name__", str(tp))


def _check_yaml_against_schema(data: object, tp: object, field: str, source: str) -> None:
    """Walks raw YAML data against a schema type; raises ScenarioError on the first mismatch."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(tp) if a is not type(None)]
        if data is None:
            return
        tp = options[0]
        origin = typing.get_origin(tp)
    if dc.is_dataclass(tp):
        if not isinstance(data, dict):
            raise ScenarioError(
                source, field or "<top>", data, f"expected a mapping ({tp.__name__})"
            )
        hints = typing.get_type_hints(tp)
        for key, value in data.items():
            path = f"{field}.{key}" if field else str(key)
            if key not in hints:
                known = ", ".join(hints)
                raise ScenarioError(source, path, value, f"unknown field (known: {known})")
            _check_yaml_against_schema(value, hints[key], path, source)
        return
    if hasattr(tp, "__fields__") and isinstance(tp, type):  # a Drake struct (CameraConfig, ...)
        if not isinstance(data, dict):
            raise ScenarioError(source, field, data, f"expected a mapping ({tp.__name__})")
        hints = {f.name: f.type for f in tp.__fields__}
        for key, value in data.items():
            path = f"{field}.{key}" if field else str(key)
            if key not in hints:
                known = ", ".join(hints)
                raise ScenarioError(source, path, value, f"unknown field (known: {known})")
            # Nested Drake types (transforms, focal-length variants) are left to Drake's loader.
            if hints[key] in (bool, int, float, str):
                _check_yaml_against_schema(value, hints[key], path, source)
        return
    if origin is list:
        if not isinstance(data, list):
            raise ScenarioError(source, field, data, "expected a list")
        (item_type,) = typing.get_args(tp)
        for i, item in enumerate(data):
            _check_yaml_against_schema(item, item_type, f"{field}[{i}]", source)
        return
    if tp is bool:
        if not isinstance(data, bool):
            raise ScenarioError(source, field, data, "expected true or false")
        return
    if tp is int:
        if isinstance(data, bool) or not isinstance(data, int):
            raise ScenarioError(source, field, data, "expected an integer")
        return
    if tp is float:
        if isinstance(data, bool) or not isinstance(data, int | float):
            raise ScenarioError(source, field, data, "expected a number")
        return
    if tp is str:
        if not isinstance(data, str):
            raise ScenarioError(source, field, data, "expected a string")
        return
    raise TypeError(f"schema type {_type_name(tp)} at {field} is not handled")  # a schema bug


class _TagTolerantLoader(yaml.SafeLoader):
    """A safe loader that reads Drake's type tags (!Rpy, !FocalLength, ...) as plain nodes."""


def _construct_tagged(loader: yaml.SafeLoader, suffix: str, node: yaml.Node) -> object:
    if isinstance(node, yaml.MappingNode):
        return loader.construct_mapping(node, deep=True)
    if isinstance(node, yaml.SequenceNode):
        return loader.construct_sequence(node, deep=True)
    return loader.construct_scalar(node)


_TagTolerantLoader.add_multi_constructor("!", _construct_tagged)


def _parse_yaml(text: str, source: str) -> object:
    try:
        return yaml.load(text, Loader=_TagTolerantLoader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else "YAML"
        raise ScenarioError(source, where, text.strip()[:60], f"not valid YAML ({e})") from None


def _drake_load(text: str, defaults: Scenario, source: str) -> Scenario:
    from pydrake.common.yaml import yaml_load_typed

    try:
        return yaml_load_typed(schema=Scenario, data=text, defaults=defaults)
    except (RuntimeError, ValueError, TypeError) as e:  # what the pre-check did not catch
        message = " ".join(str(e).split())  # one line
        if len(message) > 300:
            message = message[:297] + "..."
        raise ScenarioError(source, "scenario", text.strip()[:60], message) from None


def load_scenario(
    name_or_file: str | None = None, *, scenario_text: str = "", check: bool = True
) -> Scenario:
    """Loads a scenario file (or the defaults), then applies YAML override text.

    Args:
        name_or_file: a shipped scenario name (see ``models/scenarios``) or a YAML file; None
            starts from the defaults of :class:`Scenario`.
        scenario_text: YAML text whose fields replace those of the file (lists are replaced
            whole), e.g. ``"{duration: 5, mode: static}"``.
        check: also run :func:`validate_scenario`.

    Returns:
        The loaded scenario.

    Raises:
        ScenarioError: a missing file, invalid YAML, an unknown field, a wrong type or an
            invalid value; the message names the source, field and value.
    """
    scenario = Scenario()
    source = "<defaults>"
    if name_or_file is not None:
        path = resolve_scenario_path(name_or_file)
        source = str(path)
        try:
            text = path.read_text()
        except OSError as e:
            raise ScenarioError(
                source, "scenario", str(path), f"cannot read ({e.strerror})"
            ) from None
        data = _parse_yaml(text, source)
        if data is None:
            data = {}
        _check_yaml_against_schema(data, Scenario, "", source)
        scenario = _drake_load(text, scenario, source)
    if scenario_text.strip():
        text_source = f"{source} + --scenario_text"
        data = _parse_yaml(scenario_text, text_source)
        if data is not None:
            _check_yaml_against_schema(data, Scenario, "", text_source)
            scenario = _drake_load(scenario_text, scenario, text_source)
        source = text_source
    if check:
        validate_scenario(scenario, source=source)
    return scenario


def scenario_ssm(scenario: Scenario) -> SsmResult:
    """The SSM distances (zone boundaries) of a scenario."""
    p = scenario.ssm
    return compute_ssm(
        human_speed=p.human_speed,
        robot_speed=p.robot_speed,
        reaction_time=p.reaction_time,
        stop_time=p.stop_time,
        clearance=p.clearance,
        robot_reach=p.robot_reach,
        intrusion_distance=p.intrusion_distance,
        operator_position_uncertainty=p.operator_position_uncertainty,
        robot_position_uncertainty=p.robot_position_uncertainty,
    )


def _require(ok: bool, source: str, field: str, value: object, problem: str) -> None:
    if not ok:
        raise ScenarioError(source, field, value, problem)


def _finite(x: float) -> bool:
    return isinstance(x, int | float) and math.isfinite(x)


@functools.cache
def read_floor_bounds(
    floor_urdf: pathlib.Path = MODELS_DIR / "floor.urdf",
) -> tuple[tuple[float, float], tuple[float, float]]:
    """((x_min, x_max), (y_min, y_max)) of the floor model's collision box, world frame.

    The floor is welded to the world at the identity (models/cell.dmd.yaml).
    """
    import xml.etree.ElementTree as ET

    collision = ET.parse(floor_urdf).getroot().find("link/collision")
    size = [float(v) for v in collision.find("geometry/box").get("size").split()]
    origin = collision.find("origin")
    xyz = [float(v) for v in origin.get("xyz").split()] if origin is not None else [0.0, 0.0, 0.0]
    return (
        (xyz[0] - size[0] / 2, xyz[0] + size[0] / 2),
        (xyz[1] - size[1] / 2, xyz[1] + size[1] / 2),
    )


def validate_scenario(
    scenario: Scenario,
    *,
    source: str = "<scenario>",
    floor_bounds: tuple[tuple[float, float], tuple[float, float]] | None = None,
) -> None:
    """Checks the values of a loaded scenario.

    Args:
        scenario: the scenario.
        source: the file (and override) it came from, for the messages.
        floor_bounds: ((x_min, x_max), (y_min, y_max)) of the floor; None reads them from the
            floor model of the cell.

    Raises:
        ScenarioError: the first invalid value found.
    """
    s = scenario
    _require(s.mode in MODES, source, "mode", s.mode, f"must be one of {MODES}")
    _require(
        s.perception in PERCEPTIONS,
        source,
        "perception",
        s.perception,
        f"must be one of {PERCEPTIONS}",
    )
    _require(_finite(s.duration) and s.duration > 0, source, "duration", s.duration, "must be > 0")
    _require(
        _finite(s.camera.fps) and s.camera.fps > 0,
        source,
        "camera.fps",
        s.camera.fps,
        "must be > 0",
    )
    for name in ("control_period", "log_period", "visualization_period"):
        value = getattr(s.rates, name)
        _require(_finite(value) and value > 0, source, f"rates.{name}", value, "must be > 0")
    step = s.plant_config.time_step
    _require(
        _finite(step) and step > 0,
        source,
        "plant_config.time_step",
        step,
        "must be > 0 (the cell needs a discrete plant)",
    )
    _require(
        s.rates.control_period >= step,
        source,
        "rates.control_period",
        s.rates.control_period,
        f"must be >= plant_config.time_step={step!r}",
    )
    for name in ("green", "yellow"):
        value = getattr(s.static_mode, name)
        _require(
            _finite(value) and 0 <= value <= 1,
            source,
            f"static_mode.{name}",
            value,
            "must be in [0, 1]",
        )
    for f in dc.fields(SsmParameters):
        value = getattr(s.ssm, f.name)
        _require(_finite(value) and value >= 0, source, f"ssm.{f.name}", value, "must be >= 0")
    _require(s.ssm.human_speed > 0, source, "ssm.human_speed", s.ssm.human_speed, "must be > 0")
    _require(
        s.ssm.clearance > 0,
        source,
        "ssm.clearance",
        s.ssm.clearance,
        "must be > 0, or S_b = S_a + clearance is not beyond S_a",
    )
    _require(
        len(s.robot_limits.acceleration) == 6
        and all(_finite(a) and a > 0 for a in s.robot_limits.acceleration),
        source,
        "robot_limits.acceleration",
        s.robot_limits.acceleration,
        "must be 6 numbers > 0",
    )
    r = s.routine
    _require(len(r.home_q) == 6, source, "routine.home_q", r.home_q, "must have 6 joint positions")
    for name in ("pick_xyz", "place_xyz"):
        value = getattr(r, name)
        _require(
            len(value) == 3 and all(_finite(v) for v in value),
            source,
            f"routine.{name}",
            value,
            "must be 3 numbers [x, y, z]",
        )
    _require(
        r.approach_height >= 0, source, "routine.approach_height", r.approach_height, "must be >= 0"
    )
    _require(r.dwell >= 0, source, "routine.dwell", r.dwell, "must be >= 0")
    if r.joint_waypoints:
        for i, q in enumerate(r.joint_waypoints):
            _require(
                len(q) == 6,
                source,
                f"routine.joint_waypoints[{i}]",
                q,
                "must have 6 joint positions",
            )
        _require(
            len(r.joint_waypoints) >= 2 and r.joint_waypoints[0] == r.joint_waypoints[-1],
            source,
            "routine.joint_waypoints",
            r.joint_waypoints,
            "must be a closed loop of >= 2 waypoints (first == last)",
        )
        _require(
            len(r.joint_gripper_closed) in (0, len(r.joint_waypoints)),
            source,
            "routine.joint_gripper_closed",
            r.joint_gripper_closed,
            f"must be empty or have one entry per joint waypoint ({len(r.joint_waypoints)})",
        )
    if floor_bounds is None:
        floor_bounds = read_floor_bounds()
    (x_min, x_max), (y_min, y_max) = floor_bounds
    names = set()
    for i, op in enumerate(s.operators):
        where = f"operators[{i}]"
        _require(op.name not in names, source, f"{where}.name", op.name, "is used twice")
        names.add(op.name)
        _require(
            _finite(op.height) and 0.5 <= op.height <= 2.5,
            source,
            f"{where}.height",
            op.height,
            "must be in [0.5, 2.5] m",
        )
        _require(
            _finite(op.body_radius) and op.body_radius > 0,
            source,
            f"{where}.body_radius",
            op.body_radius,
            "must be > 0",
        )
        _require(
            _finite(op.head_radius) and 0 < op.head_radius < op.height / 2,
            source,
            f"{where}.head_radius",
            op.head_radius,
            "must be > 0 and < height / 2",
        )
        _require(
            _finite(op.start_time) and op.start_time >= 0,
            source,
            f"{where}.start_time",
            op.start_time,
            "must be >= 0",
        )
        _require(len(op.path) >= 1, source, f"{where}.path", op.path, "needs at least one waypoint")
        for j, point in enumerate(op.path):
            pw = f"{where}.path[{j}]"
            _require(
                len(point.xy) == 2 and all(_finite(v) for v in point.xy),
                source,
                f"{pw}.xy",
                point.xy,
                "must be 2 numbers [x, y]",
            )
            x, y = point.xy
            _require(
                x_min <= x <= x_max and y_min <= y <= y_max,
                source,
                f"{pw}.xy",
                point.xy,
                f"is off the floor (x in [{x_min:g}, {x_max:g}], y in [{y_min:g}, {y_max:g}])",
            )
            _require(
                _finite(point.speed) and point.speed >= 0,
                source,
                f"{pw}.speed",
                point.speed,
                "must be >= 0",
            )
            if j < len(op.path) - 1:
                _require(
                    point.speed > 0,
                    source,
                    f"{pw}.speed",
                    point.speed,
                    "must be > 0 to reach the next waypoint",
                )
                _require(
                    point.speed <= 3.0,
                    source,
                    f"{pw}.speed",
                    point.speed,
                    "must be <= 3.0 m/s (a running person; ISO 13855 uses 1.6-2.0 m/s)",
                )
            _require(
                _finite(point.pause) and point.pause >= 0,
                source,
                f"{pw}.pause",
                point.pause,
                "must be >= 0",
            )
    # The zone boundaries must be computable (S_b > S_a is guaranteed by clearance > 0 above).
    try:
        scenario_ssm(s)
    except ValueError as e:
        raise ScenarioError(source, "ssm", dc.asdict(s.ssm), str(e)) from None


def scenario_to_yaml(scenario: Scenario) -> str:
    """The scenario as YAML text (what a run actually used), loadable again with load_scenario."""
    from pydrake.common.yaml import yaml_dump_typed

    return yaml_dump_typed(scenario)
