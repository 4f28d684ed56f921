"""The ``verification`` block of a Scenario (`barrierless.scenario`): how `barrierless verify`
draws its trials (`barrierless.verification.sampler`), every field commented, SI units."""

import dataclasses as dc


@dc.dataclass
class Crouching:
    """Crouching walkers in `barrierless verify` (VerificationConfig.crouching)."""

    # At every stop of at least 1 s (an approach's dwell at the table, a random walk's pause)
    # an operator crouches with this probability...
    probability: float = 0.5
    # ...his head top lowered to a height drawn uniformly from this range, m (PathPoint.crouch:
    # down over 0.7 s, up over 0.7 s).
    top_range: list[float] = dc.field(default_factory=lambda: [1.00, 1.30])


@dc.dataclass
class VerificationConfig:
    """How `barrierless verify` draws its trials (verification/sampler.py), SI units.

    Each operator of a trial either walks the ISO 13855 worst case, a straight approach at
    approach_speed toward the robot from a bearing, or a random walk with turns and pauses.
    Nobody walks through the keep-out footprint (the table): a walk ends where the body meets
    it; reaching in is what the intrusion distance ssm.intrusion_distance (C) stands for.
    """

    # Simulated time of one trial, s.
    trial_duration: float = 10.0
    # Operators in one trial: drawn uniformly from [operators_min, operators_max].
    operators_min: int = 1
    operators_max: int = 3
    # Share of the operators that walk the straight worst-case approach (the others walk
    # randomly).
    approach_fraction: float = 0.7
    # Approach speed (ISO 13855: 1.6 m/s; 2.0 m/s for short distances), m/s.
    approach_speed: float = 1.6
    # Bearings an approach may come from: [from, to] intervals in degrees, counter-clockwise
    # from world +x about the robot base axis (e.g. [[-180, 0]] for the -y half only); empty:
    # all 360 degrees. Restrict it to the bearings a cell leaves open (fences, walls).
    bearings_deg: list[list[float]] = dc.field(default_factory=list)
    # Where every walker enters (an approach and a random walk alike): its horizontal distance
    # from the robot base axis, m.
    start_distance: float = 2.6
    # After reaching the table an approaching operator stands there for a time drawn from
    # this range, then walks back out, s.
    dwell_range: list[float] = dc.field(default_factory=lambda: [0.5, 3.0])
    # Standing heights (top of the head) and body radii drawn uniformly from these ranges, m.
    height_range: list[float] = dc.field(default_factory=lambda: [1.50, 1.95])
    body_radius_range: list[float] = dc.field(default_factory=lambda: [0.18, 0.26])
    # Random walks: speeds (m/s) and pauses (s) per waypoint from these ranges, and at most
    # this many turns (waypoints after the first) inside the floor region walk_region.
    walk_speed_range: list[float] = dc.field(default_factory=lambda: [0.5, 1.6])
    walk_pause_range: list[float] = dc.field(default_factory=lambda: [0.0, 2.0])
    walk_turns_max: int = 4
    # Operators who crouch at some of their stops (Crouching); None (default): nobody
    # crouches.
    crouching: Crouching | None = None
    # [x_min, x_max, y_min, y_max] of the floor the random walks stay in, world frame, m.
    walk_region: list[float] = dc.field(default_factory=lambda: [-2.6, 2.6, -2.6, 2.6])
    # [x_min, x_max, y_min, y_max] of the footprint nobody walks into (world frame, m); empty:
    # the table top of the cell's model (models/table.urdf, welded at the world origin).
    keep_out: list[float] = dc.field(default_factory=list)
