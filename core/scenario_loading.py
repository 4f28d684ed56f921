"""Loading, checking and writing a Scenario (the schema is in `barrierless.scenario`).

A scenario is a YAML file loaded with Drake's ``yaml_load_typed`` into
:class:`barrierless.scenario.Scenario`, then optionally overridden by YAML text
(``--scenario_text``). Before Drake sees the data, the raw YAML is walked against the dataclass
schema so that an unknown field or a wrong type is reported with its file, its field path
(``operators[0].path[2].speed``) and its value; after loading, :func:`validate_scenario` checks
the values (speeds >= 0, S_b > S_a, paths on the floor ...).
"""

import dataclasses as dc
import pathlib
import re
import types
import typing

import yaml
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

from barrierless.camera_checks import validate_cameras
from barrierless.scenario import (
    ARMS,
    DETECTOR_KINDS,
    MODES,
    PERCEPTIONS,
    Scenario,
    ScenarioError,
    SsmParameters,
    protective_radius,
    scenario_ssm,
)
from barrierless.scenario_checks import (
    MODELS_DIR,
    _finite,
    _require,
    _validate_verification,
    duration_problem,
    validate_operators,
    validate_routine,
    validate_tracking,
    validate_world_tracker,
)
from barrierless.scenario_files import validate_scenario_files

SCENARIOS_DIR = MODELS_DIR / "scenarios"
# The largest random_seed: integers a double holds exactly (the cameras' seed parameter is one;
# systems/camera.py checks the same range).
MAX_SEED = 2**53
_MAX_REACH_M = 5.0  # ssm.robot_reach: a value past it is a unit slip (mm for m), not an arm
# The largest protective radius (S_b, or reach + C + v_h x response) of a cell, m: the floor
# models are metres across; past this the ssm block holds a unit slip.
MAX_PROTECTIVE_RADIUS_M = 20.0
_EXPONENT_NUMBER = re.compile(r"[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+")
# MultibodyPlantConfig's discrete_contact_approximation values ("" = Drake's default).
_CONTACT_APPROXIMATIONS = ("", "tamsi", "sap", "similar", "lagged")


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
    problem = "is a folder, not a scenario file" if path.is_dir() else "no such file"
    raise ScenarioError(
        str(name_or_file),
        "scenario",
        name_or_file,
        f"{problem}, and not a shipped scenario (shipped: {known})",
    )


def _type_name(tp: object) -> str:
    return getattr(tp, "__name__", str(tp))


def _is_struct(tp: object) -> bool:
    """A dataclass or a Drake struct (CameraConfig, Transform, ...): loaded from a mapping."""
    return dc.is_dataclass(tp) or (isinstance(tp, type) and hasattr(tp, "__fields__"))


def _struct_options(tp: object) -> tuple:
    """The options of a sum type whose options are all structs (else empty)."""
    if typing.get_origin(tp) not in (typing.Union, types.UnionType):
        return ()
    options = tuple(a for a in typing.get_args(tp) if a is not type(None))
    return options if all(_is_struct(a) for a in options) else ()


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
            # Nested structs (a transform, a colour) are walked too, and a sum of structs (the
            # focal-length variants, the rotations) must be a mapping; their tagged contents
            # and the other nested Drake types (vectors, renderer parameters) are left to
            # Drake's loader.
            if hints[key] in (bool, int, float, str) or _is_struct(hints[key]):
                _check_yaml_against_schema(value, hints[key], path, source)
            elif _struct_options(hints[key]) and value is not None and not isinstance(value, dict):
                names = " or ".join(_type_name(t) for t in _struct_options(hints[key]))
                raise ScenarioError(source, path, value, f"expected a mapping ({names})")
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
        # A number in exponent form without a point (1e3, 5e-1) is a string to PyYAML's YAML
        # 1.1 rule and a number to Drake's loader, which reads the field.
        exponent = isinstance(data, str) and _EXPONENT_NUMBER.fullmatch(data) is not None
        if isinstance(data, bool) or not (isinstance(data, int | float) or exponent):
            raise ScenarioError(source, field, data, "expected a number")
        return
    if tp is str:
        if not isinstance(data, str):
            raise ScenarioError(source, field, data, "expected a string")
        return
    raise TypeError(f"schema type {_type_name(tp)} at {field} is not handled")  # a schema bug


class _TagTolerantLoader(yaml.SafeLoader):
    """A safe loader that reads Drake's type tags (!Rpy, !FocalLength, ...) as plain nodes and
    refuses a key given twice in one mapping (YAML keeps the last one silently: a second
    ``duration:`` further down a file would override the first unseen)."""

    def construct_mapping(self, node, deep=False):
        seen = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if not isinstance(key, str) or key == "<<":  # merge keys are PyYAML's to resolve
                continue
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None,
                    None,
                    f"key {key!r} given twice (first on line {seen[key] + 1})",
                    key_node.start_mark,
                )
            seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep=deep)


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
        reason = " ".join(str(e).split())  # PyYAML's message runs over lines: one line
        raise ScenarioError(
            source, where, text.strip()[:60], f"not valid YAML ({reason})"
        ) from None


def _drake_load(text: str, defaults: Scenario, source: str) -> Scenario:
    try:
        return yaml_load_typed(schema=Scenario, data=text, defaults=defaults)
    except AssertionError as e:  # Drake's loader asserts a mapping where a struct goes
        value = e.args[0] if e.args else text.strip()[:60]
        problem = (
            "refused by Drake's YAML loader"
            if isinstance(value, dict)
            else "a field holds this where a mapping belongs"
        )
        raise ScenarioError(source, "scenario", value, problem) from None
    except (RuntimeError, ValueError, TypeError, yaml.YAMLError) as e:  # what the pre-check
        message = " ".join(str(e).split())  # did not catch, on one line
        if len(message) > 300:
            message = message[:297] + "..."
        raise ScenarioError(source, "scenario", text.strip()[:60], message) from None


# The single-camera fields that `cameras` replaces: a file (and its overrides) sets one or the other.
_SINGLE_CAMERA_FIELDS = ("camera", "depth_noise")


def _note_camera_fields(data: dict, source: str, sets: dict) -> None:
    """Records which source set `camera`, `depth_noise` and a non-empty `cameras`, and to what."""
    for name in (*_SINGLE_CAMERA_FIELDS, "cameras"):
        if name not in data:
            continue
        if name == "cameras" and not data[name]:
            sets.pop(name, None)  # `cameras: []` in an override returns to the one camera
        else:
            sets[name] = (source, data[name])


def _check_camera_fields(sets: dict, source: str) -> None:
    """Refuses `cameras` together with `camera` or `depth_noise`, whichever source set them."""
    if "cameras" not in sets:
        return
    for name in _SINGLE_CAMERA_FIELDS:
        if name in sets:
            where, value = sets[name]
            raise ScenarioError(
                where,
                name,
                value,
                f"is given together with cameras (in {sets['cameras'][0]}): put each camera "
                "and its depth_noise in cameras, or use camera and depth_noise alone",
            )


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
    camera_fields = {}  # which source set `camera`, `depth_noise`, `cameras` (non-empty)
    if name_or_file is not None:
        path = resolve_scenario_path(name_or_file)
        source = str(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as e:
            raise ScenarioError(
                source, "scenario", str(path), f"cannot read ({e.strerror})"
            ) from None
        except UnicodeDecodeError as e:
            raise ScenarioError(
                source,
                "scenario",
                str(path),
                f"is not UTF-8 text ({e.reason} at byte {e.start}): not a YAML scenario",
            ) from None
        data = _parse_yaml(text, source)
        if data is not None:  # an empty file (or only comments) is the defaults
            _check_yaml_against_schema(data, Scenario, "", source)
            _note_camera_fields(data, source, camera_fields)
            scenario = _drake_load(text, scenario, source)
    if scenario_text.strip():
        text_source = f"{source} + --scenario_text"
        data = _parse_yaml(scenario_text, text_source)
        if data is not None:
            _check_yaml_against_schema(data, Scenario, "", text_source)
            _note_camera_fields(data, text_source, camera_fields)
            scenario = _drake_load(scenario_text, scenario, text_source)
        source = text_source
    _check_camera_fields(camera_fields, source)
    if "cameras" not in camera_fields and camera_fields:
        # A file or override that sets `camera` or `depth_noise` runs the one-camera cell.
        scenario = dc.replace(scenario, cameras=[])
    if check:
        validate_scenario(scenario, source=source)
    return scenario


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
    _require(s.station.arm in ARMS, source, "station.arm", s.station.arm, f"must be one of {ARMS}")
    detector = s.perception_config.detector
    _require(
        detector.kind in DETECTOR_KINDS,
        source,
        "perception_config.detector.kind",
        detector.kind,
        f"must be one of {DETECTOR_KINDS}",
    )
    _require(
        _finite(detector.score_threshold) and 0 <= detector.score_threshold <= 1,
        source,
        "perception_config.detector.score_threshold",
        detector.score_threshold,
        "must be in [0, 1]",
    )
    _require(
        _finite(detector.min_head_separation) and 0 <= detector.min_head_separation <= 0.5,
        source,
        "perception_config.detector.min_head_separation",
        detector.min_head_separation,
        "must be in [0, 0.5] m (0: off)",
    )
    _require(
        _finite(detector.robot_margin) and 0 <= detector.robot_margin <= 0.1,
        source,
        "perception_config.detector.robot_margin",
        detector.robot_margin,
        "must be in [0, 0.1] m (0: off)",
    )
    _require(
        isinstance(s.random_seed, int)
        and not isinstance(s.random_seed, bool)
        and 0 <= s.random_seed <= MAX_SEED,
        source,
        "random_seed",
        s.random_seed,
        "must be an integer in [0, 2^53]",
    )
    validate_cameras(s, source)
    validate_tracking(s, source)
    validate_world_tracker(s, source)
    validate_scenario_files(s, source)
    for name in ("control_period", "log_period", "visualization_period"):
        value = getattr(s.rates, name)
        _require(_finite(value) and value > 0, source, f"rates.{name}", value, "must be > 0")
    problem = duration_problem(s.duration, s.rates.control_period)
    _require(not problem, source, "duration", s.duration, problem)
    approximation = s.plant_config.discrete_contact_approximation
    _require(
        approximation in _CONTACT_APPROXIMATIONS,
        source,
        "plant_config.discrete_contact_approximation",
        approximation,
        f"must be one of {list(_CONTACT_APPROXIMATIONS)}",
    )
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
    for name in ("green", "yellow", "red"):
        value = getattr(s.dynamic_mode, name)
        _require(
            _finite(value) and 0 <= value <= 1,
            source,
            f"dynamic_mode.{name}",
            value,
            "must be in [0, 1]",
        )
    for name in ("stop_distance", "operator_radius"):
        value = getattr(s.dynamic_mode, name)
        _require(
            _finite(value) and value >= 0, source, f"dynamic_mode.{name}", value, "must be >= 0"
        )
    _require(
        s.dynamic_mode.operator_radius > 0,
        source,
        "dynamic_mode.operator_radius",
        s.dynamic_mode.operator_radius,
        "must be > 0",
    )
    _require(
        s.dynamic_mode.all_links or len(s.dynamic_mode.monitored_links) > 0,
        source,
        "dynamic_mode.monitored_links",
        s.dynamic_mode.monitored_links,
        "must name at least one body (or set all_links: true)",
    )
    for name in ("green", "yellow", "red"):
        value = getattr(s.avoidance_mode, name)
        _require(
            _finite(value) and 0 <= value <= 1,
            source,
            f"avoidance_mode.{name}",
            value,
            "must be in [0, 1]",
        )
    for name in ("margin", "horizon", "planning_budget", "velocity_window"):
        value = getattr(s.avoidance_mode, name)
        _require(
            _finite(value) and value > 0, source, f"avoidance_mode.{name}", value, "must be > 0"
        )
    for name in ("restart_delay", "chatter_window"):
        value = getattr(s.stops, name)
        _require(_finite(value) and value >= 0, source, f"stops.{name}", value, "must be >= 0")
    for f in dc.fields(SsmParameters):
        value = getattr(s.ssm, f.name)
        _require(_finite(value) and value >= 0, source, f"ssm.{f.name}", value, "must be >= 0")
    _require(s.ssm.human_speed > 0, source, "ssm.human_speed", s.ssm.human_speed, "must be > 0")
    _require(
        s.ssm.robot_reach <= _MAX_REACH_M,
        source,
        "ssm.robot_reach",
        s.ssm.robot_reach,
        f"must be <= {_MAX_REACH_M:g} m (metres: the longest industrial arms reach about 4 m)",
    )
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
    deceleration = s.stops.deceleration
    _require(
        len(deceleration) == 6 and all(_finite(d) and d > 0 for d in deceleration),
        source,
        "stops.deceleration",
        deceleration,
        "must be 6 numbers > 0 (rad/s^2)",
    )
    _require(
        all(d >= a for d, a in zip(deceleration, s.robot_limits.acceleration, strict=False)),
        source,
        "stops.deceleration",
        deceleration,
        f"must be >= robot_limits.acceleration={s.robot_limits.acceleration!r} joint by joint "
        "(a category-2 stop no gentler than the routine's own speed changes)",
    )
    validate_routine(s, source)
    for k, guard in enumerate(s.guards):
        where = f"guards[{k}]"
        _require(
            len(guard.points) >= 2
            and all(len(p) == 2 and all(_finite(v) for v in p) for p in guard.points),
            source,
            f"{where}.points",
            guard.points,
            "must be a polyline of at least 2 points [x, y]",
        )
        for name in ("height", "thickness"):
            value = getattr(guard, name)
            _require(_finite(value) and value > 0, source, f"{where}.{name}", value, "must be > 0")
    heights = s.coverage.head_heights
    _require(
        len(heights) == 2 and all(_finite(h) for h in heights) and 0 < heights[0] <= heights[1],
        source,
        "coverage.head_heights",
        heights,
        "must be [lowest, highest] with 0 < lowest <= highest",
    )
    for name in ("height_step", "grid_step"):
        value = getattr(s.coverage, name)
        _require(_finite(value) and value > 0, source, f"coverage.{name}", value, "must be > 0")
        limit = s.perception_config.head_radius if name == "grid_step" else None
        problem = coverage_step_problem(value, limit)
        _require(not problem, source, f"coverage.{name}", value, problem)
    validate_operators(s, source, floor_bounds)
    _validate_verification(s, source)
    # The zone boundaries must be computable (S_b > S_a is guaranteed by clearance > 0 above).
    try:
        scenario_ssm(s)
    except ValueError as e:
        raise ScenarioError(source, "ssm", dc.asdict(s.ssm), str(e)) from None
    # A length in mm or a time in ms passes every check above and gives zones of kilometres
    # (the coverage check's grid over them would take more memory than any machine has).
    radius = protective_radius(s)
    _require(
        radius <= MAX_PROTECTIVE_RADIUS_M,
        source,
        "ssm",
        dc.asdict(s.ssm),
        f"gives a protective radius of {radius:.4g} m (S_b, or the reach plus C plus v_h times "
        f"the response time), over {MAX_PROTECTIVE_RADIUS_M:g} m: a length in mm or a time in "
        "ms for metres and seconds?",
    )


# The finest coverage grid, m: finer ones cost memory by the square and resolve nothing a head
# could hide in.
MIN_COVERAGE_STEP_M = 0.005


def coverage_step_problem(step_m: float, head_radius_m: float | None) -> str:
    """Why a coverage grid or height step cannot serve ("" if it can): at least
    :data:`MIN_COVERAGE_STEP_M`, and a floor grid's at most the head radius (then every place
    a head fits holds a grid point, and no blind pocket falls between two of them; None: no
    upper bound, as for the height step)."""
    if head_radius_m is not None and step_m > head_radius_m:
        return (
            f"must be at most the head radius perception_config.head_radius={head_radius_m!r} m "
            "(a coarser grid can step over a blind place a head fits in)"
        )
    if step_m < MIN_COVERAGE_STEP_M:
        return f"must be at least {MIN_COVERAGE_STEP_M} m"
    return ""


def scenario_to_yaml(scenario: Scenario) -> str:
    """The scenario as YAML text (what a run actually used), loadable again with load_scenario.

    With ``cameras`` the unused single-camera fields (their defaults) are left out: the loader
    refuses a text that gives both."""
    text = yaml_dump_typed(scenario)
    if not scenario.cameras:
        return text
    kept, skipping = [], False
    for line in text.splitlines(keepends=True):
        if line[:1] not in (" ", "\t", "\n", "#", "-") and line.strip():
            skipping = line.split(":", 1)[0] in _SINGLE_CAMERA_FIELDS
        if not skipping:
            kept.append(line)
    return "".join(kept)
