"""SORT head tracking: a constant-velocity Kalman filter per head, Hungarian association.

The core (:class:`Track`, :class:`TrackerState`, :func:`sort_step`, :func:`reported_tracks`) is
pure numpy / filterpy / scipy and usable without Drake; :class:`SortTracker` wraps it in a
LeafSystem whose tracks live in the Context's abstract state.

Conventions, all in image pixels (u right, v down, pixel centres at integer coordinates):

- A track's Kalman state is ``[u, v, du, dv]`` (px, px/s); measurements are ``[u, v]``.
- Motion model: constant velocity driven by white-noise acceleration of standard deviation
  ``acceleration_sigma_px`` (px/s^2) per axis; measurement noise ``measurement_sigma_px`` (px).
- A new track starts at its detection with zero velocity and a velocity standard deviation of
  ``gating_px / dt`` (the fastest motion the gate lets through), so its second match sets its
  velocity almost entirely from the two detections.
- Association: Hungarian algorithm on the Euclidean distance between each track's predicted
  position and each detection; a pair farther apart than ``gating_px`` is never matched.
- Deletion (as in SORT): a track is deleted when ``time_since_update > max_age``, i.e. it
  coasts on its prediction through up to ``max_age`` consecutive missed frames and is deleted at
  the next miss.
- Reporting rule: a track is reported once it has been matched ``min_hits`` times in total
  (the creating detection counts as the first), and stays reported while it coasts. SORT's
  hit-streak rule (report only while matched ``min_hits`` frames in a row) is deliberately not
  used: a person whose head the detector misses for a few frames must not vanish from the
  safety function; the ``predicted`` flag says that the position is a prediction.
- Reported position: a track matched in the latest frame reports the pixel of the detection it
  was matched to; a coasting track reports its prediction. The filter's posterior lags a person
  who changes pace (the constant-velocity model trusts its prediction): on the development
  recordings of `evaluate zones` (seeds 102 and 103) its error along the walking direction had
  a 1st percentile of -6.2 px (2 cm behind the person), the detection's -1.5 px, and its mean
  error 1.25 px against the detection's 0.79 px. A lag puts an approaching person farther from
  the robot than they are, the unsafe side, so the filter serves association and coasting only.
- Detection scores are not used for association distances; the last matched score is kept on
  the track. With ``start_score`` (the detector's ``score_threshold``) and a detector run down to
  ``continue_score``, a frame's detections are split as in ByteTrack (Zhang et al. 2022): those
  scoring at least ``start_score`` are associated first, with every track, and start tracks;
  the rest are then associated, with the same gate, to the *reported* tracks still unmatched,
  and never start a track (a tentative track, perhaps on a shoulder or a box, is not fed by
  them). A person whom the detector scores lower while they stop, turn or hold something
  keeps a track fed by detections instead of coasting out after ``max_age`` frames.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
from filterpy.kalman import predict as kf_predict
from filterpy.kalman import update as kf_update
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, State
from scipy.optimize import linear_sum_assignment

from barrierless.scenario import TrackerConfig, WorldTrackerConfig
from barrierless.systems.leaf_system import WitnessFreeLeafSystem

# Columns of a detections array (K, 3).
DETECTION_COLUMNS = ("u", "v", "score")
# Columns of the reported tracks array (M, 6).
TRACK_COLUMNS = ("track_id", "u", "v", "du", "dv", "predicted")

# The measurement matrix: the filter observes [u, v] of [u, v, du, dv].
_H = np.hstack([np.eye(2), np.zeros((2, 2))])


@dataclasses.dataclass(frozen=True)
class Track:
    """One tracked head.

    Attributes:
        id: the track's identity, unique within one TrackerState's history.
        mean: Kalman state mean [u, v, du, dv], px and px/s.
        covariance: Kalman state covariance (4, 4).
        hits: number of frames in which the track was matched (the creating detection counts).
        age: frames since the track was created.
        time_since_update: consecutive frames without a match (0: matched in the latest frame).
        score: score of the latest matched detection.
        detection_uv: pixel [u, v] of the latest matched (or creating) detection.
    """

    id: int
    mean: np.ndarray
    covariance: np.ndarray
    hits: int = 1
    age: int = 0
    time_since_update: int = 0
    score: float = 0.0
    detection_uv: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class TrackerState:
    """Everything SORT remembers between frames.

    Attributes:
        tracks: the live tracks, in creation (= id) order.
        next_id: the id the next new track gets (ids are never re-used).
    """

    tracks: list[Track] = dataclasses.field(default_factory=list)
    next_id: int = 0


def validate_tracker_config(config: TrackerConfig) -> None:
    """Checks the tracker settings.

    Raises:
        ValueError: a setting out of range, quoting it.
    """
    if not config.max_age >= 0:
        raise ValueError(f"max_age={config.max_age!r} must be >= 0")
    if not config.min_hits >= 1:
        raise ValueError(f"min_hits={config.min_hits!r} must be >= 1")
    if not config.head_shape_hits >= 0:
        raise ValueError(f"head_shape_hits={config.head_shape_hits!r} must be >= 0")
    if not 0 <= config.continue_score < 1:
        raise ValueError(f"continue_score={config.continue_score!r} must be in [0, 1)")
    for name in ("gating_px", "measurement_sigma_px", "acceleration_sigma_px"):
        value = getattr(config, name)
        if not value > 0:
            raise ValueError(f"{name}={value!r} must be > 0")


def continuation_thresholds(
    score_threshold: float, config: TrackerConfig | WorldTrackerConfig
) -> tuple[float, float]:
    """(the score the detector runs down to, the tracker's ``start_score``) for a detector
    threshold and the settings of the chain's tracker (the SORT tracker's, or the fused chain's
    world tracker's ``continue_score``): ``(continue_score,
    score_threshold)`` with low-score continuation on, ``(score_threshold, 0)`` with it off
    (``continue_score`` 0, or not below ``score_threshold``, which a validated scenario refuses
    for the chain that reads it)."""
    if 0 < config.continue_score < score_threshold:
        return float(config.continue_score), float(score_threshold)
    return float(score_threshold), 0.0


@functools.lru_cache(maxsize=64)
def motion_model(dt: float, acceleration_sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """The constant-velocity transition F and its white-noise-acceleration process noise Q.

    Cached (a tracker asks for the same frame period every frame; ``np.kron`` alone costs tens
    of microseconds), so the arrays are read-only.

    Args:
        dt: time step, s.
        acceleration_sigma: acceleration standard deviation per axis (px/s^2 for this
            tracker, m/s^2 for the world tracker).

    Returns:
        (F, Q), both (4, 4), for the state [u, v, du, dv] (or [x, y, vx, vy]).
    """
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt
    # Per axis: sigma_a^2 [[dt^4/4, dt^3/2], [dt^3/2, dt^2]]; kron orders it [u, v, du, dv].
    per_axis = np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
    Q = acceleration_sigma**2 * np.kron(per_axis, np.eye(2))
    F.setflags(write=False)
    Q.setflags(write=False)
    return F, Q


def _as_detections(detections: np.ndarray) -> np.ndarray:
    array = np.asarray(detections, dtype=float)
    if array.size == 0:
        return np.zeros((0, 3))
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f"detections must have shape (K, 3); got shape {array.shape!r}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"detections must be finite; got {array!r}")
    return array


def associate(
    predicted_uv: np.ndarray, detected_uv: np.ndarray, gating_px: float
) -> list[tuple[int, int]]:
    """Hungarian association with gating.

    Args:
        predicted_uv: predicted track positions (N, 2), px.
        detected_uv: detection positions (K, 2), px.
        gating_px: the largest distance that may be matched, px.

    Returns:
        The matched (track index, detection index) pairs, each within gating_px.
    """
    if len(predicted_uv) == 0 or len(detected_uv) == 0:
        return []
    cost = np.linalg.norm(predicted_uv[:, None, :] - detected_uv[None, :, :], axis=2)
    # Pairs outside the gate get a cost no valid assignment can prefer; they are dropped after.
    gated = np.where(cost <= gating_px, cost, 1e6 * (1.0 + gating_px))
    rows, cols = linear_sum_assignment(gated)
    return [(int(r), int(c)) for r, c in zip(rows, cols, strict=True) if cost[r, c] <= gating_px]


def sort_step(
    state: TrackerState,
    detections: np.ndarray,
    dt: float,
    config: TrackerConfig,
    *,
    start_score: float = 0.0,
) -> TrackerState:
    """One SORT frame: predict, associate, update, create, delete.

    Args:
        state: the tracker state before the frame (not modified).
        detections: (K, 3) [u, v, score] of this frame, K >= 0.
        dt: time since the previous frame, s.
        config: the tracker settings.
        start_score: detections scoring under this only continue reported tracks (the
            module docstring's low-score continuation); 0: every detection is a full one.

    Returns:
        A new TrackerState; the input state and its arrays are left untouched.

    Raises:
        ValueError: dt is not > 0 or detections have the wrong shape.
    """
    if not dt > 0:
        raise ValueError(f"dt={dt!r} must be > 0")
    detections = _as_detections(detections)
    F, Q = motion_model(dt, config.acceleration_sigma_px)
    R = config.measurement_sigma_px**2 * np.eye(2)

    predicted = []
    for track in state.tracks:
        mean, covariance = kf_predict(track.mean, track.covariance, F, Q)
        predicted.append(
            dataclasses.replace(
                track,
                mean=mean,
                covariance=covariance,
                age=track.age + 1,
                time_since_update=track.time_since_update + 1,
            )
        )

    predicted_uv = np.array([t.mean[:2] for t in predicted]).reshape(-1, 2)
    full = (
        np.flatnonzero(detections[:, 2] >= start_score)
        if start_score > 0
        else np.arange(len(detections))
    )
    matches = [
        (i, int(full[k]))
        for i, k in associate(predicted_uv, detections[full, :2], config.gating_px)
    ]
    low = np.flatnonzero(detections[:, 2] < start_score) if start_score > 0 else full[:0]
    if len(low):
        matched_tracks = {i for i, _ in matches}
        waiting = [
            i
            for i, t in enumerate(predicted)
            if i not in matched_tracks and t.hits >= config.min_hits
        ]
        matches += [
            (waiting[j], int(low[k]))
            for j, k in associate(predicted_uv[waiting], detections[low, :2], config.gating_px)
        ]

    tracks = list(predicted)
    matched_detections = set()
    for i, k in matches:
        mean, covariance = kf_update(tracks[i].mean, tracks[i].covariance, detections[k, :2], R, _H)
        tracks[i] = dataclasses.replace(
            tracks[i],
            mean=mean,
            covariance=covariance,
            hits=tracks[i].hits + 1,
            time_since_update=0,
            score=float(detections[k, 2]),
            detection_uv=detections[k, :2].copy(),
        )
        matched_detections.add(k)

    next_id = state.next_id
    velocity_variance = (config.gating_px / dt) ** 2
    position_variance = config.measurement_sigma_px**2
    initial_covariance = np.diag(
        [position_variance, position_variance, velocity_variance, velocity_variance]
    )
    for k in full:
        if k in matched_detections:
            continue
        tracks.append(
            Track(
                id=next_id,
                mean=np.array([detections[k, 0], detections[k, 1], 0.0, 0.0]),
                covariance=initial_covariance.copy(),
                score=float(detections[k, 2]),
                detection_uv=detections[k, :2].copy(),
            )
        )
        next_id += 1

    tracks = [t for t in tracks if t.time_since_update <= config.max_age]
    return TrackerState(tracks=tracks, next_id=next_id)


def reported_tracks(state: TrackerState, config: TrackerConfig) -> np.ndarray:
    """The confirmed tracks: matched at least ``min_hits`` times in total.

    Args:
        state: the tracker state.
        config: the tracker settings.

    Returns:
        (M, 6) float array [track_id, u, v, du, dv, predicted], in id order. For a track matched
        in the latest frame (predicted = 0), (u, v) is its detection's pixel; for a coasting one
        (predicted = 1) the filter's prediction. (du, dv) is always the filter's velocity.
    """
    rows = []
    for t in state.tracks:
        if t.hits < config.min_hits:
            continue
        coasting = t.time_since_update > 0
        u, v = t.mean[:2] if coasting or t.detection_uv is None else t.detection_uv
        rows.append([float(t.id), u, v, t.mean[2], t.mean[3], 1.0 if coasting else 0.0])
    return np.array(rows, dtype=float).reshape(-1, len(TRACK_COLUMNS))


class SortTracker(WitnessFreeLeafSystem):
    """SORT over the head detections: one identity per head, coasting through missed frames.

    Every ``period`` (at ``offset``) the tracker reads ``detections`` and runs :func:`sort_step`
    with dt = period on the TrackerState held in its abstract state. ``tracks`` is computed from
    that state alone (it changes only at the update events), see :func:`reported_tracks`.

    .. pydrake_system::
        name: SortTracker
        input_ports:
        - detections
        output_ports:
        - tracks

    ``detections``: (K, 3) float array [u, v, score] (K may be 0). ``tracks``: (M, 6) float array
    [track_id, u, v, du, dv, predicted] of the confirmed tracks.
    """

    def __init__(
        self,
        *,
        config: TrackerConfig,
        period: float,
        offset: float = 0.0,
        start_score: float = 0.0,
    ):
        """Builds the tracker.

        Args:
            config: the tracker settings (Scenario.perception_config.tracker).
            period: frame period, s (the detector's rate).
            offset: time of the first update, s.
            start_score: see :func:`sort_step` (the detector's ``score_threshold`` when it
                runs down to ``config.continue_score``; 0: every detection is a full one).

        Raises:
            ValueError: a setting out of range.
        """
        super().__init__()
        validate_tracker_config(config)
        if not period > 0:
            raise ValueError(f"period={period!r} must be > 0")
        if not offset >= 0:
            raise ValueError(f"offset={offset!r} must be >= 0")
        if not 0 <= start_score <= 1:
            raise ValueError(f"start_score={start_score!r} must be in [0, 1]")
        self._config = dataclasses.replace(config)
        self._period = float(period)
        self._start_score = float(start_score)
        self._detections_port = self.DeclareAbstractInputPort(
            "detections", AbstractValue.Make(np.zeros((0, 3)))
        )
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(TrackerState()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, float(offset), self._UpdateTracks)
        self._tracks_port = self.DeclareAbstractOutputPort(
            "tracks",
            lambda: AbstractValue.Make(np.zeros((0, len(TRACK_COLUMNS)))),
            self._CalcTracks,
            prerequisites_of_calc={self.abstract_state_ticket(self._state_index)},
        )

    @property
    def config(self) -> TrackerConfig:
        """The tracker settings (a copy)."""
        return dataclasses.replace(self._config)

    @property
    def period(self) -> float:
        """The frame period, s."""
        return self._period

    def get_tracker_state(self, context: Context) -> TrackerState:
        """The TrackerState held in this system's `context`."""
        return context.get_abstract_state(self._state_index).get_value()

    def set_tracker_state(self, context: Context, tracker_state: TrackerState) -> None:
        """Replaces the TrackerState held in this system's `context`."""
        context.SetAbstractState(self._state_index, tracker_state)

    def _UpdateTracks(self, context: Context, state: State) -> None:
        detections = self._detections_port.Eval(context)
        previous = context.get_abstract_state(self._state_index).get_value()
        state.get_mutable_abstract_state(self._state_index).set_value(
            sort_step(
                previous, detections, self._period, self._config, start_score=self._start_score
            )
        )

    def _CalcTracks(self, context: Context, output: AbstractValue) -> None:
        output.set_value(reported_tracks(self.get_tracker_state(context), self._config))
