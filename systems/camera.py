"""The overhead depth camera: a rendered RgbdSensor followed by a Kinect v1-like error model.

Drake renders perfect depth (metres along the optical axis) and labels; :class:`KinectDepthModel`
samples them at the camera's frame rate and applies :func:`apply_kinect_noise` (axial noise,
disparity quantization, holes at depth edges, dropouts, a blind border band, the measurable
range), holding the noisy millimetre image, the ground-truth labels of the same frame and the
capture time in its state. :func:`add_depth_camera` wires both into a diagram from a Drake
``CameraConfig``; :func:`project_points` and :func:`deproject_pixels` map between world points
and pixels with the camera's intrinsics ``K`` and pose ``X_WC``.

Drake's camera convention: +z out of the lens, +x to the right (image u), +y down (image v);
pixel (row j, column i) is centred at (u = i, v = j). The render cameras of
:func:`make_render_cameras` cancel RenderEngineVtk's half-pixel shift so that the images follow
this convention with the configured intrinsics. :func:`simplify_perception_geometry` swaps
curved shapes for low-poly meshes that render several times faster on this software renderer.
"""

from __future__ import annotations

import dataclasses
import functools

import cv2
import numpy as np
from pydrake.common import MemoryFile
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    Capsule,
    ColorRenderCamera,
    Cylinder,
    DepthRenderCamera,
    Ellipsoid,
    FrameId,
    GeometryInstance,
    InMemoryMesh,
    MakeRenderEngineVtk,
    Mesh,
    PerceptionProperties,
    RenderCameraCore,
    RenderEngineVtkParams,
    RenderLabel,
    Role,
    SceneGraph,
    Shape,
    Sphere,
)
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import GetScopedFrameByName
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.sensors import (
    CameraConfig,
    CameraInfo,
    ImageDepth16U,
    ImageDepth32F,
    ImageLabel16I,
    RgbdSensor,
)
from scipy.special import ndtri

from barrierless.scenario import DepthNoise

# A depth larger than any measurable one, standing in for "no return" in the edge test.
_NO_RETURN_M = np.float32(1.0e4)
# The 3x3 neighbourhood of the edge test.
_KERNEL_3X3 = np.ones((3, 3), dtype=np.uint8)
# RenderEngineVtk's images sit this far (pixels, in u and v) from Drake's pixel-centre
# convention; see make_render_cameras (checked by tests/test_camera.py).
RENDER_PIXEL_OFFSET = 0.5
# Largest value a uint16 millimetre image can hold.
_MAX_MM = 65535


@functools.cache
def _standard_normal_table() -> np.ndarray:
    """Quantiles of the standard normal at (k + 1/2) / 2^16, k = 0 .. 2^16 - 1 (float32)."""
    table = ndtri((np.arange(1 << 16, dtype=np.float64) + 0.5) / (1 << 16)).astype(np.float32)
    table.setflags(write=False)
    return table


def _standard_normal(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Standard normal float32 draws by inverse-CDF lookup of uniform 16-bit integers.

    About five times faster than ``Generator.standard_normal`` for an image; the draws are
    exact quantiles of 65536 equally likely levels (tails to +-4.3 sigma).
    """
    return np.take(_standard_normal_table(), rng.integers(0, 1 << 16, size=shape, dtype=np.uint16))


def _check_noise(noise: DepthNoise) -> None:
    for name in ("axial_a", "axial_b", "disparity_step", "edge_jump", "min_range"):
        value = getattr(noise, name)
        if not value >= 0:
            raise ValueError(f"noise.{name}={value!r} must be >= 0")
    if noise.disparity_step > 0 and not noise.baseline > 0:
        raise ValueError(f"noise.baseline={noise.baseline!r} must be > 0")
    for name in ("edge_hole_probability", "dropout_probability"):
        value = getattr(noise, name)
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"noise.{name}={value!r} must be in [0, 1]")
    if not noise.max_range > noise.min_range:
        raise ValueError(
            f"noise.max_range={noise.max_range!r} must be > min_range={noise.min_range!r}"
        )
    border = list(noise.border_px)
    if len(border) != 4 or any(int(b) != b or b < 0 for b in border):
        raise ValueError(
            f"noise.border_px={noise.border_px!r} must be 4 integers >= 0 [left, right, top, bottom]"
        )


def apply_kinect_noise(
    depth_m: np.ndarray, *, noise: DepthNoise, focal_px: float, rng: np.random.Generator
) -> np.ndarray:
    """Turns a perfect depth image into a Kinect v1-like millimetre depth image.

    In order: pixels whose 3x3 neighbourhood spans more than ``noise.edge_jump`` (a missing
    return counts as infinitely far) are dropped with ``noise.edge_hole_probability``; axial
    Gaussian noise with sigma_z = axial_a + axial_b (z - axial_z0)^2 is added; the depth is
    quantized in disparity, d = focal_px * baseline / z rounded to multiples of
    ``disparity_step`` pixels, which spaces the depth levels by
    z^2 * disparity_step / (focal_px * baseline); isolated pixels drop out with
    ``dropout_probability``; the border band ``border_px`` and depths outside
    [min_range, max_range] become 0. With ``noise.enabled`` false the image is only rounded
    to millimetres (no return -> 0, beyond 65.535 m -> 0).

    Args:
        depth_m: Depth along the optical axis, metres, shape (H, W) (or (H, W, 1), as Drake
            images hold it); inf, 0, negative or nan mean no return.
        noise: The error model's parameters.
        focal_px: The focal length in pixels (the disparity's scale).
        rng: The source of all random draws (a fixed number of draws per call order, so a
            seeded generator replays the same image).

    Returns:
        The depth in millimetres, shape (H, W), uint16, 0 where there is no depth.

    Raises:
        ValueError: If the image is not 2-D, ``focal_px`` is not > 0 or a noise parameter is
            out of its range.
    """
    depth = np.asarray(depth_m, dtype=np.float32)
    if depth.ndim == 3 and depth.shape[2] == 1:
        depth = depth[:, :, 0]
    if depth.ndim != 2:
        raise ValueError(f"depth_m.shape={np.shape(depth_m)!r} must be (H, W)")
    if not focal_px > 0:
        raise ValueError(f"focal_px={focal_px!r} must be > 0")
    valid = np.isfinite(depth) & (depth > 0)
    if not noise.enabled:
        mm = np.rint(np.where(valid, depth, np.float32(0)) * np.float32(1000.0))
        mm[mm > _MAX_MM] = 0
        return mm.astype(np.uint16)
    _check_noise(noise)
    height, width = depth.shape

    # Holes at depth discontinuities (the projector's shadow and the matcher's failures).
    returns = np.where(valid, depth, _NO_RETURN_M)
    span = cv2.dilate(returns, _KERNEL_3X3, borderType=cv2.BORDER_REPLICATE)
    span -= cv2.erode(returns, _KERNEL_3X3, borderType=cv2.BORDER_REPLICATE)
    edge = np.flatnonzero(valid & (span > np.float32(noise.edge_jump)))
    holes = edge[rng.random(edge.size) < noise.edge_hole_probability]

    # Axial noise, growing with the square of the depth: z += (a + b (z - z0)^2) N(0, 1).
    z = np.where(valid, depth, np.float32(0))
    noise_m = z - np.float32(noise.axial_z0)
    np.square(noise_m, out=noise_m)
    noise_m *= np.float32(noise.axial_b)
    noise_m += np.float32(noise.axial_a)
    noise_m *= _standard_normal(rng, z.shape)
    z += noise_m

    # Disparity quantization: d = f b / z rounded to multiples of the disparity step.
    if noise.disparity_step > 0:
        scale = np.float32(focal_px * noise.baseline / noise.disparity_step)
        with np.errstate(divide="ignore", invalid="ignore"):
            steps = np.rint(np.divide(scale, z, out=noise_m), out=noise_m)
            np.divide(scale, steps, out=z)
    measured = valid & (z >= noise.min_range) & (z <= noise.max_range)

    # Isolated dropouts: a binomial count of uniformly placed pixels.
    count = rng.binomial(height * width, noise.dropout_probability)
    dropouts = rng.integers(0, height * width, size=count)

    z *= np.float32(1000.0)
    z *= measured
    mm = np.rint(z, out=z).astype(np.uint16)
    flat = mm.reshape(-1)
    flat[holes] = 0
    flat[dropouts] = 0
    left, right, top, bottom = (int(b) for b in noise.border_px)
    mm[:, :left] = 0
    mm[:, width - right :] = 0
    mm[:top, :] = 0
    mm[height - bottom :, :] = 0
    return mm


class KinectDepthModel(LeafSystem):
    """Samples rendered depth and labels at the camera's frame rate and adds Kinect v1 errors.

    A periodic unrestricted update at ``1 / fps`` (offset ``capture_offset``) reads the rendered
    depth and label images, applies :func:`apply_kinect_noise` with the generator
    ``np.random.default_rng([seed, frame_index])`` (frame_index = round(t * fps), so any frame
    can be replayed on its own) and stores the noisy millimetre image, the labels and the
    capture time in the Context's state. The outputs are computed from that state only, so
    downstream systems see a held frame between captures.

    Before the first capture the depth is all 0 (no depth), the labels are
    ``RenderLabel.kEmpty`` and ``frame_time`` is -inf.

    .. pydrake_system::
        name: KinectDepthModel
        input_ports:
        - depth_image_32f
        - label_image
        output_ports:
        - depth_image_16u
        - label_image
        - frame_time
    """

    def __init__(
        self,
        *,
        width: int,
        height: int,
        focal_px: float,
        fps: float,
        noise: DepthNoise,
        seed: int,
        capture_offset: float = 0.0,
    ):
        """
        Args:
            width: Image width, pixels.
            height: Image height, pixels.
            focal_px: Focal length, pixels (the disparity's scale).
            fps: Frame rate, frames per second.
            noise: The depth error model.
            seed: Seed of the per-frame random generators (an integer >= 0).
            capture_offset: Time of the first capture, s.

        Raises:
            ValueError: If a size, the focal length or the frame rate is not > 0, the seed is
                negative, the offset is negative or a noise parameter is out of range.
        """
        super().__init__()
        for name, value in (("width", width), ("height", height)):
            if int(value) != value or not value > 0:
                raise ValueError(f"{name}={value!r} must be an integer > 0")
        if not focal_px > 0:
            raise ValueError(f"focal_px={focal_px!r} must be > 0")
        if not fps > 0:
            raise ValueError(f"fps={fps!r} must be > 0")
        if int(seed) != seed or seed < 0:
            raise ValueError(f"seed={seed!r} must be an integer >= 0")
        if not capture_offset >= 0:
            raise ValueError(f"capture_offset={capture_offset!r} must be >= 0")
        if noise.enabled:
            _check_noise(noise)
        self._width = int(width)
        self._height = int(height)
        self._focal_px = float(focal_px)
        self._fps = float(fps)
        self._noise = dataclasses.replace(noise, border_px=list(noise.border_px))
        self._seed = int(seed)
        self._capture_offset = float(capture_offset)

        self._depth_input = self.DeclareAbstractInputPort(
            "depth_image_32f", AbstractValue.Make(ImageDepth32F(self._width, self._height))
        )
        self._label_input = self.DeclareAbstractInputPort(
            "label_image", AbstractValue.Make(ImageLabel16I(self._width, self._height))
        )
        empty_labels = ImageLabel16I(self._width, self._height)
        empty_labels.mutable_data[:] = int(RenderLabel.kEmpty)
        self._depth_state = self.DeclareAbstractState(
            AbstractValue.Make(ImageDepth16U(self._width, self._height))
        )
        self._label_state = self.DeclareAbstractState(AbstractValue.Make(empty_labels))
        self._time_state = self.DeclareAbstractState(AbstractValue.Make(-np.inf))
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            1.0 / self._fps, self._capture_offset, self._UpdateFrame
        )
        self._depth_output = self.DeclareAbstractOutputPort(
            "depth_image_16u",
            lambda: AbstractValue.Make(ImageDepth16U(self._width, self._height)),
            self._CalcDepth,
            prerequisites_of_calc={self.abstract_state_ticket(self._depth_state)},
        )
        self._label_output = self.DeclareAbstractOutputPort(
            "label_image",
            lambda: AbstractValue.Make(ImageLabel16I(self._width, self._height)),
            self._CalcLabels,
            prerequisites_of_calc={self.abstract_state_ticket(self._label_state)},
        )
        self._time_output = self.DeclareVectorOutputPort(
            "frame_time",
            1,
            self._CalcFrameTime,
            prerequisites_of_calc={self.abstract_state_ticket(self._time_state)},
        )

    @property
    def period(self) -> float:
        """Time between captures, s."""
        return 1.0 / self._fps

    @property
    def fps(self) -> float:
        """Frames per second."""
        return self._fps

    @property
    def capture_offset(self) -> float:
        """Time of the first capture, s."""
        return self._capture_offset

    @property
    def seed(self) -> int:
        """Seed of the per-frame generators."""
        return self._seed

    @property
    def noise(self) -> DepthNoise:
        """The depth error model (a copy)."""
        return dataclasses.replace(self._noise, border_px=list(self._noise.border_px))

    def frame_index(self, t: float) -> int:
        """The index of the frame captured at time t: round(t * fps)."""
        return int(round(t * self._fps))

    def _UpdateFrame(self, context, state):
        t = context.get_time()
        depth = self._depth_input.Eval(context)
        labels = self._label_input.Eval(context)
        if (depth.width(), depth.height()) != (self._width, self._height):
            raise ValueError(
                f"depth image {depth.width()}x{depth.height()} != "
                f"{self._width}x{self._height} declared"
            )
        if (labels.width(), labels.height()) != (self._width, self._height):
            raise ValueError(
                f"label image {labels.width()}x{labels.height()} != "
                f"{self._width}x{self._height} declared"
            )
        rng = np.random.default_rng([self._seed, self.frame_index(t)])
        mm = apply_kinect_noise(
            depth.data[:, :, 0], noise=self._noise, focal_px=self._focal_px, rng=rng
        )
        state.get_mutable_abstract_state(self._depth_state).get_mutable_value().mutable_data[
            :, :, 0
        ] = mm
        state.get_mutable_abstract_state(self._label_state).get_mutable_value().mutable_data[:] = (
            labels.data
        )
        state.get_mutable_abstract_state(self._time_state).set_value(float(t))
        return EventStatus.Succeeded()

    def _CalcDepth(self, context, output):
        output.set_value(context.get_abstract_state(self._depth_state).get_value())

    def _CalcLabels(self, context, output):
        output.set_value(context.get_abstract_state(self._label_state).get_value())

    def _CalcFrameTime(self, context, output):
        output.SetAtIndex(0, context.get_abstract_state(self._time_state).get_value())


# ------------------------------------------------------------------------------------------------
# Low-poly perception geometry.
#
# RenderEngineVtk tessellates spheres, ellipsoids, cylinders and capsules finely; on the
# software renderer here each one in view costs about 0.5-0.7 ms per image. Meshes of a few
# hundred triangles render for ~0.15 ms plus their fill and differ from the true surface by
# under 2 % of the radius (2 mm on a head), far below the Kinect's noise.


def _unit_icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (unit sphere) and triangles of a subdivided icosahedron."""
    t = (1.0 + 5.0**0.5) / 2.0
    vertices = [
        [-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0],
        [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
        [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1],
    ]  # fmt: skip
    faces = [
        [0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
        [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
        [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
        [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1],
    ]  # fmt: skip
    points = [np.asarray(v, dtype=float) / np.linalg.norm(v) for v in vertices]
    for _ in range(subdivisions):
        midpoints: dict[tuple[int, int], int] = {}
        refined = []
        for a, b, c in faces:
            middle = []
            for i, j in ((a, b), (b, c), (c, a)):
                key = (min(i, j), max(i, j))
                if key not in midpoints:
                    m = points[i] + points[j]
                    points.append(m / np.linalg.norm(m))
                    midpoints[key] = len(points) - 1
                middle.append(midpoints[key])
            ab, bc, ca = middle
            refined += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        faces = refined
    return np.array(points), np.array(faces)


def _obj_text(vertices: np.ndarray, normals: np.ndarray, faces: np.ndarray) -> str:
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices]
    lines += [f"vn {x:.6f} {y:.6f} {z:.6f}" for x, y, z in normals]
    lines += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in faces + 1]
    return "\n".join(lines) + "\n"


def _ellipsoid_obj(a: float, b: float, c: float) -> str:
    unit, faces = _unit_icosphere(2)
    normals = unit / np.array([a, b, c])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return _obj_text(unit * np.array([a, b, c]), normals, faces)


def _capsule_obj(radius: float, length: float, sides: int = 32, rings: int = 8) -> str:
    """A capsule (length = the cylinder part) along z; length 0 gives a sphere."""
    angles = 2 * np.pi * np.arange(sides) / sides
    circle = np.column_stack([np.cos(angles), np.sin(angles)])
    vertices, normals = [], []
    # Rings from the bottom pole to the top pole; the two equators are at z = -+length/2.
    polar = np.concatenate(
        [np.linspace(-np.pi / 2, 0, rings + 1)[1:], np.linspace(0, np.pi / 2, rings + 1)[:-1]]
    )
    offsets = np.concatenate([np.full(rings, -length / 2), np.full(rings, length / 2)])
    for phi, dz in zip(polar, offsets, strict=True):
        for cx, cy in circle:
            n = np.array([np.cos(phi) * cx, np.cos(phi) * cy, np.sin(phi)])
            vertices.append(radius * n + [0, 0, dz])
            normals.append(n)
    vertices += [[0, 0, -length / 2 - radius], [0, 0, length / 2 + radius]]
    normals += [[0, 0, -1], [0, 0, 1]]
    bottom, top = len(vertices) - 2, len(vertices) - 1
    faces = []
    count = len(polar)
    for ring in range(count - 1):
        for k in range(sides):
            a, b = ring * sides + k, ring * sides + (k + 1) % sides
            c, d = a + sides, b + sides
            faces += [[a, b, d], [a, d, c]]
    for k in range(sides):
        faces.append([bottom, (k + 1) % sides, k])
        last = (count - 1) * sides
        faces.append([top, last + k, last + (k + 1) % sides])
    return _obj_text(np.array(vertices), np.array(normals), np.array(faces))


def _cylinder_obj(radius: float, length: float, sides: int = 32) -> str:
    """A cylinder along z, centred on the origin, with flat caps."""
    angles = 2 * np.pi * np.arange(sides) / sides
    c, s = np.cos(angles), np.sin(angles)
    z0, z1 = -length / 2, length / 2
    side_bottom = np.column_stack([radius * c, radius * s, np.full(sides, z0)])
    side_top = np.column_stack([radius * c, radius * s, np.full(sides, z1)])
    side_normals = np.column_stack([c, s, np.zeros(sides)])
    vertices = np.vstack([side_bottom, side_top, side_bottom, side_top, [[0, 0, z0], [0, 0, z1]]])
    normals = np.vstack(
        [
            side_normals,
            side_normals,
            np.tile([0, 0, -1], (sides, 1)),
            np.tile([0, 0, 1], (sides, 1)),
            [[0, 0, -1], [0, 0, 1]],
        ]
    )
    center_bottom, center_top = 4 * sides, 4 * sides + 1
    faces = []
    for k in range(sides):
        n = (k + 1) % sides
        faces += [[k, n, sides + n], [k, sides + n, sides + k]]
        faces.append([center_bottom, 2 * sides + n, 2 * sides + k])
        faces.append([center_top, 3 * sides + k, 3 * sides + n])
    return _obj_text(vertices, normals, np.array(faces))


def low_poly_shape(shape: Shape) -> Shape | None:
    """A triangle-mesh stand-in for a curved shape that renders several times faster.

    Args:
        shape: Any shape.

    Returns:
        A ``Mesh`` for a Sphere, Ellipsoid, Cylinder or Capsule (same size and frame; 320
        triangles for a sphere or ellipsoid, 32 sides for a cylinder or capsule; inscribed,
        within 2 % of the radius of the true surface); None for other shapes.
    """
    if isinstance(shape, Sphere):
        r = shape.radius()
        name, text = f"sphere_{r:.6f}", _ellipsoid_obj(r, r, r)
    elif isinstance(shape, Ellipsoid):
        a, b, c = shape.a(), shape.b(), shape.c()
        name, text = f"ellipsoid_{a:.6f}_{b:.6f}_{c:.6f}", _ellipsoid_obj(a, b, c)
    elif isinstance(shape, Cylinder):
        r, length = shape.radius(), shape.length()
        name, text = f"cylinder_{r:.6f}_{length:.6f}", _cylinder_obj(r, length)
    elif isinstance(shape, Capsule):
        r, length = shape.radius(), shape.length()
        name, text = f"capsule_{r:.6f}_{length:.6f}", _capsule_obj(r, length)
    else:
        return None
    return Mesh(InMemoryMesh(mesh_file=MemoryFile(text, ".obj", f"{name}.obj")))


def simplify_perception_geometry(scene_graph: SceneGraph, source_ids) -> int:
    """Swaps the perception role of curved geometry for low-poly meshes (see low_poly_shape).

    For each geometry of the given sources (dynamic or anchored) with a perception role and a
    curved shape, the perception role is removed and a mesh with the same frame, pose and
    perception properties (render label included) is registered in its place, with the
    perception role only; proximity and illustration stay on the original. Call it before
    creating a Context. Cuts the render time of the cell's arm about in half.

    Args:
        scene_graph: The SceneGraph.
        source_ids: The sources whose geometry to simplify (e.g. ``[plant.get_source_id()]``).

    Returns:
        The number of geometries replaced.
    """
    inspector = scene_graph.model_inspector()
    replaced = 0
    for source_id in source_ids:
        frames = list(inspector.FramesForSource(source_id)) + [inspector.world_frame_id()]
        for frame_id in frames:
            for geometry_id in inspector.GetGeometries(frame_id, Role.kPerception):
                if not inspector.BelongsToSource(geometry_id, source_id):
                    continue
                mesh = low_poly_shape(inspector.GetShape(geometry_id))
                if mesh is None:
                    continue
                properties = PerceptionProperties(inspector.GetPerceptionProperties(geometry_id))
                instance = GeometryInstance(
                    inspector.GetPoseInFrame(geometry_id),
                    mesh,
                    f"{inspector.GetName(geometry_id)}_low_poly",
                )
                instance.set_perception_properties(properties)
                scene_graph.RemoveRole(source_id, geometry_id, Role.kPerception)
                if frame_id == inspector.world_frame_id():
                    scene_graph.RegisterAnchoredGeometry(source_id, instance)
                else:
                    scene_graph.RegisterGeometry(source_id, frame_id, instance)
                replaced += 1
    return replaced


@dataclasses.dataclass
class DepthCamera:
    """Handles to a depth camera added by :func:`add_depth_camera`.

    Attributes:
        sensor: The RgbdSensor rendering perfect depth and labels.
        model: The KinectDepthModel sampling them and adding the errors.
        intrinsics: The depth camera's intrinsics.
        X_WC: The pose of the depth camera frame C in the world (at the default context when
            the camera hangs on a moving body).
        K: The 3x3 intrinsic matrix.
        color_camera: The color/label render camera.
        depth_camera: The depth render camera.
    """

    sensor: RgbdSensor
    model: KinectDepthModel
    intrinsics: CameraInfo
    X_WC: RigidTransform
    K: np.ndarray
    color_camera: ColorRenderCamera
    depth_camera: DepthRenderCamera


def make_render_cameras(camera: CameraConfig) -> tuple[ColorRenderCamera, DepthRenderCamera]:
    """The color/label and depth render cameras of a CameraConfig, aligned to its intrinsics.

    Handles a focal length given as ``FocalLength`` or ``FovDegrees``, a principal point
    defaulting to the image centre, the clipping and depth ranges and the config's ``X_BC``
    and ``X_BD``. RenderEngineVtk draws the image half a pixel up and left of Drake's
    convention (pixel (i, j) centred at u = i, v = j: an object on the optical axis lands
    centred on pixel (cx - 0.5, cy - 0.5)); the render cameras' principal point is moved by
    :data:`RENDER_PIXEL_OFFSET` to cancel that, so the images agree with the config's
    intrinsics (:func:`camera_intrinsics`), and with :func:`project_points`, to the pixel.

    Args:
        camera: The configuration.

    Returns:
        (color_camera, depth_camera).

    Raises:
        ValueError: If the configuration is invalid (Drake's message is quoted).
    """
    try:
        color, depth = camera.MakeCameras()
    except RuntimeError as error:
        raise ValueError(f"camera {camera.name!r}: {error}") from error
    return (
        ColorRenderCamera(_shifted_core(color.core()), color.show_window()),
        DepthRenderCamera(_shifted_core(depth.core()), depth.depth_range()),
    )


def _shifted_core(core: RenderCameraCore) -> RenderCameraCore:
    info = core.intrinsics()
    shifted = CameraInfo(
        width=info.width(),
        height=info.height(),
        focal_x=info.focal_x(),
        focal_y=info.focal_y(),
        center_x=info.center_x() + RENDER_PIXEL_OFFSET,
        center_y=info.center_y() + RENDER_PIXEL_OFFSET,
    )
    return RenderCameraCore(
        core.renderer_name(), shifted, core.clipping(), core.sensor_pose_in_camera_body()
    )


def camera_intrinsics(camera: CameraConfig) -> CameraInfo:
    """The intrinsics of a CameraConfig (the model that the rendered images follow).

    Args:
        camera: The configuration.

    Returns:
        The depth camera's intrinsics as configured (not the render camera's, see
        :func:`make_render_cameras`).
    """
    try:
        _, depth = camera.MakeCameras()
    except RuntimeError as error:
        raise ValueError(f"camera {camera.name!r}: {error}") from error
    return depth.core().intrinsics()


def add_vtk_renderer(scene_graph: SceneGraph, camera: CameraConfig) -> str:
    """Registers the camera's RenderEngineVtk with the SceneGraph unless its name is known.

    Args:
        scene_graph: The SceneGraph.
        camera: The configuration; ``renderer_class`` must be "RenderEngineVtk", "" or a
            ``RenderEngineVtkParams`` (the headless engine).

    Returns:
        The renderer name.

    Raises:
        ValueError: If ``renderer_class`` names another engine.
    """
    renderer_class = camera.renderer_class
    if isinstance(renderer_class, RenderEngineVtkParams):
        params = renderer_class
    elif renderer_class in ("", "RenderEngineVtk"):
        params = RenderEngineVtkParams()
    else:
        raise ValueError(
            f"camera {camera.name!r}: renderer_class={renderer_class!r} is not supported "
            "(only RenderEngineVtk renders headless here)"
        )
    name = camera.renderer_name
    if not scene_graph.HasRenderer(name):
        scene_graph.AddRenderer(name, MakeRenderEngineVtk(params))
    return name


def resolve_camera_pose(
    camera: CameraConfig, scene_graph: SceneGraph, plant: MultibodyPlant | None = None
) -> tuple[FrameId, RigidTransform, RigidTransform]:
    """Resolves ``camera.X_PB`` to a SceneGraph parent frame.

    Args:
        camera: The configuration; ``X_PB.base_frame`` is "world" (or unset) or the name of a
            frame of ``plant`` (scoped names such as "model::frame" work).
        scene_graph: The SceneGraph.
        plant: A finalized plant, needed only for a plant frame.

    Returns:
        (parent_frame_id, X_PB, X_WB): the geometry frame the sensor hangs on, the sensor body
        pose in it and the sensor body pose in the world (the plant's default context).

    Raises:
        ValueError: If ``X_PB`` is random, or names a plant frame without a plant.
    """
    try:
        X_FB = camera.X_PB.GetDeterministicValue()
    except RuntimeError as error:
        raise ValueError(f"camera {camera.name!r}: X_PB must be deterministic: {error}") from error
    base_frame = camera.X_PB.base_frame
    if base_frame in (None, "", "world"):
        return scene_graph.world_frame_id(), X_FB, X_FB
    if plant is None:
        raise ValueError(
            f"camera {camera.name!r}: X_PB.base_frame={base_frame!r} needs the plant to resolve"
        )
    frame = GetScopedFrameByName(plant, base_frame)
    body = frame.body()
    X_PB = frame.GetFixedPoseInBodyFrame() @ X_FB
    X_WB = plant.EvalBodyPoseInWorld(plant.CreateDefaultContext(), body) @ X_PB
    if body.index() == plant.world_body().index():
        return scene_graph.world_frame_id(), X_PB, X_WB
    return plant.GetBodyFrameIdOrThrow(body.index()), X_PB, X_WB


def add_depth_camera(
    builder: DiagramBuilder,
    scene_graph: SceneGraph,
    *,
    camera: CameraConfig,
    noise: DepthNoise,
    seed: int,
    plant: MultibodyPlant | None = None,
) -> DepthCamera:
    """Adds an overhead depth camera: a VTK RgbdSensor and its KinectDepthModel.

    Registers the VTK render engine ``camera.renderer_name`` (reused when present), adds a
    plain ``RgbdSensor`` named ``camera.name`` on the frame of ``camera.X_PB`` and a
    ``KinectDepthModel`` named ``camera.name + "_kinect"`` sampling at ``camera.fps`` with
    offset ``camera.capture_offset``, and connects SceneGraph -> sensor -> model. The
    config's rgb/depth/label flags, lcm_bus and output_delay are not used (no LCM; the
    perception chain models its own latency).

    Args:
        builder: The diagram builder holding ``scene_graph``.
        scene_graph: The SceneGraph to render.
        camera: The camera configuration.
        noise: The depth error model.
        seed: Seed of the depth noise.
        plant: The finalized plant, when ``X_PB.base_frame`` names one of its frames.

    Returns:
        The handles (sensor, model, intrinsics, X_WC, K, render cameras).
    """
    add_vtk_renderer(scene_graph, camera)
    color_camera, depth_camera = make_render_cameras(camera)
    parent_id, X_PB, X_WB = resolve_camera_pose(camera, scene_graph, plant)
    sensor = builder.AddSystem(RgbdSensor(parent_id, X_PB, color_camera, depth_camera))
    sensor.set_name(camera.name)
    intrinsics = camera_intrinsics(camera)
    model = builder.AddSystem(
        KinectDepthModel(
            width=intrinsics.width(),
            height=intrinsics.height(),
            focal_px=intrinsics.focal_x(),
            fps=camera.fps,
            noise=noise,
            seed=seed,
            capture_offset=camera.capture_offset,
        )
    )
    model.set_name(f"{camera.name}_kinect")
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    builder.Connect(sensor.depth_image_32F_output_port(), model.GetInputPort("depth_image_32f"))
    builder.Connect(sensor.label_image_output_port(), model.GetInputPort("label_image"))
    X_WC = X_WB @ depth_camera.core().sensor_pose_in_camera_body()
    return DepthCamera(
        sensor=sensor,
        model=model,
        intrinsics=intrinsics,
        X_WC=X_WC,
        K=np.asarray(intrinsics.intrinsic_matrix(), dtype=float),
        color_camera=color_camera,
        depth_camera=depth_camera,
    )


def _pose_matrix(X_WC: RigidTransform | np.ndarray) -> np.ndarray:
    if isinstance(X_WC, RigidTransform):
        return X_WC.GetAsMatrix4()
    matrix = np.asarray(X_WC, dtype=float)
    if matrix.shape != (4, 4):
        raise ValueError(f"X_WC.shape={matrix.shape!r} must be (4, 4) or a RigidTransform")
    return matrix


def _check_K(K: np.ndarray) -> np.ndarray:
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3):
        raise ValueError(f"K.shape={K.shape!r} must be (3, 3)")
    return K


def project_points(K: np.ndarray, X_WC: RigidTransform | np.ndarray, p_W: np.ndarray) -> np.ndarray:
    """Projects world points to pixels (u right, v down; pixel centres at integers).

    Args:
        K: The 3x3 intrinsic matrix.
        X_WC: The camera pose in the world (RigidTransform or 4x4 matrix).
        p_W: Points in the world, shape (N, 3).

    Returns:
        Pixels (u, v), shape (N, 2); nan for points not in front of the camera (z_C <= 0).
    """
    K = _check_K(K)
    p_W = np.asarray(p_W, dtype=float).reshape(-1, 3)
    T_CW = np.linalg.inv(_pose_matrix(X_WC))
    p_C = p_W @ T_CW[:3, :3].T + T_CW[:3, 3]
    z = p_C[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (p_C @ K.T)[:, :2] / z[:, None]
    uv[z <= 0] = np.nan
    return uv


def deproject_pixels(
    K: np.ndarray, X_WC: RigidTransform | np.ndarray, uv: np.ndarray, depth_z: np.ndarray
) -> np.ndarray:
    """World points seen at pixels with given depths along the optical axis.

    Args:
        K: The 3x3 intrinsic matrix.
        X_WC: The camera pose in the world (RigidTransform or 4x4 matrix).
        uv: Pixels (u, v), shape (N, 2).
        depth_z: Depth of each pixel along the camera's z axis (as in a depth image), metres,
            shape (N,).

    Returns:
        The points in the world, shape (N, 3).
    """
    K = _check_K(K)
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    depth_z = np.asarray(depth_z, dtype=float).reshape(-1)
    if depth_z.shape[0] != uv.shape[0]:
        raise ValueError(f"len(depth_z)={depth_z.shape[0]} != len(uv)={uv.shape[0]}")
    rays = np.column_stack([uv, np.ones(len(uv))]) @ np.linalg.inv(K).T
    p_C = rays * depth_z[:, None]
    T_WC = _pose_matrix(X_WC)
    return p_C @ T_WC[:3, :3].T + T_WC[:3, 3]
