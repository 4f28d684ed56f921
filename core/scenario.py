"""The typed Scenario: the single source of truth for one run of the cell (its schema).

A scenario is a YAML file loaded with Drake's ``yaml_load_typed`` into :class:`Scenario`
(`barrierless.scenario_loading` loads, checks and writes it). Every field is commented here,
the ``verification`` block's in `barrierless.verification_config`.

All quantities are SI: metres, seconds, radians. The world frame W has its origin on the floor
directly below the robot base, +z up.
"""

import dataclasses as dc
import math

from pydrake.multibody.plant import MultibodyPlantConfig
from pydrake.systems.sensors import CameraConfig

from barrierless.camera_layouts import covered_cell_cameras, default_camera
from barrierless.ssm import SsmResult, compute_ssm
from barrierless.verification_config import VerificationConfig

MODES = ("static", "dynamic", "dynamic_iso", "avoidance")
PERCEPTIONS = ("ground_truth", "rendered", "surrogate")
ARMS = ("dynamic", "kinematic")  # Scenario.station.arm
DETECTOR_KINDS = ("cnn", "geometric", "cnn_or_geometric")
FUSIONS = ("auto", "world")  # PerceptionConfig.fusion
LOCATOR_FITS = ("every_camera", "best_camera")  # PerceptionConfig.locator_fit


@dc.dataclass
class PathPoint:
    """One waypoint of an operator's walking path."""

    # Horizontal position [x, y] of the operator's body axis in the world frame, metres.
    xy: list[float] = dc.field(default_factory=lambda: [2.5, 0.0])
    # Walking speed from this waypoint to the next one, m/s (unused on the last waypoint).
    speed: float = 1.2
    # Time to stand still at this waypoint before walking on, s.
    pause: float = 0.0
    # How far the head lowers while standing here (crouching, kneeling), metres; at most half
    # the operator's height, and only with a pause: down over the pause's first 0.7 s (at most
    # half of it), up over its last. None (default): stands.
    crouch: float | None = None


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
class DynamicModeTable:
    """The dynamic modes: zones only slow the robot; a stop comes from link clearance.

    "dynamic" is the paper's: a category-2 stop while a seen operator is within
    ``stop_distance`` of a monitored link. "dynamic_iso" stops when the distance to a monitored
    link falls below the ISO/TS 15066 protective separation distance S_p computed every cycle
    from that link's actual speed toward the operator (ssm block's speeds and times, C, Z_d,
    Z_r).
    """

    # Speed scales (share of nominal path speed) per zone of the closest operator.
    green: float = 1.0
    yellow: float = 0.5
    red: float = 0.25
    # "dynamic": stop while a seen operator is this close to a monitored link, m (the paper's).
    stop_distance: float = 0.2
    # The monitored robot bodies (model body names): the paper's elbow and wrist.
    monitored_links: list[str] = dc.field(
        default_factory=lambda: ["forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link"]
    )
    # Monitor every body of the arm and the gripper instead.
    all_links: bool = False
    # Radius of the cylinder that stands for a seen operator, m.
    operator_radius: float = 0.25


@dc.dataclass
class AvoidanceModeTable:
    """The avoidance mode: zones slow the robot; a replanner detours around the seen operators.

    The seen operators' cylinders (radius ``dynamic_mode.operator_radius``), inflated by
    ``margin``, are obstacles. Every control cycle the replanner checks the remaining path over
    ``horizon`` s of path time against them, now and moved along each operator's velocity (from
    seen states ``velocity_window`` apart). On a conflict it requests a category-2 stop and, once
    the arm is at rest, plans a detour to the routine's next waypoint
    (systems/avoidance_planning.py). No detour within ``planning_budget``, or that waypoint
    blocked: the arm stays stopped until the way is clear.
    """

    # Speed scales (share of nominal path speed) per zone of the closest operator.
    green: float = 1.0
    yellow: float = 0.5
    red: float = 0.1
    # Added to the seen cylinders' radius to make the obstacles, m.
    margin: float = 0.1
    # Path time ahead of the arm that is checked against the obstacles, s.
    horizon: float = 0.5
    # Wall-clock time one replanning may take before it gives up (the arm stays stopped), s.
    planning_budget: float = 0.2
    # An operator's velocity is the difference of his seen positions at least this far apart in
    # time, s: 0.2 s (6 camera frames) keeps the rendered chain's noise from flickering the
    # prediction.
    velocity_window: float = 0.2


@dc.dataclass
class StopRules:
    """Category-2 stops and restarts, in every mode."""

    # A stop is released once its cause has been gone this long, s (hysteresis against chatter
    # at a zone boundary). 0 releases at the first cycle without a cause (the paper's rule).
    restart_delay: float = 0.0
    # A stop that begins within this time of the last restart counts as chatter, s.
    chatter_window: float = 1.0
    # The most each joint may decelerate during a category-2 stop, rad/s^2, UR3 joint order;
    # each >= robot_limits.acceleration. The stop brakes along the path as hard as the joint
    # closest to its limit allows. Default: half the slowest mean deceleration of the UR3's
    # measured category-0 stops (base 3.19 rad/s in 159 ms = 20 rad/s^2, shoulder 21, elbow
    # 35) on the big joints, twice that on the wrists: a simulated stop no faster than the
    # real robot's (README "Stops and restarts").
    deceleration: list[float] = dc.field(
        default_factory=lambda: [10.0, 10.0, 10.0, 20.0, 20.0, 20.0]
    )


@dc.dataclass
class Guard:
    """A fence or wall: cell geometry that operators' paths may not cross."""

    # A name for messages and plots.
    name: str = "fence"
    # The guard's foot on the floor as a polyline [[x, y], ...], world frame, m (>= 2 points).
    points: list[list[float]] = dc.field(default_factory=list)
    # Height of the guard, m.
    height: float = 1.1
    # Thickness of the guard, m.
    thickness: float = 0.05


@dc.dataclass
class CoverageConfig:
    """What the cameras must see: the protective area at every head height in this range."""

    # Lowest and highest head-top height to cover, m (crouching to tall).
    head_heights: list[float] = dc.field(default_factory=lambda: [1.0, 1.95])
    # Step between the heights checked, m.
    height_step: float = 0.05
    # Floor grid of the check, m.
    grid_step: float = 0.02
    # Run a cell whose protective area has blind regions that operators can reach (an
    # experiment): every report then says so in its first line. Without it, commands that run a
    # cell refuse such a scenario.
    allow_blind_regions: bool = False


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


@dc.dataclass
class StationConfig:
    """The simulated hardware (diagrams/station.py)."""

    # The arm model: "dynamic" (the plant integrates the UR-like inverse-dynamics joint
    # controller's torques) or "kinematic" (the arm is exactly where it is commanded: measured
    # position and velocity = commanded; no dynamics, for fast Monte-Carlo trials). Same ports.
    arm: str = "dynamic"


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
class SceneCamera:
    """One camera of a cell with several (an entry of Scenario.cameras)."""

    # The camera (Drake's CameraConfig schema). Its name names the station's ports
    # (camera_<name>.depth_image_16u); every camera of a cell runs at the same fps and
    # capture_offset (the detector runs once per instant over all of them).
    config: CameraConfig = dc.field(default_factory=default_camera)
    # Its own depth error model.
    depth_noise: DepthNoise = dc.field(default_factory=DepthNoise)


@dc.dataclass
class DetectorConfig:
    """The head detector."""

    # Which detector: "cnn" (the learned CenterNet-style HeadDetector with `weights`),
    # "geometric" (the non-learned GeometricHeadDetector on the height map; `weights` unused) or
    # "cnn_or_geometric" (both; a head either finds is a head: fewer misses, more false
    # positives, see README "Perception").
    kind: str = "cnn"
    # Weights file of the CNN (package:// or a path), loaded with torch.load(..., weights_only=True).
    weights: str = "package://barrierless/head_detector.pt"
    # Detections scoring below this are dropped.
    score_threshold: float = 0.5
    # One head per person: of detections whose pixels see points closer than this horizontally,
    # only the highest is kept (a second detection on a shoulder, a hand or a hat's brim; see
    # systems/head_suppression.py). 0.14 m is the smallest adult head breadth (ANSUR II): two
    # heads cannot be closer. 0 turns it off.
    min_head_separation: float = 0.14
    # Robot self-filter: a detection whose pixel sees a point this close to the arm or gripper
    # (posed from ur3.position_measured) is dropped (systems/robot_self_filter.py). 0: off.
    robot_margin: float = 0.03


@dc.dataclass
class TrackerConfig:
    """SORT: constant-velocity Kalman filter per head, Hungarian association."""

    # A track survives this many missed frames in a row, coasting on its prediction (marked
    # predicted); it is deleted at the next miss.
    max_age: int = 10
    # Frames a new track must be matched before it is reported.
    min_hits: int = 2
    # Frames in which a track's head must fit an upright head ellipsoid (or give no depth at
    # all: nothing says it is not a head) before the estimator reports it; once reported it
    # stays so. A detection on a body, a box's flat top or an arm, never fits (the fused chain's
    # head-shape rule, in the one-camera chain). 0: off (every track SORT reports).
    head_shape_hits: int = 0
    # Low-score continuation (ByteTrack's second association, Zhang et al. 2022): detections
    # scoring at least this but under `detector.score_threshold` are matched, after the others,
    # to reported tracks that found no detection, and never start a track. A person the
    # detector scores lower as they stop or turn keeps a track fed by detections instead of
    # coasting out after `max_age` frames. 0: off (the detector's threshold alone). The
    # one-camera chain only (the fused chain holds interior tracks instead). Must lie below
    # `detector.score_threshold`.
    continue_score: float = 0.25
    # Largest distance between a track's prediction and a detection that may be matched, px.
    gating_px: float = 60.0
    # Kalman filter noise: measurement sigma (px) and acceleration sigma (px/s^2). The detector's
    # sub-pixel centres are good to about a pixel. The filter predicts for association and for
    # coasting through missed frames; a matched track reports its detection, not the filter.
    measurement_sigma_px: float = 1.5
    acceleration_sigma_px: float = 800.0


@dc.dataclass
class WorldTrackerConfig:
    """The world tracker of a cell with several cameras: one track per person, in metres.

    Lost-track rule: a track that misses its detections is reported where it was last seen, or
    at its constant-velocity prediction when that is nearer the robot base (its zone stays, or
    becomes more cautious). Inside the protective area it is held so until it is seen again (a
    detection within gating + human_speed x the time since it was seen revives it) or
    `lost_timeout` passes (only a track that started at the edge of the covered area, or was
    followed `interior_hold_after`, is held); outside it, it is no longer reported after
    `max_age` missed frames, but kept unreported for `lost_timeout` so that a detection within
    `gating` of where it was lost revives it under its id. A detection that no track explains
    starts a new track; while a held track could have reached it, it revives that track
    instead, unless it lies at the edge of the covered area (within `entry_margin` of a point
    no camera sees: where a new person can come in).
    """

    # Detections of different cameras closer than this are one head, m.
    merge_radius: float = 0.2
    # Largest distance between a track's prediction and a detection that may be matched, m.
    gating: float = 0.3
    # Missed frames a track outside the protective area survives (coasting), then deleted.
    max_age: int = 10
    # Frames a new track must be matched before it is reported.
    min_hits: int = 2
    # Kalman filter noise: measurement sigma (m) and acceleration sigma (m/s^2).
    measurement_sigma: float = 0.01
    acceleration_sigma: float = 2.5
    # How long a track lost inside the protective area is held, s.
    lost_timeout: float = 2.0
    # A detection this close to the edge of what the cameras see may be a new person, m.
    entry_margin: float = 0.3
    # A track that started inside the covered area (not within entry_margin of its edge) is held
    # when lost only once it has been followed this long, s: a person walks in past the edge, a
    # detector's brief false positive inside does not.
    interior_hold_after: float = 0.5
    # Low-score continuation: with 0 < continue_score < detector.score_threshold the detector
    # reports down to this score, and heads under its threshold that fit an upright head only
    # continue reported tracks (ByteTrack's second stage, as tracker.continue_score in the
    # one-camera chain); 0: off.
    continue_score: float = 0.25
    # (Settings added since follow: tests/test_world_tracker_lock.py reads its recorded
    # settings by position.)
    # A track that started at the edge of the covered area (a person walking in) is reported
    # from this many matches, in the frames it is matched; through missed frames only once it
    # has min_hits (1 <= entry_min_hits <= min_hits; = min_hits: as any other track).
    entry_min_hits: int = 1
    # A match whose every head read fits no upright head while its image crosses the camera's
    # valid-depth border (the border cut the head the fit needs) counts toward an entered
    # track's entry_min_hits, never toward min_hits; false (the rule before): it counts toward
    # neither, as a crown read off something that is no head.
    entry_border_cut: bool = True
    # Association: true: the followed (reported, not held) tracks take their measurements
    # first, by least total distance, a track left unmatched costing as a pair at `gating`
    # (DeepSORT's min-cost matching), then held and new tracks what is left; false (the rule
    # before): as many matches as possible first over all tracks, least distance second.
    followed_nearest: bool = True
    # Low-score continuation also continues a track that walked in and was reported at its
    # match in the previous frame (entry_min_hits), not only tracks with min_hits; false (the
    # rule before): only those.
    entry_continuation: bool = True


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
    # How tracks are formed: "auto" (SORT in the image with one camera, the world tracker with
    # several) or "world" (the world tracker, with its lost-track rule, for any camera count).
    fusion: str = "auto"
    # Several cameras: "best_camera" fits each head on its most overhead view only (falling back
    # to the others where that fit is refused), "every_camera" fits each camera's view (the
    # tracker averages them; costlier, as accurate; README "Several cameras").
    locator_fit: str = "best_camera"
    world_tracker: WorldTrackerConfig = dc.field(default_factory=WorldTrackerConfig)
    # With perception "surrogate": the rendered chain's error statistics (package:// or a path),
    # fitted by `barrierless fit-surrogate` on evaluate-zones recordings.
    surrogate: str = "package://barrierless/perception_surrogate.json"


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
    # Operation mode: "static" (green 100 %, yellow 50 %, red category-2 stop), "dynamic" (the
    # paper's dynamic zones: 100 / 50 / 25 %, a stop while a seen operator is within 200 mm of
    # the elbow or wrist), "dynamic_iso" (the same speeds, a stop inside each link's ISO/TS
    # 15066 protective distance from its actual speed; see DynamicModeTable) or "avoidance"
    # (100 / 50 / 10 %, detours around the seen operators; see AvoidanceModeTable).
    mode: str = "static"
    # Fences and walls (operators' paths may not cross them).
    guards: list[Guard] = dc.field(default_factory=list)
    # The camera coverage the cell must have.
    coverage: CoverageConfig = dc.field(default_factory=CoverageConfig)
    # Speed scales of the static mode.
    static_mode: StaticModeTable = dc.field(default_factory=StaticModeTable)
    # Speed scales and stop rule of the dynamic modes.
    dynamic_mode: DynamicModeTable = dc.field(default_factory=DynamicModeTable)
    # Speed scales, obstacles and replanning of the avoidance mode.
    avoidance_mode: AvoidanceModeTable = dc.field(default_factory=AvoidanceModeTable)
    # Stops and restarts.
    stops: StopRules = dc.field(default_factory=StopRules)
    # SSM inputs; the zone boundaries are computed from them.
    ssm: SsmParameters = dc.field(default_factory=SsmParameters)
    # Where the operator positions come from: "ground_truth" (the scene itself, sampled at the
    # camera's fps), "rendered" (depth camera -> head detector -> tracker -> estimator) or
    # "surrogate" (the rendered chain's output drawn from the truth with the error statistics of
    # perception_config.surrogate: for Monte Carlo, tens of times cheaper than rendering).
    perception: str = "ground_truth"
    # The one camera of a one-camera cell (Drake's CameraConfig schema) and its depth errors: a
    # file that sets either (and not `cameras`) runs that cell, `cameras` then being empty.
    camera: CameraConfig = dc.field(default_factory=default_camera)
    depth_noise: DepthNoise = dc.field(default_factory=DepthNoise)
    # The cameras, each with its own depth error model (a file setting both these and `camera` or
    # `depth_noise` is refused). Default: the default cell's five ceiling Kinects, which see the
    # whole protective area (README "Coverage"); `cameras: []`: the one `camera`.
    cameras: list[SceneCamera] = dc.field(default_factory=lambda: default_cameras())
    # Detector, tracker and estimator settings.
    perception_config: PerceptionConfig = dc.field(default_factory=PerceptionConfig)
    # Periods.
    rates: Rates = dc.field(default_factory=Rates)
    # The simulated hardware's models.
    station: StationConfig = dc.field(default_factory=StationConfig)
    # How `barrierless verify` and `barrierless falsify` draw their trials.
    verification: VerificationConfig = dc.field(default_factory=VerificationConfig)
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


def default_cameras() -> list[SceneCamera]:
    """The default cell's cameras (:func:`barrierless.camera_layouts.covered_cell_cameras`),
    each with the default depth error model."""
    return [SceneCamera(config=config) for config in covered_cell_cameras()]


def scene_cameras(scenario: Scenario) -> list[SceneCamera]:
    """The scenario's cameras with their depth error models: `cameras`, or the one `camera`."""
    if scenario.cameras:
        return list(scenario.cameras)
    return [SceneCamera(config=scenario.camera, depth_noise=scenario.depth_noise)]


def uses_world_tracker(scenario: Scenario) -> bool:
    """Whether the rendered chain fuses its cameras in the world tracker (several cameras, or
    ``perception_config.fusion: world``) rather than SORT in the one camera's image."""
    return len(scene_cameras(scenario)) > 1 or scenario.perception_config.fusion == "world"


def camera_rate(scenario: Scenario) -> tuple[float, float]:
    """(fps, capture_offset) of the scenario's cameras (validated equal for all of them)."""
    first = scene_cameras(scenario)[0].config
    return float(first.fps), float(first.capture_offset)


def protective_radius(scenario: Scenario) -> float:
    """max(S_b, reach + C + v_h (T_r + T_s + camera period + processing latency)), metres: the
    disc around the base from which a person walking at v_h reaches the robot's reach envelope
    within the system's response time."""
    ssm = scenario_ssm(scenario)
    p = scenario.ssm
    response = (
        p.reaction_time
        + p.stop_time
        + 1.0 / camera_rate(scenario)[0]
        + scenario.perception_config.processing_latency
    )
    return max(ssm.S_b_m, p.robot_reach + p.intrusion_distance + p.human_speed * response)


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
