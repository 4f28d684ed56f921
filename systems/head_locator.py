"""World-frame head positions from the detections of several cameras of one instant.

Each camera's detections (pixels) are placed with the position estimator's geometry: all heads
of one camera are fitted at once as upright ellipsoids on that camera's depth
(:func:`barrierless.systems.head_ellipsoid.fit_head_ellipsoids`, with its K and X_WC); a read
whose crown falls outside the estimator's height range, or a head without depth, is placed on its
pixel's ray at the nominal height (:func:`barrierless.systems.head_geometry.ray_point_at_height`)
and marked not measured (the world tracker then keeps the track's own last height).

With several cameras seeing one head, :func:`locate_heads_of_cameras` can fit it on every
camera (``every_camera``, this module's default) or on the camera that sees it most nearly
overhead only (``best_camera``, :data:`LOCATOR_FITS`, the scenario's default): the work then
grows with the people, not with the people times the cameras that see them
(`benchmarks/bench_cameras.py`).
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import Context, ValueProducer
from pydrake.systems.sensors import ImageDepth16U

from barrierless.scenario import LOCATOR_FITS
from barrierless.systems.head_ellipsoid import (
    EllipsoidFitParams,
    HeadEllipsoids,
    fit_head_ellipsoids,
    fit_head_ellipsoids_of_cameras,
)
from barrierless.systems.head_geometry import ray_point_at_height
from barrierless.systems.head_suppression import detection_points
from barrierless.systems.leaf_system import WitnessFreeLeafSystem
from barrierless.systems.pinhole import check_intrinsics
from barrierless.systems.position_estimator import DEFAULT_HEIGHT_RANGE, NOMINAL_HEIGHT
from barrierless.systems.world_tracker import HEAD_COLUMNS

# The fused chain's ellipsoid fit: from the detector's pixel only (``extra_starts=0``). Its
# head-shape rule counts the fits accepted from that pixel, and the further starts, which turn
# some refused fits into accepted ones, gave 11 ghost pairs and 57 errors against 50 on fresh
# covered-cell seeds 640-645 (README, "More starts, judged on fresh seeds").
FUSED_FIT_PARAMS = EllipsoidFitParams(extra_starts=0)


def locate_heads(
    depth_mm: np.ndarray,
    K: np.ndarray,
    X_WC: RigidTransform,
    detections: np.ndarray,
    *,
    camera: int,
    head_radius: float,
    params: EllipsoidFitParams | None = None,
    height_range: tuple[float, float] = DEFAULT_HEIGHT_RANGE,
    nominal_height: float = NOMINAL_HEIGHT,
    fit: HeadEllipsoids | None = None,
) -> np.ndarray:
    """One camera's detections as world heads.

    Args:
        depth_mm: (H, W) uint16 depth, mm.
        K: (3, 3) intrinsics.
        X_WC: the depth frame's pose in the world.
        detections: (K, 3) [u, v, score].
        camera: this camera's index (the ``camera`` column).
        head_radius: m, the head sphere radius (a crown height -> the centre for the ray).
        params: the ellipsoid fit's settings (default :data:`FUSED_FIT_PARAMS`).
        height_range: crown heights a depth read may give, m.
        nominal_height: crown height of a head whose depth cannot be read, m.
        fit: the detections' ellipsoid fit when already done (:func:`locate_heads_of_cameras`).

    Returns:
        (K, 9) rows of :data:`barrierless.systems.world_tracker.HEAD_COLUMNS`; ``head_shaped``
        where the crown was read and the ellipsoid fit accepted.
    """
    detections = np.asarray(detections, dtype=float).reshape(-1, 3)
    heads = np.zeros((len(detections), len(HEAD_COLUMNS)))
    if not len(detections):
        return heads
    heads[:, 4] = camera
    heads[:, 5:8] = detections
    measured = np.zeros(len(detections), bool)
    if fit is None and depth_mm.size:
        fit = fit_head_ellipsoids(
            depth_mm, K, X_WC, detections[:, :2], params=params or FUSED_FIT_PARAMS
        )
    if fit is not None:
        low, high = height_range
        measured = fit.measured & (fit.crown_z >= low) & (fit.crown_z <= high)
        heads[measured, 0:2] = fit.centre_R[measured, :2]
        heads[measured, 2] = fit.crown_z[measured]
    for i in np.flatnonzero(~measured):
        u, v = detections[i, :2]
        p = ray_point_at_height(K, X_WC, u, v, nominal_height - head_radius)
        heads[i, 0:2] = p[:2] if p is not None else X_WC.translation()[:2]
        heads[i, 2] = nominal_height
    heads[:, 3] = measured
    if fit is not None:
        heads[:, 8] = measured & fit.fitted
    return heads


# How locate_heads_of_cameras fits the heads of several cameras (LOCATOR_FITS, the scenario's
# perception_config.locator_fit): "every_camera" fits every detection on its own camera's
# depth; "best_camera" first groups the detections of different cameras that see one head
# (their detection points within merge_radius, as the world tracker fuses them) and fits each
# head on one camera only, the one whose pixel lies nearest its principal point (the most
# nearly overhead view: most of the head's top in sight, the farthest from the image border).


def best_views(
    frames: list[np.ndarray],
    cameras: list[tuple[np.ndarray, RigidTransform]],
    detections: list[np.ndarray],
    *,
    merge_radius: float,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Which detection of each head to fit (the ``best_camera`` rule of :data:`LOCATOR_FITS`).

    Detections, by decreasing score, join the nearest group within ``merge_radius``
    (horizontal distance of their detection points, :func:`detection_points`, to the group's
    mean) that holds no detection of their camera yet; one without depth at its pixel is a
    group of its own.

    Args:
        frames: per camera, its (H, W) uint16 depth, mm.
        cameras: per camera, (K, X_WC).
        detections: per camera, its (K_c, >= 3) [u, v, score, ...] rows.
        merge_radius: m, > 0.

    Returns:
        (per camera, a (K_c,) bool mask of the detections to fit; per camera, a (K_c,) int array
        of each detection's group).
    """
    if not merge_radius > 0:
        raise ValueError(f"merge_radius={merge_radius!r} must be > 0")
    entries = []  # (score, camera, row, xy or None, off-centre px)
    for c, (K, X_WC) in enumerate(cameras):
        if not len(detections[c]):
            continue
        rows = np.asarray(detections[c], dtype=float).reshape(len(detections[c]), -1)
        points = detection_points(rows, frames[c], K, X_WC)
        off_centre = np.hypot(rows[:, 0] - K[0, 2], rows[:, 1] - K[1, 2])
        for i in range(len(rows)):
            xy = points[i, :2] if np.isfinite(points[i]).all() else None
            entries.append((float(rows[i, 2]), c, i, xy, float(off_centre[i])))
    entries.sort(key=lambda e: -e[0])  # stable: ties keep camera order
    groups: list[list[tuple]] = []
    for entry in entries:
        best, best_distance = None, merge_radius
        if entry[3] is not None:
            for g, members in enumerate(groups):
                if members[0][3] is None or any(m[1] == entry[1] for m in members):
                    continue
                centre = np.mean([m[3] for m in members], axis=0)
                distance = float(np.linalg.norm(centre - entry[3]))
                if distance <= best_distance:
                    best, best_distance = g, distance
        if best is None:
            groups.append([entry])
        else:
            groups[best].append(entry)
    chosen = [np.zeros(len(d), bool) for d in detections]
    group_of = [np.full(len(d), -1, int) for d in detections]
    for g, members in enumerate(groups):
        pick = min(members, key=lambda m: m[4])
        chosen[pick[1]][pick[2]] = True
        for m in members:
            group_of[m[1]][m[2]] = g
    return chosen, group_of


def locate_heads_of_cameras(
    frames: list[np.ndarray],
    cameras: list[tuple[np.ndarray, RigidTransform]],
    detections: list[np.ndarray],
    *,
    head_radius: float,
    params: EllipsoidFitParams | None = None,
    fit: str = "every_camera",
    merge_radius: float = 0.2,
) -> np.ndarray:
    """:func:`locate_heads` of every camera of one instant, the ellipsoids fitted in one batch
    (:func:`fit_head_ellipsoids_of_cameras`).

    With ``fit="best_camera"`` (:data:`LOCATOR_FITS`) each head is fitted on one camera only
    (:func:`best_views`); the other cameras' rows of that head carry its result (position,
    crown, measured, head_shaped), so the world tracker fuses them to exactly it while still
    knowing every camera that saw the head. A head whose chosen fit gives no measured crown, or
    no head shape, is fitted on its other cameras too (a second batch), as with
    ``every_camera``.

    Args:
        frames: per camera, its (H, W) uint16 depth, mm.
        cameras: per camera, (K, X_WC).
        detections: per camera, its (K_c, 3) [u, v, score].
        head_radius: m.
        params: the ellipsoid fit's settings (default :data:`FUSED_FIT_PARAMS`).
        fit: one of :data:`LOCATOR_FITS`.
        merge_radius: m, the grouping distance of ``best_camera`` (the world tracker's).

    Returns:
        (M, 9) :data:`HEAD_COLUMNS` of all cameras, camera by camera.
    """
    if fit not in LOCATOR_FITS:
        raise ValueError(f"fit={fit!r} must be one of {LOCATOR_FITS}")
    params = params or FUSED_FIT_PARAMS
    detections = [np.asarray(d, dtype=float).reshape(-1, 3) for d in detections]
    if fit == "every_camera" or sum(1 for d in detections if len(d)) <= 1:
        # One camera with detections: every head is its own best view.
        return _locate(frames, cameras, detections, head_radius, params)
    chosen, group_of = best_views(frames, cameras, detections, merge_radius=merge_radius)
    heads = _locate(frames, cameras, detections, head_radius, params, only=chosen)
    # heads are camera by camera, each camera's detections in order: flatten the masks alike.
    flat_group = np.concatenate([group_of[c] for c in range(len(cameras))] or [np.zeros(0, int)])
    flat_chosen = np.concatenate([chosen[c] for c in range(len(cameras))] or [np.zeros(0, bool)])
    failed = {int(g) for g in flat_group[flat_chosen & (heads[:, 8] < 0.5)]}
    if failed:
        # The chosen view gave no crown, or one that fits no head (the world tracker's
        # head-shape rule needs every view's say then): fit the head's other views as
        # every_camera would.
        retry = [np.isin(group_of[c], list(failed)) & ~chosen[c] for c in range(len(cameras))]
        again = _locate(frames, cameras, detections, head_radius, params, only=retry)
        flat_retry = np.concatenate(retry)
        heads[flat_retry] = again[flat_retry]
    for g in set(flat_group.tolist()) - failed:
        members = np.flatnonzero(flat_group == g)
        source = members[flat_chosen[members]][0]
        heads[members, 0:4] = heads[source, 0:4]
        heads[members, 8] = heads[source, 8]
    return heads


def _locate(frames, cameras, detections, head_radius, params, only=None) -> np.ndarray:
    """Every camera's rows; with ``only`` (per camera, a bool mask) only those detections are
    fitted, the others placed on their rays at the nominal height (unmeasured)."""
    masks = only or [np.ones(len(d), bool) for d in detections]
    used = [c for c in range(len(cameras)) if masks[c].any() and frames[c].size]
    fits = fit_head_ellipsoids_of_cameras(
        [(frames[c], *cameras[c], detections[c][masks[c], :2]) for c in used], params=params
    )
    fit_of = dict(zip(used, fits, strict=True))
    rows = []
    for c in range(len(cameras)):
        if not len(detections[c]):
            continue
        part = fit_of.get(c)
        if part is not None and not masks[c].all():
            part = _expand(part, masks[c])
        rows.append(
            locate_heads(
                frames[c],
                *cameras[c],
                detections[c],
                camera=c,
                head_radius=head_radius,
                params=params,
                fit=part if part is not None else _expand(None, masks[c]),
            )
        )
    return np.vstack(rows) if rows else np.zeros((0, len(HEAD_COLUMNS)))


def _expand(fit: HeadEllipsoids | None, mask: np.ndarray) -> HeadEllipsoids:
    """A fit of the masked detections spread to all of them, the others not measured."""
    n = len(mask)
    out = HeadEllipsoids(
        centre_R=np.zeros((n, 3)),
        crown_z=np.zeros(n),
        semi_axes=np.zeros((n, 3)),
        fitted=np.zeros(n, bool),
        measured=np.zeros(n, bool),
    )
    if fit is not None:
        for name in ("centre_R", "crown_z", "semi_axes", "fitted", "measured"):
            getattr(out, name)[mask] = getattr(fit, name)
    return out


class HeadLocator(WitnessFreeLeafSystem):
    """Every camera's detections of one instant as world-frame heads (see the module).

    .. pydrake_system::
        name: HeadLocator
        input_ports:
        - detections_0
        - depth_image_16u_0
        - ...
        output_ports:
        - heads

    ``detections_<k>``: (K, 3) [u, v, score] of camera k. ``depth_image_16u_<k>``: its
    ImageDepth16U. ``heads``: (M, 9) :data:`HEAD_COLUMNS` of all cameras, camera by camera.
    """

    def __init__(
        self,
        *,
        cameras: list[tuple[np.ndarray, RigidTransform]],
        head_radius: float,
        ellipsoid_params: EllipsoidFitParams | None = None,
        fit: str = "every_camera",
        merge_radius: float = 0.2,
    ):
        """Builds the locator.

        Args:
            cameras: per camera, (K, X_WC).
            head_radius: m.
            ellipsoid_params: the ellipsoid fit's settings (default :data:`FUSED_FIT_PARAMS`).
            fit: one of :data:`LOCATOR_FITS` (how the heads of several cameras are fitted).
            merge_radius: m, ``best_camera``'s grouping distance (the world tracker's).

        Raises:
            ValueError: no camera, a bad K, head radius, fit or merge radius.
        """
        super().__init__()
        if not cameras:
            raise ValueError(f"cameras={cameras!r} must name at least one camera")
        if not head_radius > 0:
            raise ValueError(f"head_radius={head_radius!r} must be > 0")
        self._cameras = [(check_intrinsics(K), RigidTransform(X_WC)) for K, X_WC in cameras]
        if fit not in LOCATOR_FITS:
            raise ValueError(f"fit={fit!r} must be one of {LOCATOR_FITS}")
        if not merge_radius > 0:
            raise ValueError(f"merge_radius={merge_radius!r} must be > 0")
        self._head_radius = float(head_radius)
        self._params = ellipsoid_params or FUSED_FIT_PARAMS
        self._fit, self._merge_radius = fit, float(merge_radius)
        self._detection_ports, self._depth_ports = [], []
        tickets = set()
        for k in range(len(cameras)):
            detections = self.DeclareAbstractInputPort(
                f"detections_{k}", AbstractValue.Make(np.zeros((0, 3)))
            )
            depth = self.DeclareAbstractInputPort(
                f"depth_image_16u_{k}", AbstractValue.Make(ImageDepth16U())
            )
            self._detection_ports.append(detections)
            self._depth_ports.append(depth)
            tickets |= {
                self.input_port_ticket(detections.get_index()),
                self.input_port_ticket(depth.get_index()),
            }
        self._cache = self.DeclareCacheEntry(
            description="heads",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(np.zeros((0, len(HEAD_COLUMNS)))),
                calc=self._CalcHeadsCache,
            ),
            prerequisites_of_calc=tickets,
        )
        self.DeclareAbstractOutputPort(
            "heads",
            lambda: AbstractValue.Make(np.zeros((0, len(HEAD_COLUMNS)))),
            self._CalcHeads,
            prerequisites_of_calc={self._cache.ticket()},
        )

    def _CalcHeadsCache(self, context: Context, value: AbstractValue) -> None:
        detections = [port.Eval(context) for port in self._detection_ports]
        frames = [
            np.asarray(self._depth_ports[k].Eval(context).data)[:, :, 0]
            if len(detections[k])
            else np.zeros((0, 0), np.uint16)
            for k in range(len(self._cameras))
        ]
        value.set_value(
            locate_heads_of_cameras(
                frames,
                self._cameras,
                detections,
                head_radius=self._head_radius,
                params=self._params,
                fit=self._fit,
                merge_radius=self._merge_radius,
            )
        )

    def _CalcHeads(self, context: Context, output: AbstractValue) -> None:
        output.set_value(self._cache.Eval(context).copy())
