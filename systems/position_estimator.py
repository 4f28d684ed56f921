"""Head positions in 3D from tracked head pixels and an overhead depth image.

Geometry (camera frame C: +x right, +y down, +z along the optical axis; pixel centres at integer
coordinates, as Drake's CameraInfo; depth images hold z along the optical axis, not range):

- A head is a sphere of radius r. The camera centre o, the head centre c and the head-centre
  pixel (u, v) lie on one ray: the pixel is the projection of c. That ray meets the sphere first
  at its near surface s = c - r d, with d the unit ray direction, so c = s + r d: the centre lies
  r further along the ray than the surface the depth image sees (:func:`head_centre_from_surface`).
- The operator's horizontal position is (c_x, c_y) in the reference frame R (z up, floor at
  z = 0; the cell passes R = world); the operator's height (top of head above the floor) is
  c_z + r.
- Reading "the top of the head straight above the centre", i.e. taking the surface point's x, y
  as the position, is off by r sin(theta) horizontally for a ray theta off the vertical: 3.7 cm for
  a 0.11 m head seen 20 degrees off-axis. The construction above has no such bias.
- The detector's blob centre is taken as the projection of c; for an off-axis sphere the image
  ellipse's centre differs from it by a fraction of a pixel at our ranges, neglected here.

:func:`robust_head_depth` reads the near surface robustly from a small disc around the pixel.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, Context, LeafSystem, State, ValueProducer
from pydrake.systems.sensors import ImageDepth16U

from barrierless.systems.camera import deproject_pixels, project_points
from barrierless.systems.operators import STATE_SIZE
from barrierless.systems.tracker import TRACK_COLUMNS

# Columns of the estimates array (M, 7).
ESTIMATE_COLUMNS = ("track_id", "x", "y", "height", "predicted", "u", "v")
# Height assumed for a person whose height has never been measured, m.
NOMINAL_HEIGHT = 1.70
# Heights a depth read may give before it is taken as a failed read (floor, table, robot), m.
DEFAULT_HEIGHT_RANGE = (1.0, 2.3)
# Slot value of an empty slot in EstimatorMemory.slot_ids.
EMPTY_SLOT = -1


def robust_head_depth(
    depth_mm: np.ndarray,
    u: float,
    v: float,
    *,
    radius_px: int,
    percentile: float = 10.0,
    min_valid_fraction: float = 0.25,
    outlier_tolerance_mm: float = 25.0,
    min_support_fraction: float = 0.05,
) -> float | None:
    """The depth of the nearest surface around a head pixel, robust to holes and outliers.

    Among the valid (non-zero) depths in the disc of radius ``radius_px`` around (u, v), clipped
    to the image, a depth that fewer than ``max(3, min_support_fraction * valid)`` valid pixels
    share within ``outlier_tolerance_mm`` is an isolated outlier (speckle, flying pixel) and
    discarded; the ``percentile`` of the rest is the head's near surface (a low percentile: the
    head is the nearest surface, the window may spill onto shoulders or floor).

    Args:
        depth_mm: (H, W) uint16 depth image, millimetres, 0 = no depth.
        u: head-centre column, px.
        v: head-centre row, px.
        radius_px: disc radius, px (>= 1).
        percentile: percentile of the kept depths, in [0, 100].
        min_valid_fraction: fewest valid pixels, as a share of the full (unclipped) disc.
        outlier_tolerance_mm: depth band within which pixels support each other, mm.
        min_support_fraction: least support of a kept depth, as a share of the valid pixels.

    Returns:
        The depth z along the optical axis, metres, or None when too few valid pixels remain
        (a hole, the image border, a pixel outside the image).

    Raises:
        ValueError: a bad image shape or parameter.
    """
    depth_mm = np.asarray(depth_mm)
    if depth_mm.ndim != 2:
        raise ValueError(f"depth_mm must be (H, W); got shape {depth_mm.shape!r}")
    if not radius_px >= 1:
        raise ValueError(f"radius_px={radius_px!r} must be >= 1")
    if not 0.0 <= percentile <= 100.0:
        raise ValueError(f"percentile={percentile!r} must be in [0, 100]")
    if not (math.isfinite(u) and math.isfinite(v)):
        return None
    r = int(radius_px)
    iu, iv = int(round(u)), int(round(v))
    height, width = depth_mm.shape
    rows = np.arange(iv - r, iv + r + 1)
    cols = np.arange(iu - r, iu + r + 1)
    disc = (rows[:, None] - v) ** 2 + (cols[None, :] - u) ** 2 <= r * r
    full_area = int(disc.sum())
    row_in = (rows >= 0) & (rows < height)
    col_in = (cols >= 0) & (cols < width)
    if not row_in.any() or not col_in.any():
        return None
    window = depth_mm[
        rows[row_in][0] : rows[row_in][-1] + 1, cols[col_in][0] : cols[col_in][-1] + 1
    ]
    values = window[disc[np.ix_(row_in, col_in)]]
    values = np.sort(values[values > 0]).astype(float)
    if len(values) < max(3, min_valid_fraction * full_area):
        return None
    support = np.searchsorted(
        values, values + outlier_tolerance_mm, side="right"
    ) - np.searchsorted(values, values - outlier_tolerance_mm, side="left")
    kept = values[support >= max(3, min_support_fraction * len(values))]
    if len(kept) == 0:
        return None
    return float(np.percentile(kept, percentile)) / 1000.0


def _check_intrinsics(K: np.ndarray) -> np.ndarray:
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3) or not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"K must be a (3, 3) intrinsic matrix with fx, fy > 0; got {K!r}")
    return K


def deproject(
    K: np.ndarray, X_RC: RigidTransform, u: float, v: float, depth_z_m: float
) -> np.ndarray:
    """The point of pixel (u, v) at depth z (along the optical axis), in frame R (one pixel of
    :func:`barrierless.systems.camera.deproject_pixels`).

    Args:
        K: (3, 3) camera intrinsics.
        X_RC: pose of the camera frame C in the reference frame R.
        u: column, px.
        v: row, px.
        depth_z_m: depth along the camera's +z axis, metres.

    Returns:
        p_RP (3,), metres.
    """
    return deproject_pixels(K, X_RC, [[u, v]], [depth_z_m])[0]


def project(K: np.ndarray, X_RC: RigidTransform, p_RP: np.ndarray) -> tuple[float, float]:
    """The pixel (u, v) of the point p_RP (the inverse of :func:`deproject`).

    Args:
        K: (3, 3) camera intrinsics.
        X_RC: pose of the camera frame C in the reference frame R.
        p_RP: (3,) point in R, metres; it must lie in front of the camera.

    Returns:
        (u, v), px.
    """
    u, v = project_points(K, X_RC, np.asarray(p_RP, dtype=float).reshape(1, 3))[0]
    return float(u), float(v)


def head_centre_from_surface(
    p_surface_R: np.ndarray, p_camera_R: np.ndarray, head_radius: float
) -> np.ndarray:
    """The head centre: head_radius beyond the near surface, along the camera ray.

    Args:
        p_surface_R: (3,) where the ray through the head-centre pixel meets the head, frame R.
        p_camera_R: (3,) the camera centre, frame R.
        head_radius: the head sphere's radius, metres.

    Returns:
        p_R_head (3,), the head centre in R. The operator's height is its z + head_radius.

    Raises:
        ValueError: head_radius is not > 0, or the surface point is the camera centre.
    """
    if not head_radius > 0:
        raise ValueError(f"head_radius={head_radius!r} must be > 0")
    ray = np.asarray(p_surface_R, dtype=float) - np.asarray(p_camera_R, dtype=float)
    length = float(np.linalg.norm(ray))
    if not length > 0:
        raise ValueError(f"p_surface_R={p_surface_R!r} must differ from p_camera_R")
    return np.asarray(p_surface_R, dtype=float) + head_radius * ray / length


def ray_point_at_height(
    K: np.ndarray, X_RC: RigidTransform, u: float, v: float, z_R: float
) -> np.ndarray | None:
    """Where the ray through pixel (u, v) crosses the horizontal plane z = z_R of frame R.

    Returns:
        p_R (3,), or None when the ray does not reach the plane in front of the camera.
    """
    direction_R = X_RC.rotation().matrix() @ np.linalg.solve(K, np.array([u, v, 1.0]))
    p_RC = X_RC.translation()
    if abs(direction_R[2]) < 1e-12:
        return None
    t = (z_R - p_RC[2]) / direction_R[2]
    if not t > 0:
        return None
    return p_RC + t * direction_R


def assign_slots(previous_slot_ids: np.ndarray, track_ids: np.ndarray) -> np.ndarray:
    """Stable slots: a live track keeps its slot; new tracks take the lowest free slots.

    New tracks are placed in increasing id order. Tracks that find no free slot are left out
    (size max_operators to the most people the cell can hold).

    Args:
        previous_slot_ids: (N,) track id per slot, EMPTY_SLOT for an empty slot.
        track_ids: ids of the live tracks.

    Returns:
        (N,) int64 track id per slot.
    """
    alive = {int(i) for i in track_ids}
    slots = np.array(
        [i if i in alive else EMPTY_SLOT for i in map(int, previous_slot_ids)], dtype=np.int64
    )
    placed = set(slots[slots != EMPTY_SLOT].tolist())
    free = iter(np.flatnonzero(slots == EMPTY_SLOT).tolist())
    for track_id in sorted(alive - placed):
        slot = next(free, None)
        if slot is None:
            break
        slots[slot] = track_id
    return slots


@dataclasses.dataclass(frozen=True)
class EstimatorMemory:
    """What the estimator keeps between frames (its abstract state).

    Attributes:
        slot_ids: (max_operators,) int64 track id per operator_states slot, EMPTY_SLOT if empty.
        last_heights: last successfully measured height per live track id, m.
    """

    slot_ids: np.ndarray
    last_heights: dict[int, float] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class _Estimate:
    memory: EstimatorMemory
    operator_states: np.ndarray
    estimates: np.ndarray


class PositionEstimator(LeafSystem):
    """Turns tracked head pixels and the depth image into operator positions and heights.

    Per track: the near-surface depth around its pixel (:func:`robust_head_depth`), deprojected
    and moved one head radius along the ray (:func:`head_centre_from_surface`).

    Slot rule: a track keeps its ``operator_states`` slot while it lives; new tracks take the
    lowest free slots in id order (:func:`assign_slots`); empty slots are all zeros.

    Missing-depth rule: the depth is read only for tracks matched in the latest frame
    (predicted = 0; a coasting track's pixel is a guess, so whatever lies there says nothing
    about the person). When the read fails (hole, border, too few valid pixels, or a height
    outside ``height_range``) or the track coasts, the pixel's ray is intersected with the
    horizontal plane of the head centre at the track's last measured height, or at
    ``nominal_height`` if it never had one. The person stays present either way. At 20 degrees off
    the vertical, a 0.15 m height error moves the position by 5 cm.

    State: the slot table and the last measured heights live in the abstract state. The
    outputs are computed from that state and the current inputs; a periodic event (align
    ``period`` and ``offset`` with the tracker's) stores what the outputs showed just before it,
    so that state and outputs stay consistent whatever the event ordering.

    .. pydrake_system::
        name: PositionEstimator
        input_ports:
        - tracks
        - depth_image_16u
        output_ports:
        - operator_states
        - estimates

    ``tracks``: (M, 6) [track_id, u, v, du, dv, predicted] from SortTracker.
    ``depth_image_16u``: ImageDepth16U, millimetres, 0 = no depth.
    ``operator_states``: STATE_SIZE values per slot [x, y, height, present], frame R.
    ``estimates``: (M, 7) [track_id, x, y, height, predicted, u, v] per track, in input order
    (including tracks that found no slot).
    """

    def __init__(
        self,
        *,
        K: np.ndarray,
        X_RC: RigidTransform,
        head_radius: float,
        max_operators: int,
        period: float,
        offset: float = 0.0,
        depth_window_px: int | None = None,
        nominal_height: float = NOMINAL_HEIGHT,
        height_range: tuple[float, float] = DEFAULT_HEIGHT_RANGE,
    ):
        """Builds the estimator.

        Args:
            K: (3, 3) depth camera intrinsics.
            X_RC: pose of the depth camera frame C in the reference frame R (z up, floor z = 0).
            head_radius: head sphere radius, m (PerceptionConfig.head_radius).
            max_operators: slots of operator_states (PerceptionConfig.max_operators).
            period: how often the slot table and heights are stored, s (the tracker's period).
            offset: time of the first store, s (the tracker's offset).
            depth_window_px: radius of the depth disc, px. Default: half the image radius of a
                head_radius head whose top stands nominal_height above the floor under the
                camera (16 px for the default Kinect cell).
            nominal_height: height assumed for a never-measured person, m.
            height_range: (low, high) heights a depth read may give, m.

        Raises:
            ValueError: a bad argument, quoting it.
        """
        super().__init__()
        self._K = _check_intrinsics(K)
        if not head_radius > 0:
            raise ValueError(f"head_radius={head_radius!r} must be > 0")
        if not max_operators >= 0:
            raise ValueError(f"max_operators={max_operators!r} must be >= 0")
        if not period > 0:
            raise ValueError(f"period={period!r} must be > 0")
        if not offset >= 0:
            raise ValueError(f"offset={offset!r} must be >= 0")
        low, high = height_range
        if not 0 < low < high:
            raise ValueError(f"height_range={height_range!r} must satisfy 0 < low < high")
        if not low <= nominal_height <= high:
            raise ValueError(f"nominal_height={nominal_height!r} must lie in {height_range!r}")
        self._X_RC = RigidTransform(X_RC)
        self._p_RC = self._X_RC.translation().copy()
        self._head_radius = float(head_radius)
        self._n = int(max_operators)
        self._nominal_height = float(nominal_height)
        self._height_range = (float(low), float(high))
        if depth_window_px is None:
            typical_range = max(self._p_RC[2] - nominal_height, 0.5)
            depth_window_px = max(2, int(0.5 * self._K[0, 0] * head_radius / typical_range))
        if not depth_window_px >= 1:
            raise ValueError(f"depth_window_px={depth_window_px!r} must be >= 1")
        self._window = int(depth_window_px)

        self._tracks_port = self.DeclareAbstractInputPort(
            "tracks", AbstractValue.Make(np.zeros((0, len(TRACK_COLUMNS))))
        )
        self._depth_port = self.DeclareAbstractInputPort(
            "depth_image_16u", AbstractValue.Make(ImageDepth16U())
        )
        self._memory_index = self.DeclareAbstractState(
            AbstractValue.Make(EstimatorMemory(slot_ids=np.full(self._n, EMPTY_SLOT, np.int64)))
        )
        self._cache = self.DeclareCacheEntry(
            description="estimate",
            value_producer=ValueProducer(allocate=self._AllocateEstimate, calc=self._CalcEstimate),
            prerequisites_of_calc={
                self.abstract_state_ticket(self._memory_index),
                self.input_port_ticket(self._tracks_port.get_index()),
                self.input_port_ticket(self._depth_port.get_index()),
            },
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(float(period), float(offset), self._StoreMemory)
        self.DeclareVectorOutputPort(
            "operator_states",
            BasicVector(STATE_SIZE * self._n),
            self._CalcOperatorStates,
            prerequisites_of_calc={self._cache.ticket()},
        )
        self.DeclareAbstractOutputPort(
            "estimates",
            lambda: AbstractValue.Make(np.zeros((0, len(ESTIMATE_COLUMNS)))),
            self._CalcEstimates,
            prerequisites_of_calc={self._cache.ticket()},
        )

    @property
    def depth_window_px(self) -> int:
        """The radius of the depth disc, px."""
        return self._window

    def get_memory(self, context: Context) -> EstimatorMemory:
        """The slot table and last heights held in this system's `context`."""
        return context.get_abstract_state(self._memory_index).get_value()

    def estimate_track(
        self, depth_mm: np.ndarray, u: float, v: float, predicted: bool, last_height: float | None
    ) -> tuple[np.ndarray, float, bool]:
        """One track's head centre and height.

        Args:
            depth_mm: (H, W) depth image, mm.
            u: head pixel column.
            v: head pixel row.
            predicted: whether the track coasts (its depth is then not read).
            last_height: the track's last measured height, or None.

        Returns:
            (p_R_head (3,), height, measured): measured is True when the depth read succeeded.
        """
        if not predicted:
            z = robust_head_depth(depth_mm, u, v, radius_px=self._window)
            if z is not None:
                p_surface = deproject(self._K, self._X_RC, u, v, z)
                p_head = head_centre_from_surface(p_surface, self._p_RC, self._head_radius)
                height = float(p_head[2]) + self._head_radius
                if self._height_range[0] <= height <= self._height_range[1]:
                    return p_head, height, True
        height = self._nominal_height if last_height is None else last_height
        p_head = ray_point_at_height(self._K, self._X_RC, u, v, height - self._head_radius)
        if p_head is None:
            # The ray misses the head plane (a camera that does not look down): keep the person
            # present, at the nominal range along the ray.
            range_z = max(abs(self._p_RC[2] - height), self._head_radius)
            p_head = deproject(self._K, self._X_RC, u, v, range_z)
        return p_head, height, False

    def _AllocateEstimate(self) -> AbstractValue:
        return AbstractValue.Make(
            _Estimate(
                memory=EstimatorMemory(slot_ids=np.full(self._n, EMPTY_SLOT, np.int64)),
                operator_states=np.zeros(STATE_SIZE * self._n),
                estimates=np.zeros((0, len(ESTIMATE_COLUMNS))),
            )
        )

    def estimate_frame(
        self, tracks: np.ndarray, depth_mm: np.ndarray, memory: EstimatorMemory
    ) -> tuple[np.ndarray, np.ndarray, EstimatorMemory]:
        """One frame without a Context (what the outputs compute; `barrierless perceive` calls it).

        Args:
            tracks: (M, 6) [track_id, u, v, du, dv, predicted].
            depth_mm: (H, W) depth image, mm.
            memory: the slot table and last heights after the previous frame.

        Returns:
            (estimates (M, 7), operator_states (STATE_SIZE * max_operators,), the new memory).
        """
        tracks = np.asarray(tracks, dtype=float).reshape(-1, len(TRACK_COLUMNS))
        estimates = np.zeros((len(tracks), len(ESTIMATE_COLUMNS)))
        last_heights = {}
        for row, (track_id, u, v, _, _, predicted) in enumerate(tracks):
            track_id = int(track_id)
            previous = memory.last_heights.get(track_id)
            p_head, height, measured = self.estimate_track(
                depth_mm, u, v, predicted > 0.5, previous
            )
            if measured:
                last_heights[track_id] = height
            elif previous is not None:
                last_heights[track_id] = previous
            estimates[row] = [track_id, p_head[0], p_head[1], height, predicted, u, v]
        slot_ids = assign_slots(memory.slot_ids, estimates[:, 0].astype(np.int64))
        operator_states = np.zeros((self._n, STATE_SIZE))
        row_of = {int(i): r for r, i in enumerate(estimates[:, 0])}
        for slot, track_id in enumerate(slot_ids):
            if track_id != EMPTY_SLOT:
                _, x, y, height = estimates[row_of[int(track_id)], :4]
                operator_states[slot] = [x, y, height, 1.0]
        new_memory = EstimatorMemory(slot_ids=slot_ids, last_heights=last_heights)
        return estimates, operator_states.reshape(-1), new_memory

    def initial_memory(self) -> EstimatorMemory:
        """The memory before the first frame: all slots empty, no heights."""
        return EstimatorMemory(slot_ids=np.full(self._n, EMPTY_SLOT, np.int64))

    def _CalcEstimate(self, context: Context, value: AbstractValue) -> None:
        estimates, operator_states, memory = self.estimate_frame(
            self._tracks_port.Eval(context),
            self._depth_port.Eval(context).data[:, :, 0],
            self.get_memory(context),
        )
        value.set_value(
            _Estimate(memory=memory, operator_states=operator_states, estimates=estimates)
        )

    def _StoreMemory(self, context: Context, state: State) -> None:
        memory = self._cache.Eval(context).memory
        state.get_mutable_abstract_state(self._memory_index).set_value(
            EstimatorMemory(slot_ids=memory.slot_ids.copy(), last_heights=dict(memory.last_heights))
        )

    def _CalcOperatorStates(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._cache.Eval(context).operator_states)

    def _CalcEstimates(self, context: Context, output: AbstractValue) -> None:
        output.set_value(self._cache.Eval(context).estimates.copy())
