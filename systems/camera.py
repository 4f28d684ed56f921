"""The overhead depth camera: a rendered RgbdSensor followed by a Kinect v1-like error model.

Drake renders perfect depth (metres along the optical axis) and labels; :class:`KinectDepthModel`
samples them at the camera's frame rate and applies
:func:`barrierless.systems.depth_noise.apply_kinect_noise`, holding the noisy millimetre image,
the ground-truth labels of the same frame and the capture time in its state.
:func:`add_depth_camera` wires both into a diagram from a Drake ``CameraConfig``.

The render cameras of :func:`make_render_cameras` cancel RenderEngineVtk's half-pixel shift so
that the images follow Drake's pixel convention (see `barrierless.systems.pinhole`) with the
configured intrinsics.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    ColorRenderCamera,
    DepthRenderCamera,
    FrameId,
    MakeRenderEngineVtk,
    RenderCameraCore,
    RenderEngineVtkParams,
    RenderLabel,
    SceneGraph,
)
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import GetScopedFrameByName
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector, Context, DiagramBuilder, EventStatus
from pydrake.systems.sensors import (
    CameraConfig,
    CameraInfo,
    ImageDepth16U,
    ImageDepth32F,
    ImageLabel16I,
    RgbdSensor,
)

from barrierless.scenario import DepthNoise
from barrierless.systems.depth_noise import apply_kinect_noise, check_noise
from barrierless.systems.leaf_system import WitnessFreeLeafSystem
from barrierless.systems.pinhole import camera_intrinsics
from barrierless.triton_first import load_triton_first

# RenderEngineVtk's images sit this far (pixels, in u and v) from Drake's pixel-centre
# convention; see make_render_cameras (checked by tests/test_camera.py).
RENDER_PIXEL_OFFSET = 0.5

DepthErrors = Callable[[np.ndarray, float, np.random.Generator], np.ndarray]
"""A depth error model other than the cell's: ``errors(depth_m, focal_px, rng)`` turns a rendered
(H, W) depth image (metres; inf or 0 where nothing was hit) into uint16 millimetres (0 = no
depth), drawing every random choice from ``rng``. `KinectDepthModel` takes one in place of
:func:`apply_kinect_noise` (e.g. the held-out scene family's own errors)."""

# Largest seed a float64 numeric parameter holds exactly.
_MAX_SEED = 2**53


def _check_seed(seed: int) -> None:
    if int(seed) != seed or not 0 <= seed <= _MAX_SEED:
        raise ValueError(f"seed={seed!r} must be an integer in [0, 2^53]")


class KinectDepthModel(WitnessFreeLeafSystem):
    """Samples rendered depth and labels at the camera's frame rate and adds Kinect v1 errors.

    A periodic unrestricted update at ``1 / fps`` (offset ``capture_offset``) reads the rendered
    depth and label images, applies :func:`apply_kinect_noise` (or the constructor's ``errors``)
    with the generator
    ``np.random.default_rng([seed, frame_index])`` (frame_index = round(t * fps), so any frame
    can be replayed on its own; the seed is a numeric parameter of the Context, the
    constructor's ``seed`` by default, see :meth:`set_seed`) and stores the noisy millimetre image, the labels and the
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
        stream: int = 0,
        errors: DepthErrors | None = None,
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
            stream: Which camera of the cell this is (0, 1, ...): camera k > 0 draws from
                ``default_rng([seed, frame_index, k])``, so that the cameras of one cell draw
                independent noise from the one seed; camera 0 draws as a cell's only camera.
            errors: None (default): ``noise`` through :func:`apply_kinect_noise`. Otherwise
                another error model (:data:`DepthErrors`), called with the same per-frame
                generator in its place; ``noise`` is then not used.

        Raises:
            ValueError: If a size, the focal length or the frame rate is not > 0, the seed is
                negative, the offset is negative, a noise parameter is out of range or
                ``errors`` is not callable.
        """
        super().__init__()
        for name, value in (("width", width), ("height", height)):
            if int(value) != value or not value > 0:
                raise ValueError(f"{name}={value!r} must be an integer > 0")
        if not focal_px > 0:
            raise ValueError(f"focal_px={focal_px!r} must be > 0")
        if not fps > 0:
            raise ValueError(f"fps={fps!r} must be > 0")
        _check_seed(seed)
        if not capture_offset >= 0:
            raise ValueError(f"capture_offset={capture_offset!r} must be >= 0")
        if int(stream) != stream or not stream >= 0:
            raise ValueError(f"stream={stream!r} must be an integer >= 0")
        self._stream = int(stream)
        if errors is not None and not callable(errors):
            raise ValueError(f"errors={errors!r} must be callable (see DepthErrors) or None")
        self._errors = errors
        if noise.enabled and errors is None:
            check_noise(noise)
        self._width = int(width)
        self._height = int(height)
        self._focal_px = float(focal_px)
        self._fps = float(fps)
        self._noise = dataclasses.replace(noise, border_px=list(noise.border_px))
        self._seed = int(seed)
        self._capture_offset = float(capture_offset)

        # The seed lives in the Context, so one built diagram runs trial after trial with
        # different noise. A float64 holds every integer up to 2^53 exactly.
        self._seed_index = self.DeclareNumericParameter(BasicVector([float(self._seed)]))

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
        """The default seed of the per-frame generators (the constructor's)."""
        return self._seed

    def get_seed(self, context: Context) -> int:
        """The seed of the per-frame generators in ``context`` (this system's Context)."""
        return int(context.get_numeric_parameter(self._seed_index).GetAtIndex(0))

    def set_seed(self, context: Context, seed: int) -> None:
        """Sets the seed of the per-frame generators in ``context`` (this system's Context,
        e.g. ``model.GetMyMutableContextFromRoot(root_context)``) for the frames captured from
        then on.

        Raises:
            ValueError: If the seed is not an integer in [0, 2^53].
        """
        _check_seed(seed)
        context.get_mutable_numeric_parameter(self._seed_index).SetAtIndex(0, float(seed))

    @property
    def noise(self) -> DepthNoise:
        """The depth error model (a copy); not applied when the constructor was given ``errors``
        (see :attr:`errors`)."""
        return dataclasses.replace(self._noise, border_px=list(self._noise.border_px))

    @property
    def errors(self) -> DepthErrors | None:
        """The error model applied in place of :attr:`noise`, or None (the noise is applied)."""
        return self._errors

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
        entropy = [self.get_seed(context), self.frame_index(t)]
        rng = np.random.default_rng(entropy + [self._stream] if self._stream else entropy)
        if self._errors is None:
            mm = apply_kinect_noise(
                depth.data[:, :, 0], noise=self._noise, focal_px=self._focal_px, rng=rng
            )
        else:
            mm = np.asarray(self._errors(depth.data[:, :, 0], self._focal_px, rng))
            if mm.shape != (self._height, self._width) or mm.dtype != np.uint16:
                raise ValueError(
                    f"the depth error model gave a {mm.dtype} array of shape {mm.shape}, not "
                    f"uint16 of shape {(self._height, self._width)}"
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
    intrinsics (:func:`barrierless.systems.pinhole.camera_intrinsics`), and with
    :func:`barrierless.systems.pinhole.project_points`, to the pixel.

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
        load_triton_first()  # before Mesa's LLVM (barrierless.triton_first)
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
    stream: int = 0,
    errors: DepthErrors | None = None,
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
        stream: The camera's index in the cell (its noise stream, see KinectDepthModel).
        errors: Another depth error model in place of ``noise`` (see KinectDepthModel).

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
            stream=stream,
            errors=errors,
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
