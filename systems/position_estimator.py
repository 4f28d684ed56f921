"""The position estimator: head positions in 3D from tracked head pixels and an overhead depth
image, as a LeafSystem (the geometry is in `barrierless.systems.head_geometry`)."""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, Context, State, ValueProducer
from pydrake.systems.sensors import ImageDepth16U

from barrierless.systems.head_ellipsoid import EllipsoidFitParams, fit_head_ellipsoids
from barrierless.systems.head_geometry import (
    deproject,
    fit_head_centre,
    head_centre_range,
    head_silhouette_radius,
    ray_point_at_height,
)
from barrierless.systems.leaf_system import WitnessFreeLeafSystem
from barrierless.systems.operators import STATE_SIZE
from barrierless.systems.pinhole import check_intrinsics
from barrierless.systems.tracker import TRACK_COLUMNS

# Columns of the estimates array (M, 7).
ESTIMATE_COLUMNS = ("track_id", "x", "y", "height", "predicted", "u", "v")
# Height assumed for a person whose height has never been measured, m.
NOMINAL_HEIGHT = 1.70
# Heights a depth read may give before it is taken as a failed read (floor, table, robot), m.
DEFAULT_HEIGHT_RANGE = (1.0, 2.3)
# Slot value of an empty slot in EstimatorMemory.slot_ids.
EMPTY_SLOT = -1
# The head models of PositionEstimator: "ellipsoid" (all heads of a frame fitted at once) and
# "sphere" (the per-track sphere fit it replaced, kept as the reference).
HEAD_MODELS = ("ellipsoid", "sphere")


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
        head_shapes: frames whose head looked like one, per live track id (the head-shape rule).
    """

    slot_ids: np.ndarray
    last_heights: dict[int, float] = dataclasses.field(default_factory=dict)
    # Per live track id: frames whose head fitted a head (or gave no depth), up to
    # head_shape_hits; a track at head_shape_hits is reported.
    head_shapes: dict[int, int] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class _Estimate:
    memory: EstimatorMemory
    operator_states: np.ndarray
    estimates: np.ndarray


class PositionEstimator(WitnessFreeLeafSystem):
    """Turns tracked head pixels and the depth image into operator positions and heights.

    Head model ``"ellipsoid"`` (the default): the heads of every track matched in the frame are
    fitted at once as upright ellipsoids (:func:`fit_head_ellipsoids`: any yaw, breadth and
    length from the depth, the vertical semi-axis with a prior of half an adult head's height);
    the position is the ellipsoid's centre, the height its crown. The cost of a frame barely
    grows with the number of people.

    Head model ``"sphere"`` (the reference it replaced): per track, the head centre's range
    along its pixel's ray, from every depth pixel of a disc around it
    (:func:`head_centre_range`); the head's radius from its outline
    (:func:`head_silhouette_radius`; the assumed head_radius when that is refused); the centre
    fitted to the head's surface with that radius (:func:`fit_head_centre`; when the fit is
    refused, the centre on the ray). The height is the centre's z plus the radius.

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
    (including tracks that found no slot; with ``head_shape_hits``, only the tracks the
    head-shape rule has let through).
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
        head_model: str = "ellipsoid",
        ellipsoid_params: EllipsoidFitParams | None = None,
        head_shape_hits: int = 0,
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
            head_model: "ellipsoid" or "sphere" (see the class).
            ellipsoid_params: settings of the ellipsoid fit (default EllipsoidFitParams(), from
                one start only with ``head_shape_hits``).
            head_shape_hits: the head-shape rule (``TrackerConfig.head_shape_hits``): a track is
                reported only once this many of its frames fitted an upright head ellipsoid or
                gave no depth at all; 0 (default): every track. Needs the ellipsoid model.

        Raises:
            ValueError: a bad argument, quoting it.
        """
        super().__init__()
        self._K = check_intrinsics(K)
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
        if head_model not in HEAD_MODELS:
            raise ValueError(f"head_model={head_model!r} must be one of {HEAD_MODELS}")
        self._head_model = head_model
        if int(head_shape_hits) != head_shape_hits or head_shape_hits < 0:
            raise ValueError(f"head_shape_hits={head_shape_hits!r} must be an integer >= 0")
        if head_shape_hits and head_model != "ellipsoid":
            raise ValueError(f"head_shape_hits={head_shape_hits!r} needs head_model='ellipsoid'")
        self._head_shape_hits = int(head_shape_hits)
        if ellipsoid_params is None:
            # The head-shape rule counts fits accepted from the track's pixel: the further
            # starts, which turn refused fits into accepted ones, are off with it (as in the
            # fused chain, head_locator.FUSED_FIT_PARAMS).
            ellipsoid_params = (
                EllipsoidFitParams(extra_starts=0) if head_shape_hits else EllipsoidFitParams()
            )
        self._ellipsoid_params = ellipsoid_params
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
        """One track's head centre and height (:meth:`estimate_tracks` of one track).

        Args:
            depth_mm: (H, W) depth image, mm.
            u: head pixel column.
            v: head pixel row.
            predicted: whether the track coasts (its depth is then not read).
            last_height: the track's last measured height, or None.

        Returns:
            (p_R_head (3,), height, measured): measured is True when the depth read succeeded.
        """
        points, heights, measured = self.estimate_tracks(
            depth_mm, np.array([[u, v]]), np.array([predicted]), [last_height]
        )
        return points[0], float(heights[0]), bool(measured[0])

    def estimate_tracks(
        self,
        depth_mm: np.ndarray,
        pixels: np.ndarray,
        predicted: np.ndarray,
        last_heights: list[float | None],
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The head centres and heights of a frame's tracks.

        Args:
            depth_mm: (H, W) depth image, mm.
            pixels: (M, 2) head pixels [u, v].
            predicted: (M,) whether each track coasts (its depth is then not read).
            last_heights: each track's last measured height, or None.

        Returns:
            (p_R_head (M, 3), heights (M,), measured (M,)): measured where the depth read
            succeeded.
        """
        return self._estimate_tracks(depth_mm, pixels, predicted, last_heights)[:3]

    def _estimate_tracks(self, depth_mm, pixels, predicted, last_heights):
        """:meth:`estimate_tracks`, and (M,) ``shaped``: the track's depth was read and fitted an
        upright head ellipsoid, or gave nothing to fit (the head-shape rule's count)."""
        pixels = np.asarray(pixels, dtype=float).reshape(-1, 2)
        m = len(pixels)
        p_heads, heights = np.zeros((m, 3)), np.zeros(m)
        measured = np.zeros(m, bool)
        read = ~np.asarray(predicted, bool).reshape(m)
        shaped = np.zeros(m, bool)
        low, high = self._height_range
        if self._head_model == "ellipsoid" and read.any() and depth_mm.size:
            fit = fit_head_ellipsoids(
                depth_mm, self._K, self._X_RC, pixels[read], params=self._ellipsoid_params
            )
            ok = fit.measured & (fit.crown_z >= low) & (fit.crown_z <= high)
            rows = np.flatnonzero(read)[ok]
            p_heads[rows], heights[rows], measured[rows] = fit.centre_R[ok], fit.crown_z[ok], True
            shaped[np.flatnonzero(read)] = fit.fitted | ~fit.measured
        elif self._head_model == "sphere":
            for i in np.flatnonzero(read):
                p_head, height = self._sphere_track(depth_mm, *pixels[i])
                if p_head is not None and low <= height <= high:
                    p_heads[i], heights[i], measured[i] = p_head, height, True
        for i in np.flatnonzero(~measured):
            height = self._nominal_height if last_heights[i] is None else last_heights[i]
            p_heads[i], heights[i] = self._on_ray(*pixels[i], height), height
        return p_heads, heights, measured, shaped

    def _on_ray(self, u: float, v: float, height: float) -> np.ndarray:
        """The head point on the pixel's ray for a person of the given height."""
        p_head = ray_point_at_height(self._K, self._X_RC, u, v, height - self._head_radius)
        if p_head is None:
            # The ray misses the head plane (a camera that does not look down): keep the person
            # present, at the nominal range along the ray.
            range_z = max(abs(self._p_RC[2] - height), self._head_radius)
            p_head = deproject(self._K, self._X_RC, u, v, range_z)
        return p_head

    def _sphere_track(self, depth_mm: np.ndarray, u: float, v: float):
        """(p_R_head, height) of the sphere model, or (None, nan) when the depth read fails."""
        t = head_centre_range(
            depth_mm, self._K, u, v, head_radius=self._head_radius, radius_px=self._window
        )
        if t is None or not t > self._head_radius:
            return None, float("nan")
        p_head_C, radius = self._fit_centre(depth_mm, u, v, t)
        p_head = self._X_RC.multiply(p_head_C)
        return p_head, float(p_head[2]) + radius

    def _fit_centre(self, depth_mm: np.ndarray, u: float, v: float, t: float):
        """The head centre (camera frame) and radius: the centre on the ray at range t (found
        with the assumed radius), the head's radius measured from its outline around that
        centre, the sphere of that radius fitted to the head's surface. A refused measurement
        keeps the assumed radius; a refused fit keeps the centre on the ray."""
        ray_C = np.linalg.solve(self._K, np.array([u, v, 1.0]))
        on_ray = t * ray_C / np.linalg.norm(ray_C)
        measured = head_silhouette_radius(depth_mm, self._K, on_ray, head_radius=self._head_radius)
        radius = self._head_radius if measured is None else measured
        # The near surface lies t - assumed radius along the ray; the centre one radius beyond.
        range_m = t + (radius - self._head_radius)
        fitted = fit_head_centre(depth_mm, self._K, u, v, head_radius=radius, range_m=range_m)
        if fitted is None:
            return on_ray, self._head_radius
        return fitted, radius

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
        ids = tracks[:, 0].astype(np.int64)
        previous = [memory.last_heights.get(int(i)) for i in ids]
        p_heads, heights, measured, shaped = self._estimate_tracks(
            depth_mm, tracks[:, 1:3], tracks[:, 5] > 0.5, previous
        )
        needed = self._head_shape_hits
        head_shapes = (
            {
                int(i): min(memory.head_shapes.get(int(i), 0) + int(ok), needed)
                for i, ok in zip(ids, shaped, strict=True)
            }
            if needed
            else {}
        )
        last_heights = {}
        for track_id, height, ok, before in zip(ids, heights, measured, previous, strict=True):
            if ok:
                last_heights[int(track_id)] = float(height)
            elif before is not None:
                last_heights[int(track_id)] = before
        estimates[:, 0] = ids
        estimates[:, 1:3] = p_heads[:, :2]
        estimates[:, 3] = heights
        estimates[:, 4:7] = tracks[:, [5, 1, 2]]
        if needed:  # the head-shape rule: only tracks whose heads looked like heads
            estimates = estimates[[head_shapes[int(i)] >= needed for i in ids]]
        slot_ids = assign_slots(memory.slot_ids, estimates[:, 0].astype(np.int64))
        operator_states = np.zeros((self._n, STATE_SIZE))
        row_of = {int(i): r for r, i in enumerate(estimates[:, 0])}
        for slot, track_id in enumerate(slot_ids):
            if track_id != EMPTY_SLOT:
                _, x, y, height = estimates[row_of[int(track_id)], :4]
                operator_states[slot] = [x, y, height, 1.0]
        new_memory = EstimatorMemory(
            slot_ids=slot_ids, last_heights=last_heights, head_shapes=head_shapes
        )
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
            EstimatorMemory(
                slot_ids=memory.slot_ids.copy(),
                last_heights=dict(memory.last_heights),
                head_shapes=dict(memory.head_shapes),
            )
        )

    def _CalcOperatorStates(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._cache.Eval(context).operator_states)

    def _CalcEstimates(self, context: Context, output: AbstractValue) -> None:
        output.set_value(self._cache.Eval(context).estimates.copy())
