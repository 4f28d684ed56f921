"""World-frame head positions from the detections of several cameras of one instant.

Each camera's detections (pixels) are placed with the position estimator's geometry: all heads
of one camera are fitted at once as upright ellipsoids on that camera's depth
(:func:`barrierless.systems.head_ellipsoid.fit_head_ellipsoids`, with its K and X_WC); a read
whose crown falls outside the estimator's height range, or a head without depth, is placed on its
pixel's ray at the nominal height (:func:`barrierless.systems.head_geometry.ray_point_at_height`)
and marked not measured (the world tracker then keeps the track's own last height).
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import Context, LeafSystem, ValueProducer
from pydrake.systems.sensors import ImageDepth16U

from barrierless.systems.head_ellipsoid import (
    EllipsoidFitParams,
    HeadEllipsoids,
    fit_head_ellipsoids,
    fit_head_ellipsoids_of_cameras,
)
from barrierless.systems.head_geometry import ray_point_at_height
from barrierless.systems.pinhole import check_intrinsics
from barrierless.systems.position_estimator import DEFAULT_HEIGHT_RANGE, NOMINAL_HEIGHT
from barrierless.systems.world_tracker import HEAD_COLUMNS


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
        params: the ellipsoid fit's settings.
        height_range: crown heights a depth read may give, m.
        nominal_height: crown height of a head whose depth cannot be read, m.
        fit: the detections' ellipsoid fit when already done (:func:`locate_heads_of_cameras`).

    Returns:
        (K, 8) rows of :data:`barrierless.systems.world_tracker.HEAD_COLUMNS`.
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
            depth_mm, K, X_WC, detections[:, :2], params=params or EllipsoidFitParams()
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
    return heads


def locate_heads_of_cameras(
    frames: list[np.ndarray],
    cameras: list[tuple[np.ndarray, RigidTransform]],
    detections: list[np.ndarray],
    *,
    head_radius: float,
    params: EllipsoidFitParams | None = None,
) -> np.ndarray:
    """:func:`locate_heads` of every camera of one instant, the ellipsoids fitted in one batch
    (:func:`fit_head_ellipsoids_of_cameras`).

    Args:
        frames: per camera, its (H, W) uint16 depth, mm.
        cameras: per camera, (K, X_WC).
        detections: per camera, its (K_c, 3) [u, v, score].
        head_radius: m.
        params: the ellipsoid fit's settings.

    Returns:
        (M, 8) :data:`HEAD_COLUMNS` of all cameras, camera by camera.
    """
    params = params or EllipsoidFitParams()
    used = [c for c in range(len(cameras)) if len(detections[c]) and frames[c].size]
    fits = fit_head_ellipsoids_of_cameras(
        [(frames[c], *cameras[c], np.asarray(detections[c])[:, :2]) for c in used], params=params
    )
    fit_of = dict(zip(used, fits, strict=True))
    rows = [
        locate_heads(
            frames[c],
            *cameras[c],
            detections[c],
            camera=c,
            head_radius=head_radius,
            params=params,
            fit=fit_of.get(c),
        )
        for c in range(len(cameras))
        if len(detections[c])
    ]
    return np.vstack(rows) if rows else np.zeros((0, len(HEAD_COLUMNS)))


class HeadLocator(LeafSystem):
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
    ImageDepth16U. ``heads``: (M, 8) :data:`HEAD_COLUMNS` of all cameras, camera by camera.
    """

    def __init__(
        self,
        *,
        cameras: list[tuple[np.ndarray, RigidTransform]],
        head_radius: float,
        ellipsoid_params: EllipsoidFitParams | None = None,
    ):
        """Builds the locator.

        Args:
            cameras: per camera, (K, X_WC).
            head_radius: m.
            ellipsoid_params: the ellipsoid fit's settings.

        Raises:
            ValueError: no camera, a bad K or head radius.
        """
        super().__init__()
        if not cameras:
            raise ValueError(f"cameras={cameras!r} must name at least one camera")
        if not head_radius > 0:
            raise ValueError(f"head_radius={head_radius!r} must be > 0")
        self._cameras = [(check_intrinsics(K), RigidTransform(X_WC)) for K, X_WC in cameras]
        self._head_radius = float(head_radius)
        self._params = ellipsoid_params or EllipsoidFitParams()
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
            )
        )

    def _CalcHeads(self, context: Context, output: AbstractValue) -> None:
        output.set_value(self._cache.Eval(context).copy())
