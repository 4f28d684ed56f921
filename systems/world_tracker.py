"""The world tracker: one track per person across several cameras, in world coordinates.

The core (:func:`fuse_heads`, :func:`world_step`, :func:`reported_world_tracks`) is pure numpy /
filterpy / scipy; :class:`WorldTracker` wraps it in a LeafSystem whose tracks live in the
Context's abstract state. Its settings are :class:`barrierless.scenario.WorldTrackerConfig`.

Per frame-set (one instant, every camera):

1. **Fuse**: the world-frame heads of all cameras (:data:`HEAD_COLUMNS`, from
   :class:`barrierless.systems.head_locator.HeadLocator`) are grouped: a head of one camera
   joins the nearest group within ``merge_radius`` that holds no head of that camera yet. A
   group is one measurement: the mean crown height of its heads whose depth was read, the mean
   position of its head-shaped heads (of those whose depth was read when none is, of all its
   heads when none was), and the set of cameras that saw it.
2. **Predict** every track with a constant-velocity Kalman filter (state ``[x, y, vx, vy]``,
   m and m/s, white-noise acceleration ``acceleration_sigma``).
3. **Associate** (Hungarian, scipy) measurements with tracks: a track missed for at most
   ``max_age`` frames is matched within ``gating`` of its prediction; a *held* track (see
   below) within ``gating + human_speed * time lost`` of where it was last seen, except that a
   measurement at the edge of the covered area revives it only within ``gating``. Where tracks
   outnumber the measurements they could take, followed reported tracks come first, held ones
   second and tracks not reported yet last (as DeepSORT's matching cascade puts confirmed
   tracks first).
4. **Update** matched tracks (the reported position of a matched track is its measurement,
   not the filter's posterior, as in :mod:`barrierless.systems.tracker`); unmatched
   measurements start new tracks.
5. **Lost-track rule**: an unmatched track is reported at the point nearer the robot base of
   where it was last seen and its prediction, so its zone stays or becomes more cautious.
   Outside the protective area it is deleted after ``max_age`` missed frames; inside, it is
   *held* until it is seen again or ``lost_timeout`` seconds after it was last seen, if it
   started at the edge of the covered area or has been followed ``interior_hold_after``
   seconds (:func:`holds`; otherwise it is deleted as outside).

Reported (``min_hits`` matches that were not on something the depth says is no head:
:func:`is_confirmed`), each track keeps its ``operator_states`` slot while it lives
(:func:`barrierless.systems.position_estimator.assign_slots`). The head-shape condition keeps
a detector's false positive off a carried box from becoming a person: the box's top gives a
crown, but the upright head ellipsoid fit refuses it in most frames, while a real head fits in
nearly every frame of some camera (a head without depth counts as a head: nothing says
otherwise).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from filterpy.kalman import predict as kf_predict
from filterpy.kalman import update as kf_update
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, Context, LeafSystem, State
from scipy.optimize import linear_sum_assignment

from barrierless.scenario import WorldTrackerConfig
from barrierless.systems.operators import STATE_SIZE
from barrierless.systems.position_estimator import EMPTY_SLOT, NOMINAL_HEIGHT, assign_slots
from barrierless.systems.tracker import motion_model

# Columns of the world heads array (M, 9) of all cameras of one instant. ``measured``: the depth
# gave the head's crown; ``head_shaped``: that depth also fitted an upright head ellipsoid (a
# measured head that is not head-shaped is a crown read off something flat or boxy).
HEAD_COLUMNS = ("x", "y", "height", "measured", "camera", "u", "v", "score", "head_shaped")
# Columns of the reported world tracks array (N, 8).
WORLD_TRACK_COLUMNS = ("track_id", "x", "y", "height", "predicted", "held", "vx", "vy")
# Measurement matrix: the filter observes [x, y] of [x, y, vx, vy].
_H = np.hstack([np.eye(2), np.zeros((2, 2))])
# Directions of the samples around a measurement that the edge test checks.
_EDGE_DIRECTIONS = np.array(
    [[np.cos(a), np.sin(a)] for a in np.linspace(0.0, 2 * np.pi, 8, endpoint=False)]
)


@dataclasses.dataclass(frozen=True)
class CameraFootprint:
    """Where one camera gives depth: what the edge test needs.

    Attributes:
        K: (3, 3) intrinsics.
        X_WC: the depth frame's pose in the world.
        width, height: image size, px.
        border_px: [left, right, top, bottom] band without depth, px.
    """

    K: np.ndarray
    X_WC: RigidTransform
    width: int
    height: int
    border_px: tuple[int, int, int, int]

    def sees(self, p_W: np.ndarray) -> np.ndarray:
        """(N,) whether each world point (N, 3) projects inside the valid depth area."""
        p_C = self.X_WC.inverse().multiply(np.asarray(p_W, dtype=float).reshape(-1, 3).T)
        z = p_C[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.K[0, 0] * p_C[0] / z + self.K[0, 2]
            v = self.K[1, 1] * p_C[1] / z + self.K[1, 2]
        left, right, top, bottom = self.border_px
        return (
            (z > 0)
            & (u >= left)
            & (u <= self.width - 1 - right)
            & (v >= top)
            & (v <= self.height - 1 - bottom)
        )


@dataclasses.dataclass(frozen=True)
class WorldTrack:
    """One tracked person.

    Attributes:
        id: the track's identity (never re-used within one WorldTrackerState's history).
        mean: Kalman state mean [x, y, vx, vy], m and m/s.
        covariance: (4, 4).
        hits: frames in which the track was matched (the creating one counts).
        time_since_update: consecutive frames without a match.
        height: last measured crown height, m (NaN: never measured).
        seen_xy: where the track was last matched, m.
        cameras: cameras that saw it in its latest matched frame (a sorted tuple of indices).
        head_hits: matches that were not a measured head whose depth fitted no head shape
            (see :func:`is_confirmed`).
        entered: it started at the edge of the covered area (:func:`at_edge`), where a person
            walks in; a track that started inside may be a false positive (see :func:`holds`).
    """

    id: int
    mean: np.ndarray
    covariance: np.ndarray
    hits: int = 1
    time_since_update: int = 0
    height: float = float("nan")
    seen_xy: np.ndarray | None = None
    cameras: tuple[int, ...] = ()
    head_hits: int = 1
    entered: bool = True


@dataclasses.dataclass(frozen=True)
class WorldTrackerState:
    """Everything the world tracker remembers between frames.

    Attributes:
        tracks: the live tracks, in creation (= id) order.
        next_id: the id the next new track gets.
        slot_ids: track id per operator_states slot, EMPTY_SLOT if empty.
    """

    tracks: list[WorldTrack] = dataclasses.field(default_factory=list)
    next_id: int = 0
    slot_ids: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int64))

    # Immutable by use: world_step builds a new state (new lists, new tracks, new arrays) and
    # never changes one in place, so Context clones may share it. pydrake deep-copies Python
    # values at every unrestricted update; this saves that (2.2 % of a default-cell trial's
    # instructions, benchmarks/trial_instructions.py).
    def __copy__(self) -> WorldTrackerState:
        return self

    def __deepcopy__(self, memo: dict) -> WorldTrackerState:
        return self


@dataclasses.dataclass(frozen=True)
class CellGeometry:
    """What the world tracker knows of the cell.

    Attributes:
        p_WBase_xy: the robot base, m.
        protective_radius: the protective area's radius around the base, m.
        human_speed: v_h, m/s (how far a lost person may have walked).
        head_radius: the head sphere radius, m (a crown height -> the head centre).
        footprints: the cameras' footprints (the edge test).
    """

    p_WBase_xy: np.ndarray
    protective_radius: float
    human_speed: float
    head_radius: float
    footprints: tuple[CameraFootprint, ...]


def validate_world_tracker_config(config: WorldTrackerConfig) -> None:
    """Raises ValueError, quoting the value, for a setting out of range."""
    for name in ("merge_radius", "gating", "measurement_sigma", "acceleration_sigma"):
        value = getattr(config, name)
        if not value > 0:
            raise ValueError(f"{name}={value!r} must be > 0")
    for name in ("lost_timeout", "entry_margin", "interior_hold_after"):
        value = getattr(config, name)
        if not value >= 0:
            raise ValueError(f"{name}={value!r} must be >= 0")
    if not config.max_age >= 0:
        raise ValueError(f"max_age={config.max_age!r} must be >= 0")
    if not config.min_hits >= 1:
        raise ValueError(f"min_hits={config.min_hits!r} must be >= 1")


def _as_heads(heads: np.ndarray) -> np.ndarray:
    array = np.asarray(heads, dtype=float)
    if array.size == 0:
        return np.zeros((0, len(HEAD_COLUMNS)))
    if array.ndim != 2 or array.shape[1] != len(HEAD_COLUMNS):
        raise ValueError(f"heads must have shape (M, {len(HEAD_COLUMNS)}); got {array.shape!r}")
    if not np.all(np.isfinite(array[:, :2])):
        raise ValueError(f"heads must have finite positions; got {array[:, :2]!r}")
    return array


def fuse_heads(heads: np.ndarray, merge_radius: float) -> list[dict]:
    """Groups the heads of all cameras of one instant into one measurement per person.

    Args:
        heads: (M, 9) rows of :data:`HEAD_COLUMNS`.
        merge_radius: heads of different cameras closer than this are one person, m.

    Returns:
        One dict per group: ``xy`` (2,), ``height`` (NaN if no depth was read), ``measured``,
        ``not_head_shaped`` (some camera read its crown and none fitted a head shape to it),
        ``cameras`` (sorted tuple) and ``rows`` (indices into ``heads``).
    """
    heads = _as_heads(heads)
    # The most confident heads found the groups first; ties keep the input order.
    order = np.argsort(-heads[:, 7], kind="stable")
    groups: list[list[int]] = []
    for i in order:
        camera = int(heads[i, 4])
        best, best_distance = None, merge_radius
        for g, members in enumerate(groups):
            if any(int(heads[j, 4]) == camera for j in members):
                continue
            distance = float(np.linalg.norm(heads[members, :2].mean(axis=0) - heads[i, :2]))
            if distance <= best_distance:
                best, best_distance = g, distance
        if best is None:
            groups.append([int(i)])
        else:
            groups[best].append(int(i))
    measurements = []
    for members in groups:
        rows = np.array(sorted(members))
        read = rows[heads[rows, 3] > 0.5]
        shaped = read[heads[read, 8] > 0.5]
        # Placed where the best reads put it: head-shaped fits, else crowns, else rays.
        used = shaped if len(shaped) else read if len(read) else rows
        measurements.append(
            {
                "xy": heads[used, :2].mean(axis=0),
                "height": float(heads[read, 2].mean()) if len(read) else float("nan"),
                "measured": bool(len(read)),
                "not_head_shaped": bool(len(read)) and not bool((heads[rows, 8] > 0.5).any()),
                "cameras": tuple(sorted({int(c) for c in heads[rows, 4]})),
                "rows": rows,
            }
        )
    return measurements


def at_edge(xy: np.ndarray, height: float, cell: CellGeometry, margin: float) -> bool:
    """Whether a head at ``xy`` lies within ``margin`` of a point no camera sees (or outside the
    protective area): where a new person may come in."""
    xy = np.asarray(xy, dtype=float)
    if np.linalg.norm(xy - cell.p_WBase_xy) > cell.protective_radius:
        return True
    z = (NOMINAL_HEIGHT if not np.isfinite(height) else height) - cell.head_radius
    samples = np.vstack([xy, xy + margin * _EDGE_DIRECTIONS])
    points = np.column_stack([samples, np.full(len(samples), z)])
    seen = np.zeros(len(points), bool)
    for footprint in cell.footprints:
        seen |= footprint.sees(points)
    return not bool(seen.all())


def reported_xy(track: WorldTrack, cell: CellGeometry) -> np.ndarray:
    """Where a track is reported: its measurement when matched; when missed, the nearer to the
    robot base of where it was last seen and its prediction (the lost-track rule)."""
    if track.time_since_update == 0 or track.seen_xy is None:
        return track.seen_xy if track.seen_xy is not None else track.mean[:2]
    candidates = (track.seen_xy, track.mean[:2])
    return min(candidates, key=lambda p: float(np.linalg.norm(p - cell.p_WBase_xy)))


def _inside(xy: np.ndarray, cell: CellGeometry) -> bool:
    return float(np.linalg.norm(np.asarray(xy) - cell.p_WBase_xy)) <= cell.protective_radius


def world_step(
    state: WorldTrackerState,
    heads: np.ndarray,
    dt: float,
    config: WorldTrackerConfig,
    cell: CellGeometry,
) -> WorldTrackerState:
    """One frame-set: fuse, predict, associate, update, create, delete (see the module).

    Args:
        state: before the frame (not modified).
        heads: (M, 9) world heads of every camera of this instant.
        dt: time since the previous frame-set, s.
        config: the tracker settings.
        cell: the base, the protective area, v_h and the cameras' footprints.

    Returns:
        The new state.

    Raises:
        ValueError: dt not > 0, or heads of the wrong shape.
    """
    if not dt > 0:
        raise ValueError(f"dt={dt!r} must be > 0")
    measurements = fuse_heads(heads, config.merge_radius)
    F, Q = motion_model(dt, config.acceleration_sigma)
    R = config.measurement_sigma**2 * np.eye(2)
    tracks = []
    for track in state.tracks:
        mean, covariance = kf_predict(track.mean, track.covariance, F, Q)
        tracks.append(
            dataclasses.replace(
                track,
                mean=mean,
                covariance=covariance,
                time_since_update=track.time_since_update + 1,
            )
        )

    big = 1e6 * (1.0 + config.gating)
    cost = np.full((len(tracks), len(measurements)), big)
    # Whether a measurement lies at the edge of the covered area, asked only where it matters
    # (reviving a held track, starting a new one): a pure function, computed once if at all.
    edges: dict[int, bool] = {}

    def edge(k: int) -> bool:
        if k not in edges:
            m = measurements[k]
            edges[k] = at_edge(m["xy"], m["height"], cell, config.entry_margin)
        return edges[k]

    for i, track in enumerate(tracks):
        # time_since_update counts this frame: a track matched last frame has 1.
        missed = track.time_since_update - 1
        held = missed > config.max_age
        for k, m in enumerate(measurements):
            if not held:
                d = float(np.linalg.norm(track.mean[:2] - m["xy"]))
                if d <= config.gating:
                    # A track not yet reported comes last: a person already followed keeps
                    # his measurement against a duplicate started beside him.
                    cost[i, k] = d if is_confirmed(track, config) else d + 2 * config.gating
                continue
            d = float(np.linalg.norm(track.seen_xy - m["xy"]))
            reach = config.gating + cell.human_speed * track.time_since_update * dt
            if d <= config.gating or (d <= reach and not edge(k)):
                # Behind every track that is still followed: reviving comes second.
                cost[i, k] = d + config.gating
    matches = []
    if cost.size:
        rows, cols = linear_sum_assignment(cost)
        matches = [(int(r), int(c)) for r, c in zip(rows, cols, strict=True) if cost[r, c] < big]

    matched_measurements = set()
    for i, k in matches:
        m = measurements[k]
        track = tracks[i]
        if track.time_since_update - 1 > config.max_age:
            # A held track seen again: restart its filter where it is now.
            mean = np.array([m["xy"][0], m["xy"][1], 0.0, 0.0])
            covariance = _initial_covariance(config, dt)
        else:
            mean, covariance = kf_update(track.mean, track.covariance, m["xy"], R, _H)
        tracks[i] = dataclasses.replace(
            track,
            mean=mean,
            covariance=covariance,
            hits=track.hits + 1,
            time_since_update=0,
            height=m["height"] if m["measured"] else track.height,
            seen_xy=np.asarray(m["xy"], dtype=float).copy(),
            cameras=m["cameras"],
            head_hits=track.head_hits + (0 if m["not_head_shaped"] else 1),
        )
        matched_measurements.add(k)

    next_id = state.next_id
    for k, m in enumerate(measurements):
        if k in matched_measurements:
            continue
        tracks.append(
            WorldTrack(
                id=next_id,
                mean=np.array([m["xy"][0], m["xy"][1], 0.0, 0.0]),
                covariance=_initial_covariance(config, dt),
                height=m["height"],
                seen_xy=np.asarray(m["xy"], dtype=float).copy(),
                cameras=m["cameras"],
                head_hits=0 if m["not_head_shaped"] else 1,
                entered=edge(k),
            )
        )
        next_id += 1

    kept = []
    for track in tracks:
        missed = track.time_since_update
        if missed <= config.max_age:
            kept.append(track)
        elif holds(track, config, dt) and _inside(reported_xy(track, cell), cell):
            if missed * dt <= config.lost_timeout:
                kept.append(track)
    ids = np.array([t.id for t in kept if is_confirmed(t, config)], dtype=np.int64)
    slot_ids = assign_slots(state.slot_ids, ids)
    return WorldTrackerState(tracks=kept, next_id=next_id, slot_ids=slot_ids)


def is_confirmed(track: WorldTrack, config: WorldTrackerConfig) -> bool:
    """Whether a track is reported: ``min_hits`` matches that were not crowns read off surfaces
    that fit no head (a carried box, a flat object at head height: the detector fired, the depth
    says it is not a head). A head without depth counts (nothing says it is not one); once
    confirmed, a track stays so while it lives."""
    return track.head_hits >= config.min_hits


def holds(track: WorldTrack, config: WorldTrackerConfig, dt: float) -> bool:
    """Whether the lost-track rule may hold this track once it is lost inside the protective
    area: it is reported, and it either walked in (started at the edge of the covered area) or
    has been followed for ``interior_hold_after`` seconds. A track that started inside the
    covered area and was seen only briefly is what a detector's false positive looks like (a
    raised hand or a carried box for a few frames); a person there walked in past the edge,
    where his track started, or has been followed for a while since he stood up."""
    if not is_confirmed(track, config):
        return False
    return track.entered or track.hits * dt >= config.interior_hold_after - 1e-9


def _initial_covariance(config: WorldTrackerConfig, dt: float) -> np.ndarray:
    # A new track's velocity may be anything the gate lets through.
    position_variance = config.measurement_sigma**2
    velocity_variance = (config.gating / dt) ** 2
    return np.diag([position_variance, position_variance, velocity_variance, velocity_variance])


def reported_world_tracks(
    state: WorldTrackerState, config: WorldTrackerConfig, cell: CellGeometry
) -> np.ndarray:
    """(N, 8) :data:`WORLD_TRACK_COLUMNS` of the confirmed tracks, in id order; ``height`` is
    the last measured crown height (the nominal height if never measured)."""
    rows = []
    for t in state.tracks:
        if not is_confirmed(t, config):
            continue
        x, y = reported_xy(t, cell)
        height = t.height if np.isfinite(t.height) else NOMINAL_HEIGHT
        predicted = 1.0 if t.time_since_update > 0 else 0.0
        held = 1.0 if t.time_since_update > config.max_age else 0.0
        rows.append([float(t.id), x, y, height, predicted, held, t.mean[2], t.mean[3]])
    return np.array(rows, dtype=float).reshape(-1, len(WORLD_TRACK_COLUMNS))


def operator_states_of(state: WorldTrackerState, tracks: np.ndarray) -> np.ndarray:
    """STATE_SIZE values per slot [x, y, height, present] from the reported tracks."""
    states = np.zeros((len(state.slot_ids), STATE_SIZE))
    row_of = {int(i): r for r, i in enumerate(tracks[:, 0])}
    for slot, track_id in enumerate(state.slot_ids):
        if track_id != EMPTY_SLOT and int(track_id) in row_of:
            _, x, y, height = tracks[row_of[int(track_id)], :4]
            states[slot] = [x, y, height, 1.0]
    return states.reshape(-1)


class WorldTracker(LeafSystem):
    """One tracker in world coordinates over the heads of every camera (see the module).

    Every ``period`` (at ``offset``) it reads ``heads`` and runs :func:`world_step` on the
    WorldTrackerState in its abstract state; both outputs are computed from that state alone.

    .. pydrake_system::
        name: WorldTracker
        input_ports:
        - heads
        output_ports:
        - operator_states
        - tracks

    ``heads``: (M, 9) :data:`HEAD_COLUMNS`. ``operator_states``: STATE_SIZE values per slot
    [x, y, height, present], world frame. ``tracks``: (N, 8) :data:`WORLD_TRACK_COLUMNS`.
    """

    def __init__(
        self,
        *,
        config: WorldTrackerConfig,
        cell: CellGeometry,
        max_operators: int,
        period: float,
        offset: float = 0.0,
    ):
        """Builds the tracker.

        Args:
            config: the settings (Scenario.perception_config.world_tracker).
            cell: the base, the protective area, v_h and the cameras' footprints.
            max_operators: slots of operator_states.
            period: frame period, s.
            offset: time of the first update, s.

        Raises:
            ValueError: a bad argument, quoting it.
        """
        super().__init__()
        validate_world_tracker_config(config)
        if not max_operators >= 0:
            raise ValueError(f"max_operators={max_operators!r} must be >= 0")
        if not period > 0:
            raise ValueError(f"period={period!r} must be > 0")
        if not offset >= 0:
            raise ValueError(f"offset={offset!r} must be >= 0")
        if not cell.protective_radius > 0:
            raise ValueError(f"protective_radius={cell.protective_radius!r} must be > 0")
        self._config = dataclasses.replace(config)
        self._cell = cell
        self._n = int(max_operators)
        self._period = float(period)
        self._heads_port = self.DeclareAbstractInputPort(
            "heads", AbstractValue.Make(np.zeros((0, len(HEAD_COLUMNS))))
        )
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(self.initial_state()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, float(offset), self._Update)
        ticket = {self.abstract_state_ticket(self._state_index)}
        self.DeclareVectorOutputPort(
            "operator_states",
            BasicVector(STATE_SIZE * self._n),
            self._CalcOperatorStates,
            prerequisites_of_calc=ticket,
        )
        self.DeclareAbstractOutputPort(
            "tracks",
            lambda: AbstractValue.Make(np.zeros((0, len(WORLD_TRACK_COLUMNS)))),
            self._CalcTracks,
            prerequisites_of_calc=ticket,
        )

    @property
    def config(self) -> WorldTrackerConfig:
        """The settings (a copy)."""
        return dataclasses.replace(self._config)

    @property
    def cell(self) -> CellGeometry:
        """The cell geometry it tracks in."""
        return self._cell

    def initial_state(self) -> WorldTrackerState:
        """No tracks, all slots empty."""
        return WorldTrackerState(slot_ids=np.full(self._n, EMPTY_SLOT, np.int64))

    def get_tracker_state(self, context: Context) -> WorldTrackerState:
        """The WorldTrackerState held in this system's `context`."""
        return context.get_abstract_state(self._state_index).get_value()

    def _Update(self, context: Context, state: State) -> None:
        previous = self.get_tracker_state(context)
        new = world_step(
            previous, self._heads_port.Eval(context), self._period, self._config, self._cell
        )
        state.get_mutable_abstract_state(self._state_index).set_value(new)

    def _CalcOperatorStates(self, context: Context, output: BasicVector) -> None:
        state = self.get_tracker_state(context)
        tracks = reported_world_tracks(state, self._config, self._cell)
        output.SetFromVector(operator_states_of(state, tracks))

    def _CalcTracks(self, context: Context, output: AbstractValue) -> None:
        state = self.get_tracker_state(context)
        output.set_value(reported_world_tracks(state, self._config, self._cell))
