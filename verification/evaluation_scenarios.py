"""The recordings the zone evaluation simulates: operators walking through every zone.

:func:`make_evaluation_scenario` draws a one-camera recording from a seed (1 to 3 operators
in view, one per half of the image at a time, each visiting green, yellow and red targets with
pauses); :func:`draw_duties` and :func:`place_operators` are shared with the several-camera
recordings of :mod:`barrierless.verification.fused_eval`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from barrierless.scenario import Operator, PathPoint, Scenario, scenario_ssm
from barrierless.scenario_loading import load_scenario
from barrierless.systems.operators import WalkingPath
from barrierless.systems.pinhole import camera_pose, deproject_pixels, intrinsic_matrix

# Least gap between two operators' bodies in a generated recording, m.
MIN_OPERATOR_GAP_M = 0.05
# Head radii of the generated operators, m. The estimator assumes one radius for every head
# (PerceptionConfig.head_radius, 0.11 m); real heads differ, so the recordings do too.
HEAD_RADIUS_RANGE_M = (0.10, 0.12)


def visible_region_xy(scenario: Scenario, head_height: float, *, margin_px: int = 40) -> np.ndarray:
    """Corners (4, 2) of the floor-plane region whose points, at `head_height`, the camera sees
    (the image shrunk by `margin_px`)."""
    camera = scenario.camera
    K = intrinsic_matrix(camera)
    X_WC = camera_pose(camera)  # the default camera hangs on the world frame
    corners = np.array(
        [
            [margin_px, margin_px],
            [camera.width - margin_px, margin_px],
            [camera.width - margin_px, camera.height - margin_px],
            [margin_px, camera.height - margin_px],
        ],
        dtype=float,
    )
    depth = X_WC.translation()[2] - head_height  # camera looks straight down
    return deproject_pixels(K, X_WC, corners, np.full(4, depth))[:, 0:2]


def _draw_point(rng, lo, hi, band: tuple[float, float], radius: float) -> list[float]:
    """A point in the box [lo, hi] whose base distance lies inside `band` and whose body (of
    `radius`) clears the 1.2 m x 0.8 m table centred under the base."""
    for _ in range(5000):
        xy = rng.uniform(lo, hi)
        d = float(np.hypot(*xy))
        clear_of_table = abs(xy[0]) > 0.6 + radius or abs(xy[1]) > 0.4 + radius
        if band[0] + 0.05 < d <= band[1] - 0.02 and clear_of_table:
            return [float(xy[0]), float(xy[1])]
    raise RuntimeError(f"no point with a base distance in {band} is in view of the camera")


def walk_positions(operator: Operator, times: np.ndarray) -> np.ndarray:
    """(len(times), 2) floor positions of ``operator`` at ``times`` (parked before his start
    and after his walk)."""
    path = WalkingPath.from_waypoints(
        xy=[p.xy for p in operator.path],
        speeds=[p.speed for p in operator.path],
        pauses=[p.pause for p in operator.path],
        start_time=operator.start_time,
    )
    return np.array([path.position(t) for t in times])


def walk_on(rng, path: list[PathPoint], xy, t: float) -> float:
    """Appends a walk to ``xy`` to ``path`` (its speed 0.6-1.6 m/s and pause 0 / 0.5 / 1 s drawn
    from ``rng``) and returns the time ``t`` advanced by the walk there (at the previous
    point's speed) and the pause."""
    t += float(np.hypot(*np.subtract(xy, path[-1].xy))) / path[-1].speed
    point = PathPoint(
        xy=xy,
        speed=float(rng.uniform(0.6, 1.6)),
        pause=float(rng.choice([0.0, 0.0, 0.5, 1.0])),
    )
    path.append(point)
    return t + point.pause


def _draw_operator(rng, *, name, lo, hi, bands, park, window) -> Operator:
    """An operator who walks in from `park` (out of view) at window[0], visits green, yellow,
    red, yellow ... targets inside the box [lo, hi] until window[1], and walks back to `park`."""
    radius = float(rng.uniform(0.18, 0.24))
    path = [PathPoint(xy=list(park), speed=float(rng.uniform(0.8, 1.6)))]
    t = window[0]
    order = ("green", "yellow", "red", "yellow")
    while t < window[1]:
        for zone in order:
            t = walk_on(rng, path, _draw_point(rng, lo, hi, bands[zone], radius), t)
            if t >= window[1]:
                break
    path.append(PathPoint(xy=list(park)))
    return Operator(
        name=name,
        height=float(rng.uniform(1.55, 1.95)),
        body_radius=radius,
        head_radius=float(rng.uniform(*HEAD_RADIUS_RANGE_M)),
        start_time=float(window[0]),
        path=path,
    )


def make_evaluation_scenario(*, seed: int, frames: int, base: Scenario | None = None) -> Scenario:
    """A rendered-perception scenario of `frames` camera frames: 1 to 3 operators walking, in view
    of the camera, through green, yellow and red zones (drawn from `seed`).

    People do not walk through one another: the view is split into a left and a right half
    (|x| >= body radius + gap/2 each side), one operator per half at a time; a third operator
    takes over the left half from the first half-way through the recording. Every path is
    checked, and redrawn if two bodies ever come closer than MIN_OPERATOR_GAP_M. Operators keep
    clear of the table, visit targets in each zone in turn with pauses, and wait out of view
    when not on duty; heights 1.55-1.95 m, body radii 0.18-0.24 m, head radii
    HEAD_RADIUS_RANGE_M, speeds 0.6-1.6 m/s.
    """
    scenario = dataclasses.replace(base or load_scenario("one_camera"), perception="rendered")
    if scenario.cameras:
        raise ValueError(
            "the one-camera recordings need a one-camera cell (e.g. the one_camera scenario, or "
            f"cameras: []); got {len(scenario.cameras)} cameras: record a cell with several "
            "with verification.covered_walks.make_covered_evaluation_scenario"
        )
    rng = np.random.default_rng([seed, 20261214])
    ssm = scenario_ssm(scenario)
    duration = frames / scenario.camera.fps
    region = visible_region_xy(scenario, 1.95)
    lo, hi = region.min(axis=0), region.max(axis=0)
    bands = {"red": (0.0, ssm.S_a_m), "yellow": (ssm.S_a_m, ssm.S_b_m), "green": (ssm.S_b_m, 9.0)}
    half_gap = 0.24 + MIN_OPERATOR_GAP_M / 2
    halves = {
        "left": (np.array([lo[0], lo[1]]), np.array([-half_gap, hi[1]])),
        "right": (np.array([half_gap, lo[1]]), np.array([hi[0], hi[1]])),
    }
    park_y = lo[1] - 0.9  # out of view, beyond the image's far edge
    operators = place_operators(
        draw_duties(rng, duration, park_y),
        duration=duration,
        attempts=500,
        seed=seed,
        draw=lambda name, half, park, window: _draw_operator(
            rng,
            name=name,
            lo=halves[half][0],
            hi=halves[half][1],
            bands=bands,
            park=park,
            window=window,
        ),
    )
    return dataclasses.replace(scenario, operators=operators, duration=duration, random_seed=seed)


def draw_duties(rng: np.random.Generator, duration: float, park_y: float) -> list[tuple]:
    """Who walks when: 1 to 3 operators, (half, parking point, (start, end) time) each; one per
    half at a time, a third taking over the left half half-way (recordings of 12 s or more)."""
    count = int(rng.integers(1, 4))
    if duration < 12.0:  # too short for the left half to change hands
        count = min(count, 2)
    duties = [("left", (-0.40, park_y), (float(rng.uniform(0.0, 2.0)), duration))]
    if count >= 2:
        duties.append(("right", (0.40, park_y), (float(rng.uniform(0.0, 4.0)), duration)))
    if count == 3:  # the left half changes hands half-way
        duties[0] = ("left", (-0.40, park_y), (duties[0][2][0], duration / 2))
        duties.append(("left", (-0.95, park_y), (duration / 2 + 3.0, duration)))
    return duties


def place_operators(
    duties, *, duration: float, attempts: int, seed: int, draw, restarts: int = 20
) -> list[Operator]:
    """One operator per duty, ``draw(name, half, park, window)`` (None: no walk found) redrawn
    until its walk keeps MIN_OPERATOR_GAP_M from every body placed before it. When one finds no
    clear walk in ``attempts`` draws (the ones placed before it block every way, e.g. a first
    operator still walking back when the third walks in), all of them are drawn again, up to
    ``restarts`` times; a seed placed at the first pass draws as it always did.

    Raises:
        RuntimeError: No clear set of walks after ``restarts`` restarts.
    """
    times = np.arange(0.0, duration + 1e-9, 0.05)
    for _ in range(restarts + 1):
        operators = _placed(duties, times, attempts, draw)
        if operators is not None:
            return operators
    raise RuntimeError(
        f"seed {seed}: could not place {len(duties)} operators clear of one another "
        f"({restarts + 1} tries of {attempts} draws each)"
    )


def _placed(duties, times: np.ndarray, attempts: int, draw) -> list[Operator] | None:
    """One pass of :func:`place_operators`; None when an operator finds no clear walk."""
    operators: list[Operator] = []
    walks: list[np.ndarray] = []
    for i, (half, park, window) in enumerate(duties):
        for _ in range(attempts):
            operator = draw(f"op{i}", half, park, window)
            if operator is None:
                continue
            xy = walk_positions(operator, times)
            if all(
                np.min(np.linalg.norm(xy - other_xy, axis=1))
                >= operator.body_radius + other.body_radius + MIN_OPERATOR_GAP_M
                for other_xy, other in zip(walks, operators, strict=True)
            ):
                operators.append(operator)
                walks.append(xy)
                break
        else:
            return None
    return operators
