"""The world tracker: one track per person across several cameras, in world coordinates.

The core (:func:`fuse_heads`, :func:`world_step`, :func:`reported_world_tracks`, and the
tracks' filter in :mod:`barrierless.systems.world_filter`) is plain Python on floats, with
scipy's assignment solver where tracks compete for measurements (a frame-set's few heads and
tracks left numpy's per-call cost most of the work); :class:`WorldTracker` wraps it in a
LeafSystem whose tracks live in the Context's abstract state. Its settings are
:class:`barrierless.scenario.WorldTrackerConfig`.

Per frame-set (one instant, every camera):

1. **Fuse** (:func:`barrierless.systems.head_fusion.fuse_heads`): the world-frame heads of all
   cameras (:data:`HEAD_COLUMNS`, from :class:`barrierless.systems.head_locator.HeadLocator`)
   are grouped: a head of one camera joins the nearest group within ``merge_radius`` that holds
   no head of that camera yet. A group is one measurement: the mean crown height of its heads
   whose depth was read, the mean position of its head-shaped heads (of those whose depth was
   read when none is, of all its heads when none was), its best score and the set of cameras
   that saw it.
2. **Predict** every track with a constant-velocity Kalman filter (state ``[x, y, vx, vy]``,
   m and m/s, white-noise acceleration ``acceleration_sigma``, measurement noise
   ``measurement_sigma``; :mod:`barrierless.systems.world_filter`).
3. **Associate** (Hungarian, scipy) measurements with tracks: a track missed for at most
   ``max_age`` frames is matched within ``gating`` of its prediction; a *held* track (see
   below) within ``gating + human_speed * time lost`` of where it was last seen, except that a
   measurement at the edge of the covered area revives it only within ``gating``. Where tracks
   outnumber the measurements they could take, followed reported tracks come first, held ones
   second and tracks not reported yet last (as DeepSORT's matching cascade puts confirmed
   tracks first). With ``followed_nearest`` the followed tracks are matched first on their own,
   by least total distance (DeepSORT's min-cost matching: a pair outside the gates costs just
   over ``gating``, so one exact pair beats two at long range), and the others then take what
   is left; without it, one assignment makes as many matches as it can first. With low-score
   continuation (``start_score``, the detector's ``score_threshold``, with the detector run
   down to the config's ``continue_score``), only measurements scoring at least
   ``start_score`` take part; a head under it counts only where
   its depth fitted an upright head (the others are dropped before fusing: a carried object's
   false track is not fed by the detector's doubts), and the measurements of such heads only
   are then matched, as in ByteTrack (Zhang et al. 2022) and the one-camera SORT tracker, to
   the *reported* tracks still unmatched (with ``entry_continuation``, also a walk-in's track
   reported at its match the frame before), within ``gating`` only, and never start a track
   (judged on fresh seeds, README "Low-score continuation in the fused chain"). A person whom
   the detector scores a little under its threshold while he stands still (seen: 0.40-0.49 for
   a second, one oblique camera, the head where it was) stays followed instead of coasting.
4. **Update** matched tracks (the reported position of a matched track is its measurement,
   not the filter's posterior, as in :mod:`barrierless.systems.tracker`); unmatched full
   measurements start new tracks.
5. **Lost-track rule**: an unmatched track is reported at the point nearer the robot base of
   where it was last seen and its prediction, so its zone stays or becomes more cautious.
   Such a track (:func:`holds`: it started at the edge of the covered area or has been
   followed ``interior_hold_after`` seconds; any other is deleted after ``max_age`` missed
   frames) is, after ``max_age``, *held* inside the protective area until seen again or
   ``lost_timeout`` s after it was last seen; outside, *dormant* as long (not reported):
   seen again within ``gating`` of where it was lost, it is that person again.

Reported (``min_hits`` matches that were not on something the depth says is no head; one that
started at the edge of the covered area, where a person walks in, from ``entry_min_hits`` of
them in the frames it is matched, where ``entry_border_cut`` lets a head whose fit the image
border refused count too: :func:`is_confirmed`), each track keeps its
``operator_states`` slot while it is reported
(:func:`barrierless.systems.position_estimator.assign_slots`). The head-shape condition keeps
a detector's false positive off a carried box from becoming a person: the box's top gives a
crown, but the upright head ellipsoid fit refuses it in most frames, while a real head fits in
nearly every frame of some camera (a head without depth counts as a head: nothing says
otherwise).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, State
from scipy.optimize import linear_sum_assignment

from barrierless.scenario import WorldTrackerConfig
from barrierless.systems import world_filter
from barrierless.systems.covered_area import CellGeometry, at_edge, cut_by_border
from barrierless.systems.head_fusion import HEAD_COLUMNS, as_heads, fuse_heads
from barrierless.systems.leaf_system import WitnessFreeLeafSystem
from barrierless.systems.operators import STATE_SIZE
from barrierless.systems.position_estimator import EMPTY_SLOT, NOMINAL_HEIGHT, assign_slots
from barrierless.systems.world_filter import WorldTrack

# Columns of the reported world tracks array (N, 8).
WORLD_TRACK_COLUMNS = ("track_id", "x", "y", "height", "predicted", "held", "vx", "vy")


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
    if not 1 <= config.entry_min_hits <= config.min_hits:
        raise ValueError(
            f"entry_min_hits={config.entry_min_hits!r} must be >= 1 and <= min_hits"
            f" ({config.min_hits!r})"
        )


def _reported(track: WorldTrack, bx: float, by: float) -> tuple[float, float]:
    """Where a track is reported: its measurement when matched; when missed, the nearer to the
    robot base (bx, by) of where it was last seen and its prediction (the lost-track rule)."""
    if track.seen is None:
        return track.x[0], track.x[1]
    if track.time_since_update == 0:
        return track.seen
    (sx, sy), (px, py) = track.seen, track.x[:2]
    # The nearer of the two; a tie keeps where it was seen.
    seen_far = math.hypot(sx - bx, sy - by) > math.hypot(px - bx, py - by)
    return (px, py) if seen_far else (sx, sy)


def world_step(
    state: WorldTrackerState,
    heads: np.ndarray,
    dt: float,
    config: WorldTrackerConfig,
    cell: CellGeometry,
    start_score: float = 0.0,
) -> WorldTrackerState:
    """One frame-set: fuse, predict, associate, update, create, delete (see the module).

    Args:
        state: before the frame (not modified).
        heads: (M, 9) world heads of every camera of this instant.
        dt: time since the previous frame-set, s.
        config: the tracker settings.
        cell: the base, the protective area, v_h and the cameras' footprints.
        start_score: a head under this counts only where its depth fitted an upright head, and
            a measurement of such heads only continues a reported track (low-score
            continuation; 0: every head is a full one).

    Returns:
        The new state.

    Raises:
        ValueError: dt not > 0, or heads of the wrong shape.
    """
    if not dt > 0:
        raise ValueError(f"dt={dt!r} must be > 0")
    if start_score > 0:
        # A head under the start score counts only where its depth fitted an upright head: a
        # carried object's false track is not kept alive by the detector's doubts about it.
        heads = as_heads(heads)
        heads = heads[(heads[:, 7] >= start_score) | (heads[:, 8] > 0.5)]
    measurements = fuse_heads(heads, config.merge_radius, start_score)
    q = world_filter.process_noise(dt, config.acceleration_sigma)
    tracks = [world_filter.predict(track, dt, q) for track in state.tracks]
    gating = config.gating

    # Whether a measurement lies at the edge of the covered area, asked only where it matters
    # (reviving a held track, starting a new one): a pure function, computed once if at all.
    edges: dict[int, bool] = {}

    def edge(k: int) -> bool:
        if k not in edges:
            m = measurements[k]
            edges[k] = at_edge(np.array([m.x, m.y]), m.height, cell, config.entry_margin)
        return edges[k]

    # Low-score continuation (ByteTrack): a measurement whose best head scores under
    # start_score is matched second, to the reported tracks still unmatched, within gating only,
    # and never starts a track.
    full = [k for k, m in enumerate(measurements) if m.score >= start_score]
    candidates = []  # (track, measurement, cost) within the gates
    followed = set()  # the reported tracks not held
    for i, track in enumerate(tracks):
        # time_since_update counts this frame: a track matched last frame has 1.
        held = track.time_since_update - 1 > config.max_age
        if not held:
            px, py = track.x[0], track.x[1]
            # A track not yet reported comes last: a person already followed keeps his
            # measurement against a duplicate started beside him.
            extra = 0.0 if is_confirmed(track, config) else 2 * gating
            if extra == 0.0:
                followed.add(i)
            for k in full:
                d = math.hypot(px - measurements[k].x, py - measurements[k].y)
                if d <= gating:
                    candidates.append((i, k, d + extra))
            continue
        (sx, sy) = track.seen
        reach = gating + cell.human_speed * track.time_since_update * dt
        for k in full:
            d = math.hypot(sx - measurements[k].x, sy - measurements[k].y)
            # A dormant track only where it was lost: nothing says where it went.
            if d <= gating or (d <= reach and not edge(k) and not track.dormant):
                # Behind every track that is still followed: reviving comes second.
                candidates.append((i, k, d + gating))
    # _assign's cost outside the gates: beyond every sum of costs (as many pairs as possible
    # first), or just over the followed tracks' costs (<= gating: least total distance).
    most, nearest = 1e6 * (1.0 + gating), gating + 1e-5
    n = len(tracks), len(measurements)
    if config.followed_nearest:
        # The followed tracks first, by least total distance (a track left unmatched before two
        # pairs at long range), then the held and new ones with what is left.
        matches = _assign([c for c in candidates if c[0] in followed], *n, nearest)
        taken = {k for _, k in matches}
        rest = [c for c in candidates if c[0] not in followed and c[1] not in taken]
        matches += _assign(rest, *n, most)
    else:
        matches = _assign(candidates, *n, most)
    if len(full) < len(measurements):
        matches += _assign(_continuations(tracks, measurements, full, matches, config), *n, most)

    # A measurement whose fits were refused only where the image border cut the head
    # (entry_border_cut): it counts toward an entered track's first report, not min_hits.
    border = [False] * len(measurements)
    if config.entry_border_cut and any(m.not_head_shaped for m in measurements):
        rows = as_heads(heads)
        border = [
            m.not_head_shaped and cut_by_border(rows[list(m.read)], cell) for m in measurements
        ]

    r = config.measurement_sigma**2
    matched_measurements = set()
    for i, k in matches:
        m = measurements[k]
        track = tracks[i]
        if track.time_since_update - 1 > config.max_age:
            # A held track seen again: restart its filter where it is now.
            mean, p = (
                (m.x, m.y, 0.0, 0.0),
                world_filter.initial_covariance(config.measurement_sigma, config.gating, dt),
            )
        else:
            mean, p = world_filter.update(track.x, track.p, m.x, m.y, r)
        tracks[i] = track._replace(
            x=mean,
            p=p,
            hits=track.hits + 1,
            time_since_update=0,
            height=m.height if m.measured else track.height,
            seen=(m.x, m.y),
            cameras=m.cameras,
            head_hits=track.head_hits + (0 if m.not_head_shaped else 1),
            border_hits=track.border_hits + (1 if border[k] else 0),
            dormant=False,
        )
        matched_measurements.add(k)

    next_id = state.next_id
    for k in full:
        if k in matched_measurements:
            continue
        m = measurements[k]
        tracks.append(
            WorldTrack(
                id=next_id,
                x=(m.x, m.y, 0.0, 0.0),
                p=world_filter.initial_covariance(config.measurement_sigma, config.gating, dt),
                height=m.height,
                seen=(m.x, m.y),
                cameras=m.cameras,
                head_hits=0 if m.not_head_shaped else 1,
                entered=edge(k),
                border_hits=1 if border[k] else 0,
            )
        )
        next_id += 1

    kept = []
    bx, by = cell.p_WBase_xy.tolist()
    for track in tracks:
        missed = track.time_since_update
        if missed <= config.max_age:
            kept.append(track)
        elif holds(track, config, dt) and missed * dt <= config.lost_timeout:
            if not track.dormant:  # held inside; lost outside: kept dormant (unreported)
                x, y = _reported(track, bx, by)
                if math.hypot(x - bx, y - by) > cell.protective_radius:
                    track = track._replace(dormant=True)
            kept.append(track)
    ids = [t.id for t in kept if is_confirmed(t, config) and not t.dormant]
    placed = {int(i) for i in state.slot_ids.tolist() if i != EMPTY_SLOT}
    if placed == set(ids):
        slot_ids = state.slot_ids  # every reported track in its slot, as before (never changed)
    else:
        slot_ids = assign_slots(state.slot_ids, np.array(ids, dtype=np.int64))
    return WorldTrackerState(tracks=kept, next_id=next_id, slot_ids=slot_ids)


def _continuations(
    tracks: list[WorldTrack],
    measurements: list,
    full: list[int],
    matches: list[tuple[int, int]],
    config: WorldTrackerConfig,
) -> list[tuple[int, int, float]]:
    """The second stage's (track, measurement, cost) pairs: the low-score measurements (those
    not in ``full``) within ``gating`` of a reported track (:func:`_continued`) that the first
    stage left unmatched (of its prediction; of where it was last seen, once held)."""
    taken = {i for i, _ in matches}
    full_set = set(full)
    low = [k for k in range(len(measurements)) if k not in full_set]
    pairs = []
    for i, track in enumerate(tracks):
        if i in taken or track.dormant or not _continued(track, config):
            continue
        held = track.time_since_update - 1 > config.max_age
        px, py = track.seen if held else (track.x[0], track.x[1])
        for k in low:
            d = math.hypot(px - measurements[k].x, py - measurements[k].y)
            if d <= config.gating:
                pairs.append((i, k, d))
    return pairs


def _continued(track: WorldTrack, config: WorldTrackerConfig) -> bool:
    """Whether low-score heads may continue a track (after its prediction, as in
    :func:`world_step`): it is reported, or (``entry_continuation``) it walked in and was
    reported at its match in the previous frame."""
    if is_confirmed(track, config):
        return True
    return (
        config.entry_continuation
        and track.entered
        and track.time_since_update == 1
        and track.head_hits + track.border_hits >= config.entry_min_hits
    )


def _assign(
    candidates: list[tuple[int, int, float]], n_tracks: int, n_measurements: int, outside: float
) -> list[tuple[int, int]]:
    """The (track, measurement) pairs of the Hungarian assignment (scipy) over the gated pairs,
    a pair outside the gates costing ``outside`` and dropped. With ``outside`` beyond every sum
    of costs the assignment makes as many pairs as it can first; with it just over every
    candidate's cost it is DeepSORT's min-cost matching (Wojke et al. 2017):
    where two tracks compete for one measurement, one exact pair beats two at long range. Where
    no two candidates share a track or a measurement, that is all of them; only where they
    compete is the solver asked."""
    tracks_used = {i for i, _, _ in candidates}
    measurements_used = {k for _, k, _ in candidates}
    if len(tracks_used) == len(candidates) == len(measurements_used):
        return sorted((i, k) for i, k, _ in candidates)
    cost = np.full((n_tracks, n_measurements), outside)
    for i, k, c in candidates:
        cost[i, k] = c
    rows, cols = linear_sum_assignment(cost)
    return [(int(r), int(c)) for r, c in zip(rows, cols, strict=True) if cost[r, c] < outside]


def is_confirmed(track: WorldTrack, config: WorldTrackerConfig) -> bool:
    """Whether a track is reported: ``min_hits`` matches that were not crowns read off surfaces
    that fit no head (a carried box, a flat object at head height: the detector fired, the depth
    says it is not a head). A head without depth counts (nothing says it is not one); with
    ``min_hits`` of them a track stays reported while it lives. A track that started at the
    edge of the covered area (a person walking in, seen first at an image border) is reported
    from its ``entry_min_hits``-th such match in the frames it is matched, through missed
    frames only once it has ``min_hits`` (judged on fresh seeds: README, "A person walking in
    is reported at his first fitted head"); with ``entry_border_cut``, a match whose fits the
    image border refused (``border_hits``) counts toward that first report, never toward
    ``min_hits``."""
    if track.head_hits >= config.min_hits:
        return True
    return (
        track.entered
        and track.time_since_update == 0
        and track.head_hits + track.border_hits >= config.entry_min_hits
    )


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


def reported_world_tracks(
    state: WorldTrackerState, config: WorldTrackerConfig, cell: CellGeometry
) -> np.ndarray:
    """(N, 8) :data:`WORLD_TRACK_COLUMNS` of the confirmed, not dormant tracks, in id order;
    ``height`` is the last measured crown height (the nominal height if never measured)."""
    bx, by = cell.p_WBase_xy.tolist()
    rows = []
    for t in state.tracks:
        if not is_confirmed(t, config) or t.dormant:
            continue
        x, y = _reported(t, bx, by)
        height = t.height if math.isfinite(t.height) else NOMINAL_HEIGHT
        predicted = 1.0 if t.time_since_update > 0 else 0.0
        held = 1.0 if t.time_since_update > config.max_age else 0.0
        rows.append([float(t.id), x, y, height, predicted, held, t.x[2], t.x[3]])
    return np.array(rows, dtype=float).reshape(-1, len(WORLD_TRACK_COLUMNS))


def operator_states_of(state: WorldTrackerState, tracks: np.ndarray) -> np.ndarray:
    """STATE_SIZE values per slot [x, y, height, present] from the reported tracks."""
    states = np.zeros((len(state.slot_ids), STATE_SIZE))
    row_of = {int(i): r for r, i in enumerate(tracks[:, 0].tolist())}
    for slot, track_id in enumerate(state.slot_ids.tolist()):
        if track_id != EMPTY_SLOT and track_id in row_of:
            _, x, y, height = tracks[row_of[track_id], :4]
            states[slot] = [x, y, height, 1.0]
    return states.reshape(-1)


class WorldTracker(WitnessFreeLeafSystem):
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
        start_score: float = 0.0,
    ):
        """Builds the tracker.

        Args:
            config: the settings (Scenario.perception_config.world_tracker).
            cell: the base, the protective area, v_h and the cameras' footprints.
            max_operators: slots of operator_states.
            period: frame period, s.
            offset: time of the first update, s.
            start_score: heads scoring under this only continue reported tracks (see
                :func:`world_step`; 0: off).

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
        if not 0 <= start_score <= 1:
            raise ValueError(f"start_score={start_score!r} must be in [0, 1]")
        self._start_score = float(start_score)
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
    def start_score(self) -> float:
        """Heads scoring under this only continue reported tracks (0: off)."""
        return self._start_score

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
            previous,
            self._heads_port.Eval(context),
            self._period,
            self._config,
            self._cell,
            self._start_score,
        )
        state.get_mutable_abstract_state(self._state_index).set_value(new)

    def _CalcOperatorStates(self, context: Context, output: BasicVector) -> None:
        state = self.get_tracker_state(context)
        tracks = reported_world_tracks(state, self._config, self._cell)
        output.SetFromVector(operator_states_of(state, tracks))

    def _CalcTracks(self, context: Context, output: AbstractValue) -> None:
        state = self.get_tracker_state(context)
        output.set_value(reported_world_tracks(state, self._config, self._cell))
