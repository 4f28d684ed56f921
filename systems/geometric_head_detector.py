"""A non-learned head detector on the height map: the baseline beside the CNN.

:func:`detect_heads_geometric` finds heads in one overhead depth frame by geometry alone, with
nothing learned from any scene generator:

1. **Height map**: the frame is averaged over ``block_px`` x ``block_px`` blocks counting valid
   pixels only (as the CNN's input), and every block's mean depth becomes a point in the frame
   of the camera pose X_WC (z up, floor at z = 0): its height above the floor.
2. **Peaks**: blocks that are the highest within ``peak_radius_m`` (at the range of a head of
   ``nominal_height``), between ``height_range`` (1.3-2.3 m: the table, the floor and the arm in
   the cell's poses lie below; a person crouching lower is not seen), are candidates.
3. **Head-and-shoulders profile**, on the blocks around the peak by their horizontal distance
   from it (in the world, so an oblique view does not distort it):
   - *a head-sized cap*: of the blocks within ``cap_radius_m``, at least ``cap_fraction`` lie
     within ``cap_drop_m`` below the peak (a head's top is a dome 0.15-0.2 m across; a link
     end, a finger or a pole falls away sooner), and the cap curves down by at least
     ``min_curvature`` in its flattest direction (a quadric fitted to it: a head's top curves
     by 8-20 1/m; a box top or a table is flat);
   - *a drop to the shoulders*: the ring ``clear_radius_m`` (just outside a head's outline) is
     cut into ``sectors``; at least ``clear_fraction`` of the sectors with depth (and at least
     ``min_valid_fraction`` of all) lie mostly ``clear_drop_m`` or more below the peak: the head
     stands clear of its surroundings. A ridge (a horizontal arm link, a table edge) blocks two
     sectors at least 120 degrees apart and is refused; a raised arm beside a head blocks one.
4. **Non-maximum suppression**: of candidates closer than ``peak_radius_m`` only the highest is
   kept.

A detection is ``[u, v, score]`` like the CNN's (:class:`barrierless.systems.head_detector.
HeadDetector`): (u, v) the projection of the head centre, taken ``head_half_height`` below the
peak straight under it (the crown lies above the centre), refined to the height-weighted
centroid of the cap; the score is the smaller of the two ring fractions mapped to [0, 1] from
their thresholds (a detection that just passes both scores 0.5).

What it cannot know: anything head-shaped that stands clear (a raised fist or forearm at head
height, a ball on a pole) is a head to it, and a head with something higher within
``peak_radius_m`` (a hand or a box held above it, a taller neighbour's raised arm) is not.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.sensors import ImageDepth16U
from scipy.ndimage import maximum_filter

from barrierless.systems.leaf_system import WitnessFreeLeafSystem
from barrierless.systems.pinhole import check_intrinsics, project_points


@dataclasses.dataclass(frozen=True)
class GeometricDetectorParams:
    """Settings of :func:`detect_heads_geometric` (SI units; see the module docstring).

    Attributes:
        block_px: block size of the valid-pixel average, px.
        height_range: (low, high) heights of a head's top above the floor, m.
        peak_radius_m: a peak is the highest block within this distance, m.
        cap_radius_m: radius of the cap ring, m.
        cap_drop_m: how far below the peak a cap sample may lie, m.
        cap_fraction: least share of the cap ring's valid samples on the cap.
        clear_radius_m: radius of the clearance ring, m.
        clear_drop_m: how far below the peak a clearance sample must lie, m.
        clear_fraction: least share of the clearance ring's valid samples that drop.
        min_valid_fraction: least share of the clearance ring's sectors with depth.
        sectors: sectors of the clearance ring.
        min_curvature: least downward curvature of the cap in its flattest direction, 1/m.
        head_half_height: the head centre lies this far below the peak, m.
        nominal_height: the height whose range sizes the peak filter, m.
    """

    block_px: int = 4
    height_range: tuple[float, float] = (1.3, 2.3)
    peak_radius_m: float = 0.12
    cap_radius_m: float = 0.05
    cap_drop_m: float = 0.05
    cap_fraction: float = 0.7
    clear_radius_m: tuple[float, float] = (0.14, 0.20)
    clear_drop_m: float = 0.10
    clear_fraction: float = 0.75
    min_valid_fraction: float = 0.5
    sectors: int = 12
    min_curvature: float = 4.0
    head_half_height: float = 0.115
    nominal_height: float = 1.7

    def __post_init__(self):
        if not (isinstance(self.block_px, int) and self.block_px >= 1):
            raise ValueError(f"block_px={self.block_px!r} must be an int >= 1")
        low, high = self.height_range
        if not 0 < low < high:
            raise ValueError(f"height_range={self.height_range!r} must satisfy 0 < low < high")
        for name in (
            "peak_radius_m",
            "cap_radius_m",
            "cap_drop_m",
            "clear_drop_m",
            "head_half_height",
            "nominal_height",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}={value!r} must be > 0")
        for name in ("cap_fraction", "clear_fraction", "min_valid_fraction"):
            value = getattr(self, name)
            if not 0 < value <= 1:
                raise ValueError(f"{name}={value!r} must be in (0, 1]")
        inner, outer = self.clear_radius_m
        if not self.cap_radius_m < inner < outer:
            raise ValueError(
                f"clear_radius_m={self.clear_radius_m!r} must satisfy cap_radius_m="
                f"{self.cap_radius_m!r} < inner < outer"
            )
        if not (isinstance(self.sectors, int) and self.sectors >= 6):
            raise ValueError(f"sectors={self.sectors!r} must be an int >= 6")


def height_map(
    depth_mm: np.ndarray, K: np.ndarray, X_WC: RigidTransform, block_px: int
) -> tuple[np.ndarray, np.ndarray]:
    """The block-averaged surface points of a depth frame in the frame of X_WC.

    Args:
        depth_mm: (H, W) uint16 depth, millimetres, 0 = no depth; H and W multiples of
            block_px.
        K: (3, 3) intrinsics.
        X_WC: the camera's pose (z up, floor at z = 0).
        block_px: block size, px.

    Returns:
        (points (h, w, 3) in W, valid (h, w)): a block is valid when any of its pixels is.
    """
    height, width = depth_mm.shape
    b = int(block_px)
    # Block means by area resampling (OpenCV: a tenth of numpy's strided sums), of the depth
    # and of the valid mask; their ratio is the mean over the valid pixels.
    size = (width // b, height // b)
    total = cv2.resize(depth_mm.astype(np.float32), size, interpolation=cv2.INTER_AREA)
    share = cv2.resize((depth_mm > 0).astype(np.float32), size, interpolation=cv2.INTER_AREA)
    valid = share > 0
    z = np.where(valid, total / np.maximum(share, 1e-6), 0.0).astype(np.float64) * 0.001
    # The block's centre pixel (the mean of its pixel centres).
    u = np.arange(width // b) * b + 0.5 * (b - 1)
    v = np.arange(height // b) * b + 0.5 * (b - 1)
    rays_C = np.stack(
        np.broadcast_arrays(
            ((u - K[0, 2]) / K[0, 0])[None, :], ((v - K[1, 2]) / K[1, 1])[:, None], 1.0
        ),
        axis=-1,
    )
    points = (z[..., None] * rays_C) @ X_WC.rotation().matrix().T + X_WC.translation()
    return points, valid


def _profiles(points, valid, rows, cols, peaks, half_px, params):
    """Per candidate: (cap share, cap count, dropping share of the non-empty clearance sectors,
    non-empty sector share, whether two blocked sectors lie at least 120 degrees apart)."""
    p = params
    h, w = valid.shape
    offsets = np.arange(-half_px, half_px + 1)
    r = np.clip(rows[:, None, None] + offsets[None, :, None], 0, h - 1)
    c = np.clip(cols[:, None, None] + offsets[None, None, :], 0, w - 1)
    near = points[r, c]  # (n, k, k, 3)
    ok = valid[r, c]
    d_xy = near[..., :2] - peaks[:, None, None, :2]
    distance = np.hypot(d_xy[..., 0], d_xy[..., 1])
    drop = peaks[:, None, None, 2] - near[..., 2]
    n = len(rows)
    in_cap = ok & (distance <= p.cap_radius_m)
    cap_count = in_cap.reshape(n, -1).sum(axis=1)
    cap_share = (in_cap & (drop <= p.cap_drop_m)).reshape(n, -1).sum(axis=1) / np.maximum(
        cap_count, 1
    )
    # The cap's curvature: z = a + b x + c y + d x^2 + e x y + f y^2 by least squares over the
    # cap's blocks within cap_drop_m of the peak (a lower block within cap_radius_m is not the
    # head's top but what shows past its edge in an oblique view: a shoulder, the floor), the
    # Hessian's eigenvalue nearer zero (the flattest direction) must curve down.
    on_top = (in_cap & (drop <= p.cap_drop_m)).reshape(n, -1)
    x, y = d_xy[..., 0].reshape(n, -1), d_xy[..., 1].reshape(n, -1)
    design = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=-1)
    design = design * on_top[..., None]
    normal = design.transpose(0, 2, 1) @ design + 1e-9 * np.eye(6)
    heights = (near[..., 2].reshape(n, -1) * on_top)[..., None]
    coefficients = np.linalg.solve(normal, design.transpose(0, 2, 1) @ heights)[..., 0]
    hxx, hxy, hyy = 2 * coefficients[:, 3], coefficients[:, 4], 2 * coefficients[:, 5]
    flattest = 0.5 * (hxx + hyy) + np.sqrt(0.25 * (hxx - hyy) ** 2 + hxy**2)
    curvature = -flattest
    in_ring = ok & (distance >= p.clear_radius_m[0]) & (distance <= p.clear_radius_m[1])
    sectors = p.sectors
    sector = (
        np.floor((np.arctan2(d_xy[..., 1], d_xy[..., 0]) + np.pi) / (2 * np.pi) * sectors).astype(
            int
        )
        % sectors
    )
    one_hot = (sector[..., None] == np.arange(sectors)) & in_ring[..., None]
    samples = one_hot.reshape(n, -1, sectors).sum(axis=1)
    dropped = (one_hot & (drop >= p.clear_drop_m)[..., None]).reshape(n, -1, sectors).sum(axis=1)
    filled = samples > 0
    # A sector is clear when most of its samples drop.
    clear = filled & (dropped >= 0.5 * samples)
    blocked = filled & ~clear
    filled_share = filled.mean(axis=1)
    clear_share = clear.sum(axis=1) / np.maximum(filled.sum(axis=1), 1)
    # A ridge (an arm link, a table edge) blocks the ring on two sides; a raised arm by a head
    # blocks one.
    k = np.arange(sectors)
    apart = np.abs(k[:, None] - k[None, :])
    apart = np.minimum(apart, sectors - apart) >= sectors / 3
    ridge = (
        np.einsum("ni,nj,ij->n", blocked.astype(int), blocked.astype(int), apart.astype(int)) > 0
    )
    return cap_share, cap_count, clear_share, filled_share, ridge, curvature


def detect_heads_geometric(
    depth_mm: np.ndarray,
    K: np.ndarray,
    X_WC: RigidTransform,
    params: GeometricDetectorParams | None = None,
) -> np.ndarray:
    """The heads of one overhead depth frame, by geometry (see the module docstring).

    Args:
        depth_mm: (H, W) uint16 depth, millimetres, 0 = no depth (H and W multiples of
            params.block_px).
        K: (3, 3) intrinsics.
        X_WC: the camera's pose in a frame with z up and the floor at z = 0.
        params: settings (default GeometricDetectorParams()).

    Returns:
        (M, 3) float64 ``[u, v, score]``: the head centre's pixel and a score in [0, 1], by
        decreasing score (the CNN detector's layout).

    Raises:
        ValueError: a bad image or intrinsics.
    """
    p = params or GeometricDetectorParams()
    K = check_intrinsics(K)
    depth_mm = np.asarray(depth_mm)
    if depth_mm.ndim != 2 or depth_mm.dtype != np.uint16:
        raise ValueError(
            f"depth_mm must be (H, W) uint16 millimetres; got {depth_mm.dtype} {depth_mm.shape!r}"
        )
    height, width = depth_mm.shape
    if height % p.block_px or width % p.block_px or depth_mm.size == 0:
        raise ValueError(
            f"depth_mm.shape={depth_mm.shape!r}: H and W must be positive multiples of "
            f"block_px={p.block_px!r}"
        )
    points, valid = height_map(depth_mm, K, X_WC, p.block_px)
    z = np.where(valid, points[..., 2], -np.inf)
    low, high = p.height_range
    # The peak filter's size at the range of a head of the nominal height (the camera looks
    # down; a candidate's own range sets its profile tests below).
    range_head = max(float(X_WC.translation()[2]) - p.nominal_height, 0.3)
    size = 2 * int(math.ceil(K[0, 0] * p.peak_radius_m / range_head / p.block_px)) + 1
    is_peak = (z == maximum_filter(z, size=size, mode="nearest")) & (z >= low) & (z <= high)
    rows, cols = np.nonzero(is_peak)
    if rows.size == 0:
        return np.zeros((0, 3))
    peaks = points[rows, cols]
    ranges = np.linalg.norm(peaks - X_WC.translation(), axis=1)
    blocks_per_m = K[0, 0] / ranges / p.block_px

    # Blocks around each peak out to the clearance ring's outer radius at the peak's range
    # (half as far again: points below the crown lie farther out in the image).
    half_px = int(math.ceil(1.5 * blocks_per_m.max() * p.clear_radius_m[1]))
    cap_share, cap_count, clear_share, filled_share, ridge, curvature = _profiles(
        points, valid, rows, cols, peaks, half_px, p
    )
    passed = (
        (cap_count >= 3)
        & (cap_share >= p.cap_fraction)
        & (filled_share >= p.min_valid_fraction)
        & (clear_share >= p.clear_fraction)
        & ~ridge
        & (curvature >= p.min_curvature)
    )
    if not passed.any():
        return np.zeros((0, 3))
    # 0.5 at the thresholds, 1 when every sample agrees.
    score = 0.5 + 0.5 * np.minimum(
        (cap_share - p.cap_fraction) / max(1.0 - p.cap_fraction, 1e-9),
        (clear_share - p.clear_fraction) / max(1.0 - p.clear_fraction, 1e-9),
    )
    keep = np.flatnonzero(passed)
    keep = keep[np.lexsort((-score[keep], -peaks[keep, 2]))]
    chosen = []
    for i in keep:
        if all(np.linalg.norm(peaks[i, :2] - peaks[j, :2]) >= p.peak_radius_m for j in chosen):
            chosen.append(i)
    centres = []
    for i in chosen:
        # The cap's height-weighted centroid: the crown, to better than a block.
        radius = int(math.ceil(blocks_per_m[i] * p.cap_radius_m))
        r0, r1 = max(rows[i] - radius, 0), min(rows[i] + radius + 1, valid.shape[0])
        c0, c1 = max(cols[i] - radius, 0), min(cols[i] + radius + 1, valid.shape[1])
        patch = points[r0:r1, c0:c1].reshape(-1, 3)
        weight = valid[r0:r1, c0:c1].ravel() * np.clip(
            p.cap_drop_m - (peaks[i, 2] - patch[:, 2]), 0.0, None
        )
        crown = peaks[i] if weight.sum() <= 0 else weight @ patch / weight.sum()
        centres.append([crown[0], crown[1], peaks[i, 2] - p.head_half_height])
    pixels = project_points(K, X_WC, np.asarray(centres))
    detections = np.column_stack([pixels, score[chosen]])
    return detections[np.argsort(-detections[:, 2], kind="stable")]


class GeometricHeadDetector(WitnessFreeLeafSystem):
    """Detects operator heads in the overhead depth image by geometry
    (:func:`detect_heads_geometric`); the same ports and output layout as
    :class:`barrierless.systems.head_detector.HeadDetector`.

    .. pydrake_system::
        name: GeometricHeadDetector
        input_ports:
        - depth_image_16u
        output_ports:
        - detections

    ``depth_image_16u``: a Drake ImageDepth16U (millimetres, 0 = no depth). ``detections``: a
    (K, 3) float64 numpy array ``[u, v, score]`` of head centres in image pixels, by
    decreasing score. The output depends on the image alone, so it is computed once per new
    image and cached.

    Args:
        K: (3, 3) depth camera intrinsics.
        X_WC: the depth camera's pose (z up, floor at z = 0).
        score_threshold: detections scoring below this are dropped, in [0, 1].
        params: the detector's settings (default GeometricDetectorParams()).
    """

    def __init__(
        self,
        *,
        K: np.ndarray,
        X_WC: RigidTransform,
        score_threshold: float = 0.5,
        params: GeometricDetectorParams | None = None,
    ):
        super().__init__()
        self._K = check_intrinsics(K)
        self._X_WC = RigidTransform(X_WC)
        if not 0.0 <= score_threshold <= 1.0:
            raise ValueError(f"score_threshold={score_threshold!r} must be in [0, 1]")
        self._score_threshold = float(score_threshold)
        self._params = params or GeometricDetectorParams()
        self._image_port = self.DeclareAbstractInputPort(
            "depth_image_16u", AbstractValue.Make(ImageDepth16U())
        )
        self.DeclareAbstractOutputPort(
            "detections",
            lambda: AbstractValue.Make(np.zeros((0, 3))),
            self._CalcDetections,
            prerequisites_of_calc={self.input_port_ticket(self._image_port.get_index())},
        )

    def detect(self, depth_mm: np.ndarray) -> np.ndarray:
        """The detections of one frame at or above the score threshold."""
        detections = detect_heads_geometric(depth_mm, self._K, self._X_WC, self._params)
        return detections[detections[:, 2] >= self._score_threshold]

    def _CalcDetections(self, context, output):
        depth = np.asarray(self._image_port.Eval(context).data)[:, :, 0]
        if depth.size == 0:
            output.set_value(np.zeros((0, 3)))
            return
        output.set_value(self.detect(depth))
