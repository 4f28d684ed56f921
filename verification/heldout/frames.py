"""Held-out overhead depth frames: :func:`generate_heldout_frames`.

One Drake diagram (the cell plant of ``cell.dmd.yaml``, floor included and rendered; person,
clutter and camera-mount frames of this module's own SceneGraph source; an RgbdSensor made by
Drake's ``CameraConfig.MakeCameras`` on a RenderEngineVtk of its own). Each frame changes the
shapes of the person and clutter slots to freshly built meshes (`bodies`, `meshes`), poses
them, sets random robot joints, renders, and applies this package's depth errors (`noise`).

What varies: 8 % of the frames are empty, the others hold 1-5 people (ANSUR II-distributed
bodies; standing, crouching or bending; hair, caps, beanies, hard hats, hoods; arms down,
raised, reaching, carrying a box, holding a phone, on the hips); 35 % of the multi-person
frames put two or three side by side, shoulder to shoulder, or face to face; 15 % place someone
at the table under the arm; 12 % of the heads near or past the image border; 45 % of the frames
have clutter (traffic cones, pallets, carts with a push bar, shelves, buckets). The camera is the
cell's, jittered by ~2 cm and ~1.5 degrees, and in 20 % of the frames moved (up to 0.3 m, 3.2-3.7 m
high, turned by 180 degrees).

Labels: the plant's bodies keep theirs (< 100), person k's body is 100 + k, its head (with its
hair or headwear) 200 + k, clutter 300.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
from pydrake.geometry import (
    Box,
    FramePoseVector,
    GeometryFrame,
    GeometryInstance,
    MakeRenderEngineVtk,
    PerceptionProperties,
    RenderEngineVtkParams,
    RenderLabel,
    Rgba,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import CameraConfig, RgbdSensor
from tqdm import tqdm

from barrierless.models import GRIPPER_MODEL_NAME, TCP_FRAME_NAME, UR3_MODEL_NAME, load_cell
from barrierless.scenario import default_camera
from barrierless.triton_first import load_triton_first
from barrierless.verification.heldout.bodies import HeldoutPerson, person_meshes, sample_person
from barrierless.verification.heldout.meshes import (
    MeshBuilder,
    pose,
    profile_stack,
    ring_stack,
    tube,
)
from barrierless.verification.heldout.noise import kinect_like

DepthErrors = Callable[[np.ndarray, float, np.random.Generator], np.ndarray]
"""A depth error model: (perfect depth in metres, focal length in pixels, rng) -> uint16 mm."""

MAX_PEOPLE = 5
FIRST_BODY_LABEL = 100
FIRST_HEAD_LABEL = 200
CLUTTER_LABEL = 300
_CLUTTER_SLOTS = 3
_PARKED = RigidTransform([0.0, 0.0, 400.0])
_TABLE_HALF_XY = (0.6, 0.4)
_TABLE_TOP_Z = 0.75
_SEED_SALT = 0x4E1D


@dataclasses.dataclass
class HeldoutFrames:
    """Held-out frames with their heads (the same row layout as the training frames: ``u, v,
    radius_px, visible_fraction``; radius_px of the circle with the area of the head's
    horizontal section; visible_fraction = head pixels, headwear included, over that circle's
    area widened by the headwear)."""

    depth_mm: np.ndarray
    heads: list[np.ndarray]
    labels: np.ndarray | None
    head_labels: list[np.ndarray]
    K: np.ndarray
    X_WC: np.ndarray

    def __len__(self) -> int:
        return int(self.depth_mm.shape[0])


def _widening(person: HeldoutPerson) -> float:
    a, b, v = person.head_length / 2, person.head_breadth / 2, person.hair_volume
    return {
        "hair": math.sqrt((a + 0.7 * v) * (b + 0.7 * v) / (a * b)),
        "hair_bun": math.sqrt((a + 0.7 * v) * (b + 0.7 * v) / (a * b)),
        "cap": 1.08,
        "beanie": 1.07,
        "hardhat": 1.42,
        "hood": 1.3,
    }.get(person.headwear, 1.0)


def _clutter(rng: np.random.Generator) -> tuple[MeshBuilder, float]:
    """A clutter mesh in its own frame (on the floor) and its footprint radius."""
    kind = str(rng.choice(["cone", "pallet", "cart", "shelf", "bucket"]))
    m = MeshBuilder()
    if kind == "cone":
        h = rng.uniform(0.45, 0.75)
        m.add(
            ring_stack(
                [0.0, 0.03, 0.03, h], [0.2, 0.2, 0.14, 0.02], [0.2, 0.2, 0.14, 0.02], exponent=2
            )
        )
        return m, 0.25
    if kind == "pallet":
        m.add(ring_stack([0.0, 0.14], [0.6, 0.6], [0.4, 0.4], exponent=12))
        return m, 0.72
    if kind == "cart":
        top = rng.uniform(0.8, 1.0)
        m.add(ring_stack([top - 0.2, top], [0.45, 0.45], [0.28, 0.28], exponent=10))
        m.add(tube([-0.45, -0.25, top + 0.15], [-0.45, 0.25, top + 0.15], 0.015, 0.015))
        for y in (-0.25, 0.25):
            m.add(tube([-0.45, y, top], [-0.45, y, top + 0.15], 0.015, 0.015))
        return m, 0.55
    if kind == "shelf":
        h = rng.uniform(1.4, 2.0)
        m.add(ring_stack([0.0, h], [0.22, 0.22], [0.5, 0.5], exponent=14))
        return m, 0.55
    m.add(profile_stack(0.18, 0.16, 0.16, fullness=0.2), pose(p=(0, 0, 0.18)))
    return m, 0.2


class HeldoutSceneGenerator:
    """The diagram and the samplers of the held-out family."""

    def __init__(self, camera: CameraConfig | None = None, depth_errors: DepthErrors | None = None):
        self.camera = default_camera() if camera is None else camera
        self.depth_errors = kinect_like if depth_errors is None else depth_errors
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
        load_cell(plant)
        plant.Finalize()
        self.plant, self.scene_graph = plant, scene_graph
        self.arm = plant.GetModelInstanceByName(UR3_MODEL_NAME)
        self.gripper = plant.GetModelInstanceByName(GRIPPER_MODEL_NAME)
        self.tcp = plant.GetFrameByName(TCP_FRAME_NAME, self.gripper)
        self.wrist = plant.GetFrameByName("wrist_1_link", self.arm)
        load_triton_first()  # before Mesa's LLVM (barrierless.triton_first)
        scene_graph.AddRenderer(
            self.camera.renderer_name, MakeRenderEngineVtk(RenderEngineVtkParams())
        )
        self.source_id = scene_graph.RegisterSource("heldout_scene")
        self.slots: list[tuple[object, object]] = []  # (frame, geometry) per mesh slot
        labels = []
        for k in range(MAX_PEOPLE):
            labels += [FIRST_HEAD_LABEL + k, FIRST_BODY_LABEL + k]
        labels += [CLUTTER_LABEL] * _CLUTTER_SLOTS
        for n, label in enumerate(labels):
            frame = scene_graph.RegisterFrame(self.source_id, GeometryFrame(f"slot_{n}"))
            instance = GeometryInstance(RigidTransform(), Box(0.01, 0.01, 0.01), f"slot_{n}")
            perception = PerceptionProperties()
            perception.AddProperty("label", "id", RenderLabel(label))
            perception.AddProperty("phong", "diffuse", Rgba(0.7, 0.6, 0.5, 1.0))
            instance.set_perception_properties(perception)
            self.slots.append(
                (frame, scene_graph.RegisterGeometry(self.source_id, frame, instance))
            )
        self.mount = scene_graph.RegisterFrame(self.source_id, GeometryFrame("heldout_camera"))
        color, depth = self.camera.MakeCameras()
        self.X_BD = depth.core().sensor_pose_in_camera_body()
        intrinsics = depth.core().intrinsics()
        self.K = np.asarray(intrinsics.intrinsic_matrix(), dtype=float)
        self.width, self.height = intrinsics.width(), intrinsics.height()
        self.sensor = builder.AddSystem(RgbdSensor(self.mount, RigidTransform(), color, depth))
        builder.Connect(scene_graph.get_query_output_port(), self.sensor.query_object_input_port())
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self.plant_context = plant.GetMyContextFromRoot(self.context)
        self.sg_context = scene_graph.GetMyMutableContextFromRoot(self.context)
        self.sensor_context = self.sensor.GetMyContextFromRoot(self.context)
        self.X_WB_nominal = self.camera.X_PB.GetDeterministicValue()

    def _camera(self, rng) -> RigidTransform:
        X = self.X_WB_nominal
        if rng.random() < 0.2:
            dp = [rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(-0.25, 0.25)]
            yaw = math.pi * int(rng.integers(2)) + rng.normal(0, 0.05)
        else:
            dp, yaw = rng.normal(0.0, 0.02, size=3), rng.normal(0.0, 0.026)
        roll, pitch = rng.normal(0.0, 0.026, size=2)
        return RigidTransform(
            RollPitchYaw(roll, pitch, yaw).ToRotationMatrix() @ X.rotation(), X.translation() + dp
        )

    def _ray_to_height(self, X_WC: RigidTransform, uv, z: float) -> np.ndarray | None:
        ray = X_WC.rotation() @ np.linalg.solve(self.K, [uv[0], uv[1], 1.0])
        if ray[2] >= -1e-6:
            return None
        origin = X_WC.translation()
        return (origin + (z - origin[2]) / ray[2] * ray)[:2]

    def _pixel(self, rng) -> np.ndarray:
        if rng.random() < 0.12:
            u = rng.choice([rng.uniform(-40, 30), rng.uniform(self.width - 30, self.width + 40)])
            return np.array([u, rng.uniform(0, self.height)])
        return np.array([rng.uniform(20, self.width - 20), rng.uniform(10, self.height - 10)])

    def _free(self, xy, radius, taken) -> bool:
        if (
            abs(xy[0]) < _TABLE_HALF_XY[0] + 0.6 * radius
            and abs(xy[1]) < _TABLE_HALF_XY[1] + 0.6 * radius
        ):
            return False
        return all(np.linalg.norm(xy - p) >= 0.97 * (radius + r) for p, r in taken)

    def _people(self, rng, X_WC) -> list[tuple[HeldoutPerson, np.ndarray, float]]:
        if rng.random() < 0.08:
            return []
        count = int(rng.choice(np.arange(1, MAX_PEOPLE + 1), p=[0.35, 0.3, 0.2, 0.1, 0.05]))
        placed: list[tuple[HeldoutPerson, np.ndarray, float]] = []
        taken: list[tuple[np.ndarray, float]] = []
        at_table = rng.random() < 0.15
        group = rng.random() < 0.35
        for k in range(count):
            person = sample_person(rng)
            radius = max(person.shoulder_breadth / 2, 0.2)
            for _ in range(30):
                yaw = rng.uniform(-math.pi, math.pi)
                if k == 0 and at_table:
                    side = int(rng.integers(4))
                    hx, hy = _TABLE_HALF_XY
                    gap = person.chest_depth / 2 + rng.uniform(0.02, 0.1)
                    xy = [
                        np.array([rng.uniform(-hx, hx), -hy - gap]),
                        np.array([rng.uniform(-hx, hx), hy + gap]),
                        np.array([-hx - gap, rng.uniform(-hy, hy)]),
                        np.array([hx + gap, rng.uniform(-hy, hy)]),
                    ][side]
                    yaw = math.atan2(-xy[1], -xy[0])
                    if self._free(xy, 0.6 * radius, taken):
                        break
                    continue
                if group and placed:
                    leader, lxy, lyaw = placed[-1]
                    if rng.random() < 0.75:  # shoulder to shoulder
                        across = lyaw + (math.pi / 2 if rng.random() < 0.5 else -math.pi / 2)
                        gap = leader.shoulder_breadth / 2 + person.shoulder_breadth / 2
                        yaw = lyaw + rng.normal(0, 0.2)
                    else:  # face to face
                        across = lyaw
                        gap = leader.chest_depth / 2 + person.chest_depth / 2 + 0.15
                        yaw = lyaw + math.pi
                    xy = lxy + (gap + rng.uniform(0.0, 0.05)) * np.array(
                        [math.cos(across), math.sin(across)]
                    )
                    if self._free(xy, 0.0, [(p, 0.5 * r) for p, r in taken]):
                        break
                    continue
                xy = self._ray_to_height(X_WC, self._pixel(rng), person.top - 0.1)
                if xy is not None and self._free(xy, radius, taken):
                    break
            else:
                continue
            placed.append((person, xy, yaw))
            taken.append((xy, radius))
        return placed

    def _robot(self, rng) -> None:
        plant, context = self.plant, self.plant_context
        plant.SetPositions(context, self.gripper, np.full(2, rng.uniform(0.0, 0.0425)))
        for _ in range(12):
            q = np.concatenate(
                [
                    rng.uniform(-math.pi, math.pi, size=1),
                    rng.uniform(-math.pi, 0.2, size=1),
                    rng.uniform(-2.8, 2.8, size=1),
                    rng.uniform(-math.pi, math.pi, size=3),
                ]
            )
            plant.SetPositions(context, self.arm, q)
            low = min(
                self.tcp.CalcPoseInWorld(context).translation()[2],
                self.wrist.CalcPoseInWorld(context).translation()[2],
            )
            if low > _TABLE_TOP_Z + 0.04:
                return

    def frame(self, rng: np.random.Generator, keep_labels: bool):
        X_WB = self._camera(rng)
        people = self._people(rng, X_WB @ self.X_BD)
        self._robot(rng)
        return self.render(rng, people, X_WB, keep_labels)

    def render(
        self,
        rng: np.random.Generator,
        people: list[tuple[HeldoutPerson, np.ndarray, float]],
        X_WB: RigidTransform,
        keep_labels: bool,
        *,
        clutter: bool = True,
    ):
        """Renders ``people`` (person, floor xy, yaw) from the camera body pose X_WB with the
        robot where the plant context holds it, drawing clutter (unless ``clutter`` is False)
        and the depth errors from ``rng``.

        Returns:
            depth_mm, heads (u, v, radius_px, visible_fraction per person), labels (or None),
            X_WC.
        """
        X_WC = X_WB @ self.X_BD
        poses = FramePoseVector()
        heads, centres = [], []
        inspector_slots = iter(self.slots)
        for k in range(MAX_PEOPLE):
            head_slot, body_slot = next(inspector_slots), next(inspector_slots)
            if k < len(people):
                person, xy, yaw = people[k]
                X = pose(yaw=yaw, p=(xy[0], xy[1], 0.0))
                head, body, centre = person_meshes(person, X)
                for (frame, geometry), mesh in ((head_slot, head), (body_slot, body)):
                    self.scene_graph.ChangeShape(
                        self.sg_context, self.source_id, geometry, mesh.mesh(f"p{k}.obj")
                    )
                    poses.set_value(frame, RigidTransform())
                centres.append(centre)
                heads.append(person)
            else:
                poses.set_value(head_slot[0], _PARKED)
                poses.set_value(body_slot[0], _PARKED)
        taken = [(xy, max(p.shoulder_breadth / 2, 0.2)) for p, xy, _ in people]
        for frame, geometry in inspector_slots:
            xy = self._ray_to_height(X_WC, self._pixel(rng), 0.0)
            if clutter and rng.random() < 0.45 and xy is not None:
                mesh, radius = _clutter(rng)
                if self._free(xy, radius, taken):
                    taken.append((xy, radius))
                    self.scene_graph.ChangeShape(
                        self.sg_context, self.source_id, geometry, mesh.mesh("clutter.obj")
                    )
                    poses.set_value(
                        frame, RigidTransform(RollPitchYaw(0, 0, rng.uniform(-3, 3)), [*xy, 0.0])
                    )
                    continue
            poses.set_value(frame, _PARKED)
        poses.set_value(self.mount, X_WB)
        self.scene_graph.get_source_pose_port(self.source_id).FixValue(self.sg_context, poses)
        depth = self.sensor.depth_image_32F_output_port().Eval(self.sensor_context).data[:, :, 0]
        labels = self.sensor.label_image_output_port().Eval(self.sensor_context).data[:, :, 0]
        depth_mm = self.depth_errors(depth, self.K[0, 0], rng)
        truth = self._truth(heads, centres, X_WC, labels)
        return depth_mm, truth, (labels.copy() if keep_labels else None), X_WC

    def _truth(self, people, centres, X_WC, labels) -> np.ndarray:
        if not people:
            return np.zeros((0, 4))
        p_W = np.asarray(centres)
        p_C = (p_W - X_WC.translation()) @ X_WC.rotation().matrix()
        uv = (p_C @ self.K.T)[:, :2] / p_C[:, 2:3]
        radius_m = np.array([p.head_radius_equivalent for p in people])
        radius_px = self.K[0, 0] * radius_m / p_C[:, 2]
        widen = np.array([_widening(p) for p in people])
        counts = np.array([np.sum(labels == FIRST_HEAD_LABEL + k) for k in range(len(people))])
        visible = np.clip(counts / (math.pi * (radius_px * widen) ** 2), 0.0, 1.0)
        return np.column_stack([uv, radius_px, visible])


def generate_heldout_frames(
    *,
    num_frames: int,
    seed: int,
    camera: CameraConfig | None = None,
    keep_labels: bool = False,
    progress: bool = False,
    depth_errors: DepthErrors | None = None,
) -> HeldoutFrames:
    """Renders held-out frames; frame i draws everything from
    ``np.random.default_rng([seed, i, 0x4E1D])`` (the same seed gives the same arrays).

    ``depth_errors`` replaces this family's depth errors (:func:`noise.kinect_like`, the
    default) by another ``(depth_m, focal_px, rng) -> uint16 mm`` function: a diagnosis of what
    a detector's gap comes from (``benchmarks/bench_depth_errors.py``), never the evaluation.

    Raises:
        ValueError: num_frames or seed not an integer >= 0.
    """
    for name, value in (("num_frames", num_frames), ("seed", seed)):
        if int(value) != value or value < 0:
            raise ValueError(f"{name}={value!r} must be an integer >= 0")
    generator = HeldoutSceneGenerator(camera, depth_errors)
    n = int(num_frames)
    depth = np.zeros((n, generator.height, generator.width), np.uint16)
    labels = np.zeros_like(depth, dtype=np.int16) if keep_labels else None
    heads, head_labels, X_WC = [], [], np.zeros((n, 4, 4))
    for i in tqdm(range(n), desc="held-out frames", disable=not progress):
        d, truth, lab, X = generator.frame(
            np.random.default_rng([int(seed), i, _SEED_SALT]), keep_labels
        )
        depth[i] = d
        heads.append(truth)
        head_labels.append(FIRST_HEAD_LABEL + np.arange(len(truth)))
        if labels is not None:
            labels[i] = lab
        X_WC[i] = X.GetAsMatrix4()
    return HeldoutFrames(
        depth_mm=depth,
        heads=heads,
        labels=labels,
        head_labels=head_labels,
        K=generator.K,
        X_WC=X_WC,
    )
