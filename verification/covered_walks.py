"""The operators' walks of the recordings on a cell with several cameras (`evaluate zones` on
the covered cell): 1 to 3 people walking all round the robot, from one camera's view into the
next, on halves of the floor, crossing it, or as a pair walking together
(:func:`make_covered_evaluation_scenario`; the recordings and their evaluation are
`verification.fused_eval`)."""

from __future__ import annotations

import dataclasses

import numpy as np

from barrierless.diagrams.fused_perception import cell_geometry
from barrierless.diagrams.safety_controller import robot_model, uses_world_tracker
from barrierless.scenario import (
    Operator,
    PathPoint,
    Scenario,
    camera_rate,
    scenario_ssm,
    scene_cameras,
)
from barrierless.scenario_checks import read_floor_bounds
from barrierless.systems.covered_area import CellGeometry
from barrierless.verification.evaluation_scenarios import (
    HEAD_RADIUS_RANGE_M,
    MIN_OPERATOR_GAP_M,
    draw_duties,
    place_operators,
    walk_on,
    walk_positions,
)

# Green targets lie this far beyond S_b at most, m.
_GREEN_DEPTH_M = 0.35
# Step along a path segment at which it is checked (table clearance, view), m.
_SEGMENT_STEP_M = 0.05


def _clear_of_table(xy: np.ndarray, radius: float) -> np.ndarray:
    """(N,) whether bodies of ``radius`` at xy (N, 2) clear the 1.2 m x 0.8 m table under the
    base (the cell's table, as the one-camera recordings assume)."""
    xy = np.asarray(xy).reshape(-1, 2)
    return (np.abs(xy[:, 0]) > 0.6 + radius) | (np.abs(xy[:, 1]) > 0.4 + radius)


def _segment(a, b, steps: int | None = None) -> np.ndarray:
    """Points from a to b at most _SEGMENT_STEP_M apart (or ``steps`` points)."""
    if steps is None:
        steps = max(2, int(np.ceil(np.hypot(*np.subtract(b, a)) / _SEGMENT_STEP_M)) + 1)
    return np.linspace(a, b, steps)


def _seen(cell: CellGeometry, xy: np.ndarray, height: float) -> np.ndarray:
    """(N,) whether some camera gives depth at the head centres of heads at xy (N, 2)."""
    points = np.column_stack([xy, np.full(len(xy), height - cell.head_radius)])
    seen = np.zeros(len(points), bool)
    for footprint in cell.footprints:
        seen |= footprint.sees(points)
    return seen


def _draw_target(rng, *, sign, x_min, band, start, radius, height, cell, tries=300):
    """A point of the distance ``band`` on one side of the floor (``sign``; None: either, drawn
    per try) that a body of ``radius`` walks to straight from ``start`` (None: the table's side)
    clear of the table, seen by some camera all along at head ``height``; None if ``tries``
    draws find none."""
    either = sign is None
    for _ in range(tries):
        if either:
            sign = float(rng.choice([-1.0, 1.0]))
        bearing = rng.uniform(-np.pi / 2, np.pi / 2)
        d = rng.uniform(band[0] + 0.05, band[1] - 0.02)
        xy = cell.p_WBase_xy + d * np.array([sign * np.cos(bearing), np.sin(bearing)])
        if sign * (xy[0] - cell.p_WBase_xy[0]) < x_min:
            continue
        line = xy[None] if start is None else _segment(start, xy)
        if _clear_of_table(line, radius).all() and _seen(cell, line, height).all():
            return [float(xy[0]), float(xy[1])]
    return None


def _crouch_at(rng, path: list[PathPoint], t: float, *, height: float, cell) -> float:
    """With probability CROUCH_P, the operator crouches at the waypoint just reached (the last
    of ``path``): his pause there is drawn from CROUCH_PAUSE_S and his head top lowered to a
    height drawn from CROUCH_TOP_M, if some camera gives depth at his head there. Returns ``t``
    advanced by the longer pause."""
    if rng.random() >= CROUCH_P:
        return t
    pause, top = float(rng.uniform(*CROUCH_PAUSE_S)), float(rng.uniform(*CROUCH_TOP_M))
    point = path[-1]
    if not _seen(cell, np.array([point.xy]), top)[0]:
        return t
    path[-1] = dataclasses.replace(point, pause=pause, crouch=height - top)
    return t + pause - point.pause


def _draw_covered_operator(
    rng, *, name, half, bands, park, window, cell, crouching=False
) -> Operator | None:
    """An operator who walks in from `park` at window[0] and visits green, yellow, red, yellow
    ... targets at any bearing on its half of the floor (x <= -half or x >= half) until
    window[1], along straight segments that clear the table and that the cameras see all along
    (at his head height), then walks back to `park` (round the table's end). A target the
    straight walk cannot reach is approached by up to 5 detours through the yellow zone; None
    if that fails. ``crouching``: he may crouch at each target (:func:`_crouch_at`)."""
    sign, x_min = half
    radius = float(rng.uniform(0.18, 0.24))
    height = float(rng.uniform(1.55, 1.95))
    path = [PathPoint(xy=list(park), speed=float(rng.uniform(0.8, 1.6)))]
    t = window[0]
    order = ("green", "yellow", "red", "yellow")
    draw = dict(sign=sign, x_min=x_min, radius=radius, height=height, cell=cell)

    while t < window[1]:
        for zone in order:
            start = None if len(path) == 1 else path[-1].xy  # entered from out of view
            xy = _draw_target(rng, band=bands[zone], start=start, **draw)
            for _ in range(5):
                if xy is not None:
                    break
                detour = _draw_target(rng, band=bands["yellow"], start=start, **draw)
                if detour is None:
                    return None
                t = walk_on(rng, path, detour, t)
                start = detour
                xy = _draw_target(rng, band=bands[zone], start=start, **draw)
            if xy is None:
                return None
            t = walk_on(rng, path, xy, t)
            if crouching:
                t = _crouch_at(rng, path, t, height=height, cell=cell)
            if t >= window[1]:
                break
    if not _clear_of_table(_segment(path[-1].xy, park), radius).all():
        # Out round the table's end first (on the side he is on), then back to the park.
        side = sign if sign is not None else float(np.sign(path[-1].xy[0] - cell.p_WBase_xy[0]))
        path.append(PathPoint(xy=[side * 1.3, path[-1].xy[1]], speed=path[-1].speed))
    path.append(PathPoint(xy=list(park)))
    return Operator(
        name=name,
        height=height,
        body_radius=radius,
        head_radius=float(rng.uniform(*HEAD_RADIUS_RANGE_M)),
        start_time=float(window[0]),
        path=path,
    )


# How the multi-camera recordings' operators walk: "halves" (each on his own side of the floor,
# x < 0 or x > 0), "crossing" (each anywhere round the robot, targets drawn on either side:
# people pass one another, closer than on the halves, and under one another's cameras) or
# "together" (two people walk as a pair, side by side or one a little ahead, their bodies
# TOGETHER_GAP_M apart at every waypoint, a short person beside a tall one as often as not) or
# "crouching" (crossing walks whose people crouch at some of their targets, see CROUCH_P).
COVERED_WALKS = ("halves", "crossing", "together", "crouching")
# A "crouching" walker crouches at a target with this probability, pausing there for a time
# drawn from CROUCH_PAUSE_S (s), his head top lowered to a height drawn from CROUCH_TOP_M (m:
# the held-out frames' crouching heads, down to the cameras' lowest head height).
CROUCH_P = 0.4
CROUCH_PAUSE_S = (2.0, 4.0)
CROUCH_TOP_M = (1.00, 1.30)
# The gap between the bodies of a pair of "together" walks, m (bodies' cylinders; their
# shoulders and arms come closer).
TOGETHER_GAP_M = (MIN_OPERATOR_GAP_M, 0.15)
# Head heights of a pair's second person, m (the sampler's 1.50-1.95 m: down to a 5th
# percentile woman's stature).
COMPANION_HEIGHT_RANGE_M = (1.50, 1.95)
# Times at which a third walker's walk is checked against the pair's, s apart.
_CHECK_STEP_S = 0.05
# The widest gap between a pair's bodies while they walk from one waypoint to the next, m.
_PAIR_WALKING_GAP_M = 0.5
# The fastest a pair's second person walks to keep up (ISO 13855's 2.0 m/s), m/s.
_PAIR_MAX_SPEED_M_S = 2.0


def _companion(rng, leader: Operator, *, name: str, cell: CellGeometry, floor) -> Operator | None:
    """A second person who walks with ``leader``: at each of the leader's waypoints he stands
    a gap drawn from ``TOGETHER_GAP_M`` (once) from the leader's body, in the direction nearest
    the one before (drawn at the start; 15 degree steps) that keeps him clear of the table and,
    where the leader is on the floor (not parked beyond it) or in some camera's view, on the
    floor or in view too (at his own head height). Between waypoints he walks straight in the
    leader's time (his speeds set to match, at most 2 m/s; the two pause together), their
    bodies MIN_OPERATOR_GAP_M to ``_PAIR_WALKING_GAP_M`` apart all the way. His own height and
    radii. None if a waypoint has no such place."""
    radius = float(rng.uniform(0.18, 0.24))
    height = float(rng.uniform(*COMPANION_HEIGHT_RANGE_M))
    gap = float(rng.uniform(*TOGETHER_GAP_M))
    distance = leader.body_radius + radius + gap
    angle = float(rng.uniform(-np.pi, np.pi))
    radii = leader.body_radius + radius
    (x_min, x_max), (y_min, y_max) = floor
    turns = np.radians(np.arange(0, 181, 15))
    turns = np.concatenate([[0.0], np.ravel(np.column_stack([turns[1:], -turns[1:]]))])
    points: list[PathPoint] = []
    for k, p in enumerate(leader.path):
        lead_seen = bool(_seen(cell, np.array([p.xy]), leader.height)[0])
        lead_on_floor = x_min <= p.xy[0] <= x_max and y_min <= p.xy[1] <= y_max
        for turn in turns:
            q = np.add(p.xy, distance * np.array([np.cos(angle + turn), np.sin(angle + turn)]))
            on_floor = x_min <= q[0] <= x_max and y_min <= q[1] <= y_max
            if lead_on_floor and not on_floor:
                continue
            if lead_seen and not _seen(cell, q[None], height)[0]:
                continue
            if k > 0:
                a, b = leader.path[k - 1], p
                length = np.hypot(*np.subtract(b.xy, a.xy))
                own_length = np.hypot(*np.subtract(q, points[-1].xy))
                # Both walks sampled at the same instants, points at most _SEGMENT_STEP_M apart.
                n = max(2, int(np.ceil(max(length, own_length) / _SEGMENT_STEP_M)) + 1)
                lead, own = _segment(a.xy, b.xy, n), _segment(points[-1].xy, q, n)
                apart = np.linalg.norm(own - lead, axis=1) - radii
                # The same time for both walks (a standing leader: nobody moves).
                speed = a.speed * own_length / length if length > 1e-9 else a.speed
                clear = _clear_of_table(lead, leader.body_radius)
                if not (
                    np.all(apart >= MIN_OPERATOR_GAP_M - 1e-9)
                    and np.all(apart <= _PAIR_WALKING_GAP_M)
                    and _clear_of_table(own[clear], radius).all()
                    and speed <= _PAIR_MAX_SPEED_M_S
                    and (length > 1e-9 or own_length <= 1e-9)
                ):
                    continue
                points[-1] = dataclasses.replace(points[-1], speed=float(speed))
            elif not _clear_of_table(q[None], radius)[0]:
                continue
            angle += turn
            points.append(PathPoint(xy=[float(v) for v in q], speed=p.speed, pause=p.pause))
            break
        else:
            return None
    return Operator(
        name=name,
        height=height,
        body_radius=radius,
        head_radius=float(rng.uniform(*HEAD_RADIUS_RANGE_M)),
        start_time=leader.start_time,
        path=points,
    )


def _draw_together(rng, *, duration: float, park_y: float, cell, draw, attempts: int, seed: int):
    """Two people walking as a pair from the start (the first drawn as a crossing walk, the
    second his :func:`_companion`), and with one draw in three a third walking alone from
    half-way (clear of both by MIN_OPERATOR_GAP_M)."""
    floor = read_floor_bounds()
    times = np.arange(0.0, duration + 1e-9, _CHECK_STEP_S)
    window = (float(rng.uniform(0.0, 2.0)), duration)
    alone = rng.random() < 1.0 / 3.0 and duration >= 12.0
    for _ in range(attempts):
        leader = draw("op0", (-0.40, park_y), window)
        if leader is None:
            continue
        for _ in range(20):
            companion = _companion(rng, leader, name="op1", cell=cell, floor=floor)
            if companion is not None:
                break
        else:
            continue
        if not alone:
            return [leader, companion]
        pair = [(walk_positions(o, times), o.body_radius) for o in (leader, companion)]
        for _ in range(attempts):
            third = draw("op2", (0.95, park_y), (duration / 2 + 3.0, duration))
            if third is None:
                continue
            xy = walk_positions(third, times)
            if all(
                np.min(np.linalg.norm(xy - other, axis=1))
                >= third.body_radius + r + MIN_OPERATOR_GAP_M
                for other, r in pair
            ):
                return [leader, companion, third]
    raise RuntimeError(f"seed {seed}: could not draw a pair walking together")


def make_covered_evaluation_scenario(
    *, seed: int, frames: int, base: Scenario, walks: str = "halves"
) -> Scenario:
    """A rendered-perception recording of `frames` frame-sets on a cell with several cameras:
    1 to 3 operators walk all round the robot through green, yellow and red zones, from one
    camera's view into the next (drawn from `seed`).

    As :func:`barrierless.verification.evaluation_scenarios.make_evaluation_scenario`, but the
    halves are the floor's x < 0 and x > 0 sides (each at every bearing on its side), so that
    people pass under several cameras: one operator per half at a time, a third takes over the
    left half half-way; targets are drawn until the straight walk to them clears the table and
    stays where some camera gives depth at the operator's head height; green targets lie at
    most 0.35 m beyond S_b. People start and end parked out of view, 3.3 m south of the base.
    With ``walks="crossing"`` (:data:`COVERED_WALKS`) every target is drawn on either side, so
    people cross the floor and pass one another (their bodies still keep MIN_OPERATOR_GAP_M);
    with ``walks="together"`` two people walk a crossing walk as a pair, bodies
    ``TOGETHER_GAP_M`` apart at every waypoint (:func:`_companion`), and in one recording in
    three (of 12 s or more) a third walks alone from half-way; ``walks="crouching"`` walks
    crossing walks whose people crouch at some targets (:func:`_crouch_at`).
    """
    if walks not in COVERED_WALKS:
        raise ValueError(f"walks={walks!r} must be one of {COVERED_WALKS}")
    if len(scene_cameras(base)) < 2 and not uses_world_tracker(base):
        raise ValueError(
            "the multi-camera recordings need a scenario with several cameras (cameras: [...]) "
            f"or perception_config.fusion: world; got {len(scene_cameras(base))} camera(s)"
        )
    scenario = dataclasses.replace(base, perception="rendered")
    rng = np.random.default_rng([seed, 20261216])
    ssm = scenario_ssm(scenario)
    fps, _ = camera_rate(scenario)
    duration = frames / fps
    cell = cell_geometry(scenario, robot_model(scenario))
    bands = {
        "red": (0.0, ssm.S_a_m),
        "yellow": (ssm.S_a_m, ssm.S_b_m),
        "green": (ssm.S_b_m, ssm.S_b_m + _GREEN_DEPTH_M),
    }
    half_gap = 0.24 + MIN_OPERATOR_GAP_M / 2
    halves = {"left": (-1.0, half_gap), "right": (1.0, half_gap)}
    if walks != "halves":
        halves = {"left": (None, 0.0), "right": (None, 0.0)}
    park_y = float(cell.p_WBase_xy[1]) - 3.3

    def draw(name, half, park, window):
        return _draw_covered_operator(
            rng,
            name=name,
            half=halves[half],
            bands=bands,
            park=park,
            window=window,
            cell=cell,
            crouching=walks == "crouching",
        )

    if walks == "together":
        operators = _draw_together(
            rng,
            duration=duration,
            park_y=park_y,
            cell=cell,
            attempts=200,
            seed=seed,
            draw=lambda name, park, window: draw(name, "left", park, window),
        )
    else:
        operators = place_operators(
            draw_duties(rng, duration, park_y),
            duration=duration,
            attempts=200,
            seed=seed,
            draw=draw,
        )
    return dataclasses.replace(scenario, operators=operators, duration=duration, random_seed=seed)
