"""Shared pieces of the scenario's validation: the error helper, the floor's extent and the
checks of the verification block (kept apart so that `scenario_loading` stays one job)."""

import functools
import math
import pathlib
import xml.etree.ElementTree as ET

from barrierless.guards import first_crossing
from barrierless.scenario import (
    FUSIONS,
    LOCATOR_FITS,
    Scenario,
    ScenarioError,
    uses_world_tracker,
)

# The models folder: beside core/ in the repository (and an editable install), inside the
# barrierless package in a wheel. Found by path, not by importing barrierless.models (a layer up).
_HERE = pathlib.Path(__file__).resolve().parent
MODELS_DIR = _HERE / "models" if (_HERE / "models").is_dir() else _HERE.parent / "models"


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
    collision = ET.parse(floor_urdf).getroot().find("link/collision")
    size = [float(v) for v in collision.find("geometry/box").get("size").split()]
    origin = collision.find("origin")
    xyz = [float(v) for v in origin.get("xyz").split()] if origin is not None else [0.0, 0.0, 0.0]
    return (
        (xyz[0] - size[0] / 2, xyz[0] + size[0] / 2),
        (xyz[1] - size[1] / 2, xyz[1] + size[1] / 2),
    )


# The longest simulated run, s (a day; five seconds of CPU a simulated second or more).
MAX_DURATION_S = 86_400.0


def duration_problem(duration: float, control_period: float) -> str:
    """Why a simulated duration cannot serve ("" if it can): a number of seconds from one
    controller cycle (shorter runs end before the first speed command) to a day."""
    if not (_finite(duration) and control_period <= duration <= MAX_DURATION_S):
        return f"must be a number of seconds in [{control_period:g}, {MAX_DURATION_S:g}]"
    return ""


def _validate_verification(s: Scenario, source: str) -> None:
    v = s.verification

    def field(name: str) -> str:
        return f"verification.{name}"

    problem = duration_problem(v.trial_duration, s.rates.control_period)
    _require(not problem, source, field("trial_duration"), v.trial_duration, problem)
    _require(
        1 <= v.operators_min <= v.operators_max <= 6,
        source,
        # The field that breaks the rule (operators_min when it alone is out of range).
        field("operators_min" if not 1 <= v.operators_min <= 6 else "operators_max"),
        [v.operators_min, v.operators_max],
        "needs 1 <= operators_min <= operators_max <= 6",
    )
    _require(
        _finite(v.approach_fraction) and 0 <= v.approach_fraction <= 1,
        source,
        field("approach_fraction"),
        v.approach_fraction,
        "must be in [0, 1]",
    )
    _require(
        _finite(v.approach_speed) and 0 < v.approach_speed <= 3.0,
        source,
        field("approach_speed"),
        v.approach_speed,
        "must be in (0, 3] m/s",
    )
    for i, interval in enumerate(v.bearings_deg):
        _require(
            len(interval) == 2
            and all(_finite(b) for b in interval)
            and interval[0] < interval[1] <= interval[0] + 360,
            source,
            f"{field('bearings_deg')}[{i}]",
            interval,
            "must be [from, to] in degrees with from < to <= from + 360",
        )
    _require(
        _finite(v.start_distance) and v.start_distance > 0,
        source,
        field("start_distance"),
        v.start_distance,
        "must be > 0",
    )
    for name, low in (
        ("dwell_range", 0.0),
        ("height_range", 0.5),
        ("body_radius_range", 1e-9),
        ("walk_speed_range", 1e-9),
        ("walk_pause_range", 0.0),
    ):
        value = getattr(v, name)
        _require(
            len(value) == 2 and all(_finite(x) for x in value) and low <= value[0] <= value[1],
            source,
            field(name),
            value,
            f"must be [low, high] with {low:g} <= low <= high",
        )
    _require(
        v.height_range[1] <= 2.5, source, field("height_range"), v.height_range, "must be <= 2.5 m"
    )
    _require(
        v.walk_speed_range[1] <= 3.0,
        source,
        field("walk_speed_range"),
        v.walk_speed_range,
        "must be <= 3.0 m/s",
    )
    _require(
        v.walk_turns_max >= 1, source, field("walk_turns_max"), v.walk_turns_max, "must be >= 1"
    )
    if v.crouching is not None:
        c = v.crouching
        _require(
            _finite(c.probability) and 0 <= c.probability <= 1,
            source,
            field("crouching.probability"),
            c.probability,
            "must be in [0, 1]",
        )
        top = c.top_range
        _require(
            len(top) == 2
            and all(_finite(x) for x in top)
            and v.height_range[1] / 2 <= top[0] <= top[1] < v.height_range[0],
            source,
            field("crouching.top_range"),
            top,
            "must be [low, high] head-top heights, m, with half the tallest operator's height "
            f"({v.height_range[1] / 2:g}) <= low <= high < the shortest's "
            f"({v.height_range[0]:g}, verification.height_range)",
        )
    for name, allow_empty in (("walk_region", False), ("keep_out", True)):
        value = getattr(v, name)
        if allow_empty and not value:
            continue
        _require(
            len(value) == 4
            and all(_finite(x) for x in value)
            and value[0] < value[1]
            and value[2] < value[3],
            source,
            field(name),
            value,
            "must be [x_min, x_max, y_min, y_max] with x_min < x_max and y_min < y_max",
        )
    (x_min, x_max), (y_min, y_max) = read_floor_bounds()
    r = v.walk_region
    _require(
        x_min <= r[0] and r[1] <= x_max and y_min <= r[2] and r[3] <= y_max,
        source,
        field("walk_region"),
        r,
        f"is off the floor (x in [{x_min:g}, {x_max:g}], y in [{y_min:g}, {y_max:g}])",
    )


def validate_tracking(s: Scenario, source: str) -> None:
    """perception_config's estimator settings and the SORT tracker's (the ranges that
    systems/tracker.py checks again when the tracker is built)."""
    config = s.perception_config
    _require(
        _finite(config.head_radius) and config.head_radius > 0,
        source,
        "perception_config.head_radius",
        config.head_radius,
        "must be > 0",
    )
    _require(
        config.max_operators >= 1,
        source,
        "perception_config.max_operators",
        config.max_operators,
        "must be >= 1",
    )
    _require(
        _finite(config.processing_latency) and config.processing_latency >= 0,
        source,
        "perception_config.processing_latency",
        config.processing_latency,
        "must be >= 0",
    )
    t = config.tracker
    where = "perception_config.tracker"
    for name in ("gating_px", "measurement_sigma_px", "acceleration_sigma_px"):
        value = getattr(t, name)
        _require(_finite(value) and value > 0, source, f"{where}.{name}", value, "must be > 0")
    _require(t.max_age >= 0, source, f"{where}.max_age", t.max_age, "must be >= 0")
    _require(t.min_hits >= 1, source, f"{where}.min_hits", t.min_hits, "must be >= 1")
    _require(
        t.head_shape_hits >= 0,
        source,
        f"{where}.head_shape_hits",
        t.head_shape_hits,
        "must be >= 0",
    )
    # The continuation is the one-camera SORT chain's: with several cameras (or fusion: world)
    # the fused chain does not read it, and it is not held to the detector's threshold.
    _check_continue_score(
        s, source, f"{where}.continue_score", t.continue_score, not uses_world_tracker(s)
    )


def _check_continue_score(s: Scenario, source: str, field: str, value: float, read: bool) -> None:
    """A low-score continuation's ``continue_score``: 0 (off) or under the detector's threshold
    where its chain runs (``read``); elsewhere only in [0, 1)."""
    if not read:
        _require(
            _finite(value) and 0 <= value < 1, source, field, value, "must be in [0, 1) (0: off)"
        )
        return
    threshold = s.perception_config.detector.score_threshold
    _require(
        _finite(value) and (value == 0 or 0 < value < threshold),
        source,
        field,
        value,
        f"must be 0 (off) or in (0, perception_config.detector.score_threshold={threshold!r}): "
        "set it below the detector's threshold, or to 0",
    )


def validate_world_tracker(s: Scenario, source: str) -> None:
    """perception_config.fusion and the world tracker's settings."""
    config = s.perception_config
    _require(
        config.fusion in FUSIONS,
        source,
        "perception_config.fusion",
        config.fusion,
        f"must be one of {FUSIONS}",
    )
    _require(
        config.locator_fit in LOCATOR_FITS,
        source,
        "perception_config.locator_fit",
        config.locator_fit,
        f"must be one of {LOCATOR_FITS}",
    )
    w = config.world_tracker
    where = "perception_config.world_tracker"
    for name in ("merge_radius", "gating", "measurement_sigma", "acceleration_sigma"):
        value = getattr(w, name)
        _require(_finite(value) and value > 0, source, f"{where}.{name}", value, "must be > 0")
    for name in ("lost_timeout", "entry_margin", "interior_hold_after"):
        value = getattr(w, name)
        _require(_finite(value) and value >= 0, source, f"{where}.{name}", value, "must be >= 0")
    _require(w.max_age >= 0, source, f"{where}.max_age", w.max_age, "must be >= 0")
    _require(w.min_hits >= 1, source, f"{where}.min_hits", w.min_hits, "must be >= 1")
    _require(
        1 <= w.entry_min_hits <= w.min_hits,
        source,
        f"{where}.entry_min_hits",
        w.entry_min_hits,
        f"must be >= 1 and <= {where}.min_hits={w.min_hits!r}",
    )
    # The fused chain's continuation, held to the detector's threshold where that chain runs.
    _check_continue_score(
        s, source, f"{where}.continue_score", w.continue_score, uses_world_tracker(s)
    )


def validate_operators(
    s: Scenario,
    source: str = "<scenario>",
    floor_bounds: tuple[tuple[float, float], tuple[float, float]] | None = None,
) -> None:
    """The operators: names unique, heights, radii, start times, paths on the floor at walking
    speeds, and nobody walking through a guard. Part of ``validate_scenario``; a trial that
    changes only the operators (``CellDiagram.set_trial``) checks only these.

    Args:
        s: the scenario (its ``operators`` and ``guards`` are read).
        source: the file (and override) it came from, for the messages.
        floor_bounds: ((x_min, x_max), (y_min, y_max)) of the floor; None reads them from the
            floor model of the cell.

    Raises:
        ScenarioError: the first invalid value found.
    """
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
            if point.crouch is not None:
                _require(
                    _finite(point.crouch) and 0 <= point.crouch <= op.height / 2,
                    source,
                    f"{pw}.crouch",
                    point.crouch,
                    f"must be >= 0 and <= half the operator's height ({op.height / 2:g} m)",
                )
                _require(
                    point.crouch == 0 or point.pause > 0,
                    source,
                    f"{pw}.crouch",
                    point.crouch,
                    f"needs a pause > 0 at this waypoint to crouch in (pause is {point.pause!r})",
                )
    for i, op in enumerate(s.operators):
        crossing = first_crossing([p.xy for p in op.path], s.guards) if s.guards else None
        if crossing is not None:
            j, k = crossing
            _require(
                False,
                source,
                f"operators[{i}].path[{j}]",
                op.path[j].xy,
                f"walks from here to {op.path[j + 1].xy!r} through guards[{k}] "
                f"({s.guards[k].name!r}): nobody walks through a fence",
            )


def validate_routine(s: Scenario, source: str) -> None:
    """The pick-and-place routine: its poses and times finite, or a closed loop of joint
    waypoints (whether the arm reaches the poses is found when the routine is planned)."""
    r = s.routine
    _require(
        len(r.home_q) == 6 and all(_finite(q) for q in r.home_q),
        source,
        "routine.home_q",
        r.home_q,
        "must be 6 finite joint positions (rad)",
    )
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
        _finite(r.approach_height) and r.approach_height >= 0,
        source,
        "routine.approach_height",
        r.approach_height,
        "must be finite and >= 0",
    )
    _require(
        _finite(r.dwell) and r.dwell >= 0,
        source,
        "routine.dwell",
        r.dwell,
        "must be finite and >= 0",
    )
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
