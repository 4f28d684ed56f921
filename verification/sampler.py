"""Monte-Carlo trials of a cell: who walks where, drawn from (seed, index) alone.

Trial ``index`` of a run seeded ``seed`` draws everything from
``numpy.random.SeedSequence(seed, spawn_key=(index,))`` (the same sequence as
``SeedSequence(seed).spawn(index + 1)[index]``), so a trial is the same whichever worker runs
it, in whatever order, alone or in a batch.

Each operator of a trial walks one of two ways (``Scenario.verification``):

- the ISO 13855 worst case: a straight approach at ``approach_speed`` toward the robot base axis
  (the arm's moving parts sweep around it) from a bearing drawn uniformly over the allowed ones,
  starting at a time drawn uniformly over the routine's loop; the body stops where it meets the
  table or a guard (a fence, ``Scenario.guards``; reaching in is what the intrusion distance C
  stands for), stands there for a while and walks back out;
- a random walk: it enters at ``start_distance`` from the base axis, from a bearing drawn as an
  approach's, then walks to waypoints drawn over the floor, with turns, pauses and speeds drawn
  from their ranges; a leg that would enter the table or meet a guard ends where the body meets
  it.

With a ``crouching`` block a walker crouches at some of his stops of 1 s or more (the
approach's dwell at the table, a random walk's pauses), his head lowered to a drawn height;
the crouches are drawn from a stream of their own (the trial sequence's first child), so the
trials are those of the same run without crouching, with crouches added.

Every walker starts outside the protective area, as a real person enters a cell: nobody
appears next to the moving arm without having walked there (an earlier version started random
walks anywhere outside the table, even overlapping the gripper's sweep at t = 0).

This module is pure numpy and the scenario schema: no simulation, no Drake systems.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import pathlib
import xml.etree.ElementTree as ET
from collections.abc import Sequence

import numpy as np

from barrierless.guards import distance_to_rectangle, distance_to_segments
from barrierless.scenario import Operator, PathPoint, Scenario, scenario_ssm
from barrierless.scenario_checks import MODELS_DIR, read_floor_bounds

APPROACH = "approach"
RANDOM_WALK = "random_walk"
# Speed at which an approaching operator walks back out, m/s.
RETREAT_SPEED = 1.2
# Legs shorter than this are dropped from a random walk, m.
MIN_LEG_M = 0.05
# Resolution of the search for where a body meets the keep-out footprint, m.
CONTACT_STEP_M = 0.01


@functools.cache
def table_footprint(table_urdf: pathlib.Path = MODELS_DIR / "table.urdf") -> tuple:
    """(x_min, x_max, y_min, y_max) of the table top's collision box, world frame.

    The table is welded to the world at the identity (models/cell.dmd.yaml).
    """
    for collision in ET.parse(table_urdf).getroot().iter("collision"):
        if collision.get("name") == "top":
            size = [float(v) for v in collision.find("geometry/box").get("size").split()]
            origin = collision.find("origin")
            xyz = [float(v) for v in origin.get("xyz").split()] if origin is not None else [0, 0, 0]
            return (
                xyz[0] - size[0] / 2,
                xyz[0] + size[0] / 2,
                xyz[1] - size[1] / 2,
                xyz[1] + size[1] / 2,
            )
    raise ValueError(f"{table_urdf}: no collision named 'top'")


def keep_out_footprint(scenario: Scenario) -> tuple:
    """The footprint nobody walks into: ``verification.keep_out``, else the table top."""
    keep_out = scenario.verification.keep_out
    return tuple(float(v) for v in keep_out) if keep_out else table_footprint()


def walk_until_contact(
    p_start: np.ndarray,
    p_end: np.ndarray,
    rect: tuple,
    body_radius: float,
    guards: Sequence = (),
) -> tuple[np.ndarray, bool]:
    """Where a body of ``body_radius`` walking from p_start to p_end first meets ``rect`` or
    one of the ``guards`` (fences: their foot polylines, ``Scenario.guards``).

    Returns:
        (the point reached, whether the body met the footprint or a guard on the way). The
        point is the end when it did not, else the last point with the body clear of them (its
        surface within 1e-6 m of the first met). The path is sampled every CONTACT_STEP_M,
        well under any body's diameter, so no guard is stepped over.
    """
    p0, p1 = np.asarray(p_start, dtype=float), np.asarray(p_end, dtype=float)

    def clear_at(points: np.ndarray) -> np.ndarray:
        clear = distance_to_rectangle(points, rect) > body_radius
        if guards:
            clear &= distance_to_segments(points, guards) > body_radius
        return clear

    length = float(np.linalg.norm(p1 - p0))
    steps = max(1, int(math.ceil(length / CONTACT_STEP_M)))
    s = np.linspace(0.0, 1.0, steps + 1)
    clear = clear_at(p0 + s[:, None] * (p1 - p0))
    if clear.all():
        return p1, False
    first = int(np.argmin(clear))
    if first == 0:
        return p0, True
    lo, hi = s[first - 1], s[first]
    while (hi - lo) * length > 1e-6:
        mid = 0.5 * (lo + hi)
        if clear_at((p0 + mid * (p1 - p0))[None])[0]:
            lo = mid
        else:
            hi = mid
    return p0 + lo * (p1 - p0), True


def short_trial_warning(scenario: Scenario, duration: float) -> str:
    """The warning a run's output and its report carry when a trial of ``duration`` seconds is
    too short for the fastest walker to reach the red zone ("" when it is not): every walker
    enters at ``verification.start_distance`` from the base and walks at most
    ``approach_speed`` (or the random walks' fastest speed), so no such trial can show what
    happens once someone is in red, and a bound from them says nothing about contact."""
    v = scenario.verification
    S_a = scenario_ssm(scenario).S_a_m
    fastest = max(v.approach_speed, v.walk_speed_range[1])  # an approach or a random walk
    needed = max(v.start_distance - S_a, 0.0) / fastest
    if duration >= needed:
        return ""
    return (
        f"TRIALS TOO SHORT TO REACH THE ROBOT: a trial of {duration:g} s is shorter than the "
        f"{needed:.2f} s the fastest walker needs from his entry {v.start_distance:g} m from the "
        f"base to the red zone (S_a = {S_a:.3f} m at {fastest:g} m/s): nobody can come "
        "near the robot, and the run's bound says nothing about contact"
    )


def trial_seed_sequence(seed: int, index: int) -> np.random.SeedSequence:
    """The seed sequence of trial ``index`` (== ``SeedSequence(seed).spawn(index + 1)[index]``)."""
    if index < 0:
        raise ValueError(f"index={index!r} must be >= 0")
    return np.random.SeedSequence(int(seed), spawn_key=(int(index),))


@dataclasses.dataclass
class Trial:
    """One drawn trial.

    Attributes:
        seed: the run's seed.
        index: the trial's index in the run.
        noise_seed: the seed of the trial's sensor noise (the scenario's ``random_seed``).
        operators: who walks (scenario Operator entries).
        walkers: per operator, what was drawn (JSON-ready): ``kind`` (approach or
            random_walk), ``start_time_s``, ``phase`` (start time / routine period),
            ``height_m``, ``body_radius_m``, and for an approach ``bearing_deg``,
            ``speed_m_s``, ``stop_xy`` (where the body meets the table or a guard) and
            ``dwell_s``.
    """

    seed: int
    index: int
    noise_seed: int
    operators: list[Operator]
    walkers: list[dict]


def _uniform(rng: np.random.Generator, bounds) -> float:
    low, high = bounds
    return float(rng.uniform(low, high)) if high > low else float(low)


def draw_bearing_deg(rng: np.random.Generator, intervals) -> float:
    """A bearing drawn uniformly over the union of ``[from, to]`` intervals (empty: 360 deg)."""
    if not intervals:
        return float(rng.uniform(-180.0, 180.0))
    lengths = np.array([hi - lo for lo, hi in intervals], dtype=float)
    u = float(rng.uniform(0.0, lengths.sum()))
    k = int(min(np.searchsorted(np.cumsum(lengths), u, side="right"), len(lengths) - 1))
    bearing = intervals[k][0] + (u - (np.cumsum(lengths)[k] - lengths[k]))
    return float((bearing + 180.0) % 360.0 - 180.0)


def _on_floor(p: np.ndarray, margin: float = 0.01) -> np.ndarray:
    (x_min, x_max), (y_min, y_max) = read_floor_bounds()
    return np.array(
        [
            np.clip(p[0], x_min + margin, x_max - margin),
            np.clip(p[1], y_min + margin, y_max - margin),
        ]
    )


# The shortest stop at which a walker may crouch (VerificationConfig.crouching), s:
# time to go down and come up again (PathPoint.crouch).
CROUCH_MIN_PAUSE_S = 1.0


def approach_path(
    *,
    p_base_xy,
    bearing_deg: float,
    body_radius: float,
    speed: float,
    start_distance: float,
    dwell: float,
    rect: tuple,
    guards: Sequence = (),
) -> tuple[list[PathPoint], np.ndarray]:
    """The straight approach from ``bearing_deg`` toward the robot base axis: walk in at
    ``speed`` until the body meets ``rect`` or one of the ``guards``, stand there ``dwell`` s,
    walk back out.

    Returns:
        The path and the point where the body meets the footprint (or a guard).
    """
    p_base = np.asarray(p_base_xy, dtype=float)[:2]
    direction = np.array([math.cos(math.radians(bearing_deg)), math.sin(math.radians(bearing_deg))])
    p_start = _on_floor(p_base + start_distance * direction)
    p_stop, _ = walk_until_contact(p_start, p_base, rect, body_radius, guards)
    path = [
        PathPoint(xy=p_start.tolist(), speed=float(speed)),
        PathPoint(xy=p_stop.tolist(), speed=RETREAT_SPEED, pause=float(dwell)),
        PathPoint(xy=p_start.tolist()),
    ]
    return path, p_stop


def _approach(rng, scenario: Scenario, p_base: np.ndarray, rect, radius: float):
    v = scenario.verification
    bearing = draw_bearing_deg(rng, v.bearings_deg)
    dwell = _uniform(rng, v.dwell_range)
    path, p_stop = approach_path(
        p_base_xy=p_base,
        bearing_deg=bearing,
        body_radius=radius,
        speed=v.approach_speed,
        start_distance=v.start_distance,
        dwell=dwell,
        rect=rect,
        guards=scenario.guards,
    )
    drawn = {
        "bearing_deg": bearing,
        "speed_m_s": v.approach_speed,
        "stop_xy": p_stop.tolist(),
        "dwell_s": dwell,
    }
    return path, drawn


def _random_walk(rng, scenario: Scenario, p_base: np.ndarray, rect, radius: float):
    v = scenario.verification
    x_min, x_max, y_min, y_max = v.walk_region
    bearing = math.radians(draw_bearing_deg(rng, v.bearings_deg))
    entry = _on_floor(p_base + v.start_distance * np.array([math.cos(bearing), math.sin(bearing)]))

    def free_point() -> np.ndarray:
        for _ in range(1000):
            p = np.array([rng.uniform(x_min, x_max), rng.uniform(y_min, y_max)])
            if distance_to_rectangle(p, rect) > radius + 0.05:
                return p
        raise ValueError(
            f"verification.walk_region={v.walk_region!r}: no room outside the keep-out {rect!r}"
        )

    points = [entry]
    turns = int(rng.integers(1, v.walk_turns_max + 1))
    for _ in range(turns):
        reached, _ = walk_until_contact(points[-1], free_point(), rect, radius, scenario.guards)
        if np.linalg.norm(reached - points[-1]) >= MIN_LEG_M:
            points.append(reached)
    if len(points) == 1:  # every leg ran into the table (or a fence) at once: stand still
        points.append(points[0])
    path = [
        PathPoint(
            xy=p.tolist(),
            speed=_uniform(rng, v.walk_speed_range),
            pause=_uniform(rng, v.walk_pause_range),
        )
        for p in points
    ]
    return path, {"waypoints": len(points), "entry_bearing_deg": math.degrees(bearing)}


def _crouches(rng, crouching, path: list[PathPoint], height: float):
    """The path with a crouch at each stop of at least CROUCH_MIN_PAUSE_S drawn with
    probability ``crouching.probability`` (head top lowered to a height drawn from
    ``crouching.top_range``; both drawn at every such stop), and the crouches' head-top
    heights."""
    crouched, tops = [], []
    for point in path:
        if point.pause >= CROUCH_MIN_PAUSE_S:
            crouch = rng.uniform() < crouching.probability
            top = _uniform(rng, crouching.top_range)
            if crouch:
                point = dataclasses.replace(point, crouch=height - top)
                tops.append(top)
        crouched.append(point)
    return crouched, tops


def sample_trial(
    scenario: Scenario, *, seed: int, index: int, routine_period: float, p_base_xy
) -> Trial:
    """Draws trial ``index`` of a run seeded ``seed`` (see the module docstring).

    Args:
        scenario: the cell's scenario; its ``verification`` block says how to draw.
        seed: the run's seed.
        index: the trial's index (>= 0).
        routine_period: the robot routine's loop duration, s (start times are uniform over it).
        p_base_xy: the robot base's horizontal position in the world, m.

    Returns:
        The trial.
    """
    if not routine_period > 0:
        raise ValueError(f"routine_period={routine_period!r} must be > 0")
    sequence = trial_seed_sequence(seed, index)
    noise_seed = int(sequence.generate_state(1)[0] & 0x7FFFFFFF)
    rng = np.random.default_rng(sequence)
    v = scenario.verification
    rect = keep_out_footprint(scenario)
    p_base = np.asarray(p_base_xy, dtype=float)[:2]
    count = int(rng.integers(v.operators_min, v.operators_max + 1))
    # The crouches from a stream of their own (the trial's first child sequence), so that a
    # run with crouching walks the same trials as one without, only crouching.
    crouch_rng = np.random.default_rng(sequence.spawn(1)[0]) if v.crouching else None
    operators, walkers = [], []
    for k in range(count):
        kind = APPROACH if rng.uniform() < v.approach_fraction else RANDOM_WALK
        height = _uniform(rng, v.height_range)
        radius = _uniform(rng, v.body_radius_range)
        start_time = float(rng.uniform(0.0, routine_period))
        if kind == APPROACH:
            path, drawn = _approach(rng, scenario, p_base, rect, radius)
        else:
            path, drawn = _random_walk(rng, scenario, p_base, rect, radius)
        if v.crouching is not None:
            path, drawn["crouch_tops_m"] = _crouches(crouch_rng, v.crouching, path, height)
        operators.append(
            Operator(
                name=f"op{k}",
                height=height,
                body_radius=radius,
                start_time=start_time,
                path=path,
            )
        )
        walkers.append(
            {
                "kind": kind,
                "start_time_s": start_time,
                "phase": start_time / routine_period,
                "height_m": height,
                "body_radius_m": radius,
                **drawn,
            }
        )
    return Trial(
        seed=int(seed),
        index=int(index),
        noise_seed=noise_seed,
        operators=operators,
        walkers=walkers,
    )
