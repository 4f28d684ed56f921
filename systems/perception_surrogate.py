"""A perception surrogate: the rendered chain's output, from the truth and measured statistics.

Rendering a 640 x 480 depth frame, running the CNN, SORT and the estimator costs tens of
milliseconds a frame; a Monte-Carlo trial of thousands needs less. The surrogate gives the same
output as the rendered chain (the estimator's ``operator_states``: x, y, height, present per
slot, at the camera rate, ``processing_latency`` after each capture) from the true operator
states, with error statistics fitted on recordings of the rendered chain
(``barrierless fit-surrogate``, stored in ``models/perception_surrogate.json``):

- **Detection** of a head in a frame with a probability that depends on its visibility: the
  share of its disc inside the image's valid depth area (the band without depth at the border
  excluded), binned, and on its distance from that band. A head outside the image is never
  detected. Occlusion (by the arm, by other people) is not modelled.
- **Tracks** as SORT makes them: reported once detected ``min_hits`` times, coasting on a
  constant-velocity prediction through up to ``max_age`` missed frames, then dropped (the
  tracker's own settings, from the scenario).
- **Errors**: a detected head is reported at its true position plus a Gaussian horizontal error
  (fitted bias and covariance) and a Gaussian height error (fitted bias and sigma). The
  horizontal error may have a part that is constant per person (fitted
  ``horizontal_offset_covariance_m2``: hair, headwear and head pitch move one person's fitted
  centre the same way in every frame), drawn once per person and trial, and a part drawn per
  frame (``horizontal_covariance_m2``).

Randomness: frame k draws from ``np.random.default_rng([seed, k])``, the seed a numeric
parameter in the Context (:meth:`PerceptionSurrogate.set_seed`), so any trial replays.
"""

from __future__ import annotations

import bisect
import dataclasses
import functools
import json
import pathlib

import numpy as np
from pydrake.systems.framework import BasicVector, Context

from barrierless.systems.frame_rng import FrameGenerators
from barrierless.systems.leaf_system import WitnessFreeLeafSystem
from barrierless.systems.operators import STATE_SIZE
from barrierless.systems.pinhole import camera_from_world, check_intrinsics, project_with

# Points of the unit disc used to measure the visible share of a head disc (a 9 x 9 grid).
_GRID = np.stack(np.meshgrid(np.linspace(-1, 1, 9), np.linspace(-1, 1, 9)), axis=-1).reshape(-1, 2)
_DISC = _GRID[np.linalg.norm(_GRID, axis=1) <= 1.0]


@dataclasses.dataclass(frozen=True)
class SurrogateStatistics:
    """Error statistics of the rendered perception chain (what ``fit-surrogate`` measures).

    Attributes:
        visibility_edges: bin edges of the visible share of the head disc (ascending, 0 .. 1).
        border_edges_px: bin edges of the head centre's distance from the valid-depth area's
            edge, px (ascending, from 0).
        detection_probability: (len(visibility_edges) - 1, len(border_edges_px) - 1)
            probabilities that the detector finds a head in a frame.
        horizontal_bias_m: mean [x, y] error of a reported head, m.
        horizontal_covariance_m2: 2 x 2 covariance of that error from frame to frame, m^2.
        height_bias_m: mean height error, m.
        height_sigma_m: standard deviation of the height error, m.
        source: what the statistics were fitted on.
        frames: camera frames in the fit.
        heads: frame-head pairs in the fit.
        horizontal_offset_covariance_m2: 2 x 2 covariance of the constant per-person part of
            the error (between people), m^2; zero (the default, and fits made before it
            existed): every frame's error independent.
    """

    visibility_edges: tuple[float, ...]
    border_edges_px: tuple[float, ...]
    detection_probability: tuple[tuple[float, ...], ...]
    horizontal_bias_m: tuple[float, float]
    horizontal_covariance_m2: tuple[tuple[float, float], tuple[float, float]]
    height_bias_m: float
    height_sigma_m: float
    source: str = ""
    frames: int = 0
    heads: int = 0
    horizontal_offset_covariance_m2: tuple[tuple[float, float], tuple[float, float]] = (
        (0.0, 0.0),
        (0.0, 0.0),
    )

    def __post_init__(self):
        p = np.asarray(self.detection_probability, dtype=float)
        shape = (len(self.visibility_edges) - 1, len(self.border_edges_px) - 1)
        if p.shape != shape:
            raise ValueError(f"detection_probability has shape {p.shape}, the bins give {shape}")
        if not np.all((p >= 0.0) & (p <= 1.0)):
            raise ValueError(f"detection_probability={p.tolist()!r} must lie in [0, 1]")
        cov = np.asarray(self.horizontal_covariance_m2, dtype=float)
        for name in ("horizontal_covariance_m2", "horizontal_offset_covariance_m2"):
            cov = np.asarray(getattr(self, name), dtype=float)
            if cov.shape != (2, 2) or np.any(np.linalg.eigvalsh((cov + cov.T) / 2) < -1e-15):
                raise ValueError(f"{name}={cov.tolist()!r} must be a 2x2 covariance")
        if not self.height_sigma_m >= 0.0:
            raise ValueError(f"height_sigma_m={self.height_sigma_m!r} must be >= 0")

    def probability(self, visibility: np.ndarray, border_px: np.ndarray) -> np.ndarray:
        """Detection probability of heads with these visible shares and border distances."""
        visibility = np.asarray(visibility, dtype=float)
        visibility_edges, border_edges, table = self._arrays
        i = np.searchsorted(visibility_edges, visibility, side="right") - 1
        j = np.searchsorted(border_edges, border_px, side="right") - 1
        # Clamped to the table (np.minimum/np.maximum: np.clip's overhead is many times theirs).
        i = np.minimum(np.maximum(i, 0), len(visibility_edges) - 2)
        j = np.minimum(np.maximum(j, 0), len(border_edges) - 2)
        return np.where(visibility > 0.0, table[i, j], 0.0)

    def probability_of(self, visibility: list[float], border_px: list[float]) -> list[float]:
        """:meth:`probability` for a few heads as Python floats (its lookups, by bisection:
        numpy's per-call cost is many times a handful of lookups; the same values, NaN
        included, tests/test_perception_surrogate.py)."""
        visibility_edges, border_edges, table = self._lists
        last_i, last_j = len(visibility_edges) - 2, len(border_edges) - 2
        found = []
        for v, b in zip(visibility, border_px, strict=True):
            if not v > 0.0:
                found.append(0.0)
                continue
            i = min(max(bisect.bisect_right(visibility_edges, v) - 1, 0), last_i)
            j = min(max(bisect.bisect_right(border_edges, b) - 1, 0), last_j)
            found.append(table[i][j])
        return found

    @functools.cached_property
    def _lists(self) -> tuple[list, list, list]:
        """The bin edges and the probability table as lists of floats (made once)."""
        visibility_edges, border_edges, table = self._arrays
        return visibility_edges.tolist(), border_edges.tolist(), table.astype(float).tolist()

    @functools.cached_property
    def _arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The bin edges and the probability table as arrays (made once)."""
        return (
            np.asarray(self.visibility_edges, dtype=float),
            np.asarray(self.border_edges_px, dtype=float),
            np.asarray(self.detection_probability),
        )

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=1)

    @staticmethod
    def from_json(text: str, *, source: str = "") -> SurrogateStatistics:
        """Parses :meth:`to_json` output.

        Raises:
            ValueError: malformed content, naming ``source`` and the field.
        """
        try:
            data = json.loads(text)
            fields = {f.name for f in dataclasses.fields(SurrogateStatistics)}
            unknown = set(data) - fields
            if unknown:
                raise ValueError(f"unknown fields {sorted(unknown)}")
            data["visibility_edges"] = tuple(data["visibility_edges"])
            data["border_edges_px"] = tuple(data["border_edges_px"])
            data["detection_probability"] = tuple(map(tuple, data["detection_probability"]))
            data["horizontal_bias_m"] = tuple(data["horizontal_bias_m"])
            data["horizontal_covariance_m2"] = tuple(map(tuple, data["horizontal_covariance_m2"]))
            if "horizontal_offset_covariance_m2" in data:
                data["horizontal_offset_covariance_m2"] = tuple(
                    map(tuple, data["horizontal_offset_covariance_m2"])
                )
            return SurrogateStatistics(**data)
        except (KeyError, TypeError, ValueError, json.JSONDecodeError) as error:
            raise ValueError(f"{source or 'surrogate statistics'}: {error}") from error

    @staticmethod
    def load(path: str | pathlib.Path) -> SurrogateStatistics:
        path = pathlib.Path(path)
        if not path.is_file():
            raise ValueError(f"perception surrogate statistics {str(path)!r} do not exist")
        try:
            text = path.read_text()
        except UnicodeDecodeError as e:
            raise ValueError(
                f"perception surrogate statistics {str(path)!r}: not text ({e})"
            ) from None
        return SurrogateStatistics.from_json(text, source=str(path))


def person_offsets(statistics: SurrogateStatistics, seed: int, count: int) -> np.ndarray | None:
    """The constant per-person part of the horizontal error of a trial's ``count`` people,
    (count, 2) m, drawn from ``SeedSequence(seed, spawn_key=(1,))`` (a stream apart from the
    frames' ``SeedSequence([seed, frame])``); None when the statistics have none."""
    cov = np.asarray(statistics.horizontal_offset_covariance_m2, dtype=float)
    if not np.any(cov):
        return None
    chol = np.linalg.cholesky(cov + 1e-18 * np.eye(2))
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(1,)))
    return rng.standard_normal((count, 2)) @ chol.T


class PersonOffsets:
    """:func:`person_offsets` of one statistics and head count, kept for the latest seed (a
    pure function of the seed: a trial's frames all read the same draw)."""

    def __init__(self, statistics: SurrogateStatistics, count: int):
        self._statistics, self._count = statistics, int(count)
        self._seed: int | None = None
        self._offsets: np.ndarray | None = None

    def __call__(self, seed: int) -> np.ndarray | None:
        if seed != self._seed:
            self._seed = seed
            self._offsets = person_offsets(self._statistics, seed, self._count)
        return self._offsets


def head_visibility(
    uv: np.ndarray, radius_px: np.ndarray, *, width: int, height: int, border_px
) -> tuple[np.ndarray, np.ndarray]:
    """Visible share of each head disc and its centre's distance from the valid-depth edge.

    Args:
        uv: (N, 2) projected head centres, px.
        radius_px: (N,) projected head radii, px.
        width, height: image size, px.
        border_px: [left, right, top, bottom] band without depth, px.

    Returns:
        (visible share in [0, 1], distance of the centre from the valid area's edge, px; 0
        outside it).
    """
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    r = np.asarray(radius_px, dtype=float).reshape(-1)
    left, right, top, bottom = (float(b) for b in border_px)
    lo = np.array([left, top])
    hi = np.array([width - 1 - right, height - 1 - bottom])
    if not len(uv):
        return np.zeros(0), np.zeros(0)
    border = np.minimum(uv - lo, hi - uv).min(axis=1)
    # A disc wholly inside the valid area (its box's corners inside) or wholly outside it (its
    # box beyond an edge) needs no grid: every grid point uv + r g has |g| <= 1 per axis, and
    # rounding is monotonic, so uv - r <= uv + r g <= uv + r as computed. Only the discs that
    # straddle an edge (and non-finite ones) are counted point by point.
    visible = np.zeros(len(uv))
    straddling = []
    (lo_u, lo_v), (hi_u, hi_v) = lo.tolist(), hi.tolist()
    for i, ((u, v), radius) in enumerate(zip(uv.tolist(), r.tolist(), strict=True)):
        if u - radius >= lo_u and v - radius >= lo_v and u + radius <= hi_u and v + radius <= hi_v:
            visible[i] = 1.0
        elif not (u + radius < lo_u or u - radius > hi_u or v + radius < lo_v or v - radius > hi_v):
            straddling.append(i)
    if straddling:
        points = uv[straddling, None, :] + r[straddling, None, None] * _DISC[None, :, :]
        visible[straddling] = np.all((points >= lo) & (points <= hi), axis=2).mean(axis=1)
    return visible, np.maximum(border, 0.0)


def head_visibility_of(
    u: float, v: float, radius_px: float, bounds: tuple[float, float, float, float]
) -> tuple[float, float]:
    """:func:`head_visibility` of one head as Python floats (the same arithmetic; a frame's few
    heads cost less so than numpy's per-call overhead), ``bounds`` the valid area's
    [lo_u, lo_v, hi_u, hi_v], px (``left, top, width - 1 - right, height - 1 - bottom``).
    Finite ``u``, ``v`` only (a head in front of the camera)."""
    lo_u, lo_v, hi_u, hi_v = bounds
    border = max(min(u - lo_u, hi_u - u, v - lo_v, hi_v - v), 0.0)
    if u - radius_px >= lo_u and v - radius_px >= lo_v and u + radius_px <= hi_u:
        if v + radius_px <= hi_v:
            return 1.0, border
    if u + radius_px < lo_u or u - radius_px > hi_u or v + radius_px < lo_v:
        return 0.0, border
    if v - radius_px > hi_v:
        return 0.0, border
    pu, pv = u + radius_px * _DISC[:, 0], v + radius_px * _DISC[:, 1]
    inside = (pu >= lo_u) & (pv >= lo_v) & (pu <= hi_u) & (pv <= hi_v)
    return float(inside.mean()), border


def head_visibility_by_grid(
    uv: np.ndarray, radius_px: np.ndarray, *, width: int, height: int, border_px
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`head_visibility` counting every disc point by point (its reference)."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    r = np.asarray(radius_px, dtype=float).reshape(-1)
    left, right, top, bottom = (float(b) for b in border_px)
    lo = np.array([left, top])
    hi = np.array([width - 1 - right, height - 1 - bottom])
    points = uv[:, None, :] + r[:, None, None] * _DISC[None, :, :]
    inside = np.all((points >= lo) & (points <= hi), axis=2)
    visible = inside.mean(axis=1) if len(uv) else np.zeros(0)
    border = np.minimum(uv - lo, hi - uv).min(axis=1) if len(uv) else np.zeros(0)
    return visible, np.maximum(border, 0.0)


# Discrete-state layout of one track (a row per true operator): SORT's hit and miss counts,
# whether it has a position yet, its position, velocity and height, and its output slot (-1:
# none). A new track is all zeros but for the slot.
_HITS, _MISSES, _HAS_XY, _X, _Y, _VX, _VY, _HEIGHT, _SLOT = range(9)
_TRACK_SIZE = 9
_NEW_TRACK = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0])
_NEW_TRACK_VALUES = _NEW_TRACK.tolist()


class SeededSystem(WitnessFreeLeafSystem):
    """A LeafSystem whose random draws come from a seed held as a numeric parameter of its
    Context (:meth:`set_seed`), so that a trial replays from its seed."""

    def _declare_seed(self, seed: int) -> None:
        self._seed_index = self.DeclareNumericParameter(BasicVector([float(seed)]))

    def set_seed(self, context: Context, seed: int) -> None:
        """Sets the seed of this system's random draws in its Context."""
        if int(seed) != seed or seed < 0:
            raise ValueError(f"seed={seed!r} must be an integer >= 0")
        context.get_mutable_numeric_parameter(self._seed_index).SetAtIndex(0, float(seed))

    def get_seed(self, context: Context) -> int:
        return int(context.get_numeric_parameter(self._seed_index).GetAtIndex(0))


class PerceptionSurrogate(SeededSystem):
    """The rendered chain's ``operator_states`` from the true ones (see the module docstring).

    .. pydrake_system::
        name: PerceptionSurrogate
        input_ports:
        - true_states
        output_ports:
        - operator_states

    ``true_states``: STATE_SIZE per true operator (x, y, head-top height, present), sampled at
    the capture time. ``operator_states``: STATE_SIZE per output slot, as the estimator gives
    them. Each true operator has its own track (no identity switches, no ghosts: the rendered
    chain measured none).

    State: the tracks (SORT-like counts, position, velocity, height, output slot per true
    operator) and the output, numeric, updated by one unrestricted update a frame (unrestricted
    so that it applies before the discrete updates at the same instant read the output).
    """

    def __init__(
        self,
        *,
        statistics: SurrogateStatistics,
        num_operators: int,
        max_operators: int,
        K: np.ndarray,
        X_WC,
        width: int,
        height: int,
        border_px,
        head_radius: float,
        min_hits: int,
        max_age: int,
        period: float,
        offset: float,
        seed: int = 0,
    ):
        super().__init__()
        if not period > 0:
            raise ValueError(f"period={period!r} must be > 0")
        if max_operators < 1:
            raise ValueError(f"max_operators={max_operators!r} must be >= 1")
        if min_hits < 1 or max_age < 0:
            raise ValueError(f"min_hits={min_hits!r} must be >= 1 and max_age={max_age!r} >= 0")
        self._stats = statistics
        self._n = int(num_operators)
        self._slots = int(max_operators)
        self._K = check_intrinsics(K)
        self._X_WC = X_WC
        self._size = (int(width), int(height))
        self._border = list(border_px)
        self._head_radius = float(head_radius)
        self._min_hits = int(min_hits)
        self._max_age = int(max_age)
        self._period = float(period)
        self._offset = float(offset)
        self._horizontal_bias = np.asarray(statistics.horizontal_bias_m, dtype=float)
        self._offsets = PersonOffsets(statistics, self._n)
        # Camera from world, once (as project_points and RigidTransform.inverse compute it).
        self._T_CW = camera_from_world(X_WC)
        self._X_CW = X_WC.inverse()
        self._cov_chol = np.linalg.cholesky(
            np.asarray(statistics.horizontal_covariance_m2) + 1e-18 * np.eye(2)
        )
        self._true_port = self.DeclareVectorInputPort("true_states", STATE_SIZE * self._n)
        self._declare_seed(seed)
        self._frame_rng = FrameGenerators()
        self._tracks_index = self.DeclareDiscreteState(np.tile(_NEW_TRACK, self._n))
        self._states_index = self.DeclareDiscreteState(np.zeros(STATE_SIZE * self._slots))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, self._offset, self._Update)
        # The state itself, copied by Drake (no Python callback).
        self.DeclareStateOutputPort("operator_states", self._states_index)

    def _Update(self, context, state):
        seed = self.get_seed(context)
        frame = int(round((context.get_time() - self._offset) / self._period))
        # The same generator as np.random.default_rng([seed, frame]), made faster.
        rng = self._frame_rng(seed, max(frame, 0))
        truth = self._true_port.Eval(context).reshape(self._n, STATE_SIZE)
        # The tracks as Python floats: a handful of values each, for which numpy's per-call
        # cost is many times the arithmetic (the same IEEE operations, in the same order).
        tracks = context.get_discrete_state(self._tracks_index).value().reshape(self._n, -1)
        tracks = tracks.tolist()
        detected = self._detected(truth, rng).tolist()
        noise = rng.standard_normal((self._n, 3))
        heights = truth[:, 2].tolist()
        height_noise = noise[:, 2].tolist()
        height_bias, height_sigma = self._stats.height_bias_m, self._stats.height_sigma_m
        period = self._period
        used = {int(track[_SLOT]) for track in tracks if track[_SLOT] >= 0}
        out = [0.0] * (STATE_SIZE * self._slots)
        offsets = self._offsets(seed)
        for i, track in enumerate(tracks):
            if detected[i]:
                xy = truth[i, :2] + self._horizontal_bias + self._cov_chol @ noise[i, :2]
                if offsets is not None:
                    xy = xy + offsets[i]
                x, y = xy.tolist()
                if track[_HAS_XY] and track[_MISSES] == 0:
                    track[_VX] = (x - track[_X]) / period
                    track[_VY] = (y - track[_Y]) / period
                track[_X], track[_Y] = x, y
                track[_HAS_XY], track[_MISSES] = 1.0, 0.0
                track[_HITS] += 1.0
                track[_HEIGHT] = heights[i] + height_bias + height_sigma * height_noise[i]
            elif track[_HAS_XY]:
                track[_MISSES] += 1.0
                track[_X] = track[_X] + track[_VX] * period
                track[_Y] = track[_Y] + track[_VY] * period
                if track[_MISSES] > self._max_age:
                    track[:] = _NEW_TRACK_VALUES
            reported = bool(track[_HAS_XY]) and track[_HITS] >= self._min_hits
            slot = int(track[_SLOT])
            if reported and slot < 0:
                free = [s for s in range(self._slots) if s not in used]
                if free:
                    slot = free[0]
                    track[_SLOT] = slot
                    used.add(slot)
            if not reported and slot >= 0:
                used.discard(slot)
                slot = -1
                track[_SLOT] = slot
            if reported and slot >= 0:
                k = STATE_SIZE * slot
                out[k : k + STATE_SIZE] = [track[_X], track[_Y], track[_HEIGHT], 1.0]
        state.get_mutable_discrete_state(self._tracks_index).SetFromVector(
            np.array(tracks, dtype=float).ravel()
        )
        state.get_mutable_discrete_state(self._states_index).SetFromVector(np.array(out))

    def _detected(self, truth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        draws = rng.random(self._n)
        present = truth[:, 3] > 0.5
        if not present.any():
            return np.zeros(self._n, dtype=bool)
        centres = truth[:, :3].copy()  # head centres: a head radius below the head's top
        centres[:, 2] -= self._head_radius
        uv = project_with(self._K, self._T_CW, centres)
        depth = self._X_CW.multiply(centres.T)[2]
        radius_px = self._K[0, 0] * self._head_radius / np.maximum(depth, 1e-6)
        visible, border = head_visibility(
            uv, radius_px, width=self._size[0], height=self._size[1], border_px=self._border
        )
        visible = np.where(depth > 0, visible, 0.0)
        probability = self._stats.probability_of(visible.tolist(), border.tolist())
        return present & (draws < probability)
