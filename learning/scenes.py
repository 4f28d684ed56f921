"""Randomized overhead depth frames of the cell with people in it, for the head detector.

:class:`SceneGenerator` (what :func:`barrierless.learning.frames.generate_frames` renders
with) builds one Drake diagram (the cell plant of ``cell.dmd.yaml``: floor, table, UR3 and
gripper; a SceneGraph source holding a pool of people parts and a camera mount
frame; an RgbdSensor built from the cell's CameraConfig with
:func:`barrierless.systems.camera.make_render_cameras`) and renders every frame by moving that
geometry: random robot joint positions, random people, a jittered (and sometimes moved) camera.
The rendered depth goes through the cell's Kinect error model
(:func:`barrierless.systems.depth_noise.apply_kinect_noise`), or, with ``noise_variety`` (the
training data), through one drawn per frame and a projector shadow
(:mod:`barrierless.learning.noise_variety`).

The people are built from a fixed pool of geometries (`barrierless.learning.people`;
changing shapes or registering geometry per frame is slow): ellipsoidal heads whose length,
breadth and height span the adult 5th-95th percentile (ANSUR II, `ANTHROPOMETRY_MM`, widened by
5 %), posed at any yaw and tilted, with hair volumes, caps, hard hats or hoods; necks; shoulders
as wide as the bideltoid breadth and as high as the crown-to-shoulder drop puts them; torso
cylinders (1.9 m long: a person's height is set by sinking the cylinder into the floor, which
hides the rest), bent forward about the hip for a bending person; raised, reaching or
box-carrying arms; floor crates; and, STAND_IN_SHARE of the people, the cell's own stand-in
operators (a round head on a plain cylinder), all as low-poly meshes
(:func:`~barrierless.systems.low_poly.low_poly_shape`, as are the arm's curved shapes). Unused
parts are parked high above the camera, out of view. The floor is
not rendered but composited as the plane z = 0 (a full-image floor costs ~2.5 ms per image on
this software renderer, and a plane has no edge for a moved camera to see past).

Label images: the plant's bodies keep their body-index labels (< 100; the floor is 1), body
parts (torsos, shoulders, necks) are ``FIRST_BODY_LABEL`` + pool index (100-199), head j of
the pool (its ellipsoid, hair, cap, visor, hard hat, brim and hood) is ``FIRST_HEAD_LABEL + j``
(200-215), arms and carried boxes are
``ACCESSORY_LABEL``, floor crates ``CLUTTER_LABEL``.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.geometry import (
    FramePoseVector,
    Role,
)
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import CameraConfig, RgbdSensor

from barrierless.learning.noise_variety import SHADOW_SHARE, projector_shadow, sample_depth_noise
from barrierless.learning.people import (
    FIRST_HEAD_LABEL,
    HAT_WIDENING,
    NUM_ARMS,
    NUM_BOXES,
    NUM_CRATES,
    NUM_HEADS,
    NUM_NECKS,
    ROUND_HEAD_RADII,
    TRAINING_MARGIN,
    PeoplePool,
    Person,
    anthropometric_range_m,
    person_poses,
)
from barrierless.models import (
    GRIPPER_MODEL_NAME,
    GRIPPER_STROKE_M,
    TCP_FRAME_NAME,
    UR3_MODEL_NAME,
    load_cell,
)
from barrierless.scenario import DepthNoise, RobotRoutine
from barrierless.systems.camera import add_vtk_renderer, make_render_cameras, resolve_camera_pose
from barrierless.systems.depth_noise import apply_kinect_noise
from barrierless.systems.low_poly import simplify_perception_geometry
from barrierless.systems.pinhole import camera_intrinsics, project_points

# Ranges of the people (metres): the top of the skull of a standing person covers the ANSUR II
# 5th-95th percentile stature (1.525-1.87 m) and the cell's operators (1.55-1.95 m).
STANDING_HEIGHT = (1.50, 1.97)
CROUCHING_HEIGHT = (1.00, 1.30)
# The share of people drawn as the cell's stand-in operators (a sphere on a cylinder).
STAND_IN_SHARE = 0.15

# The most people in one frame.
_MAX_PEOPLE = 6
# Where unused parts wait: far above any camera that looks down.
_X_PARKED = RigidTransform([0.0, 0.0, 500.0])
# The table top's footprint (models/table.urdf), x and y half-extents, and its height.
_TABLE_HALF_XY = (0.6, 0.4)
_TABLE_TOP_Z = 0.75
# People stay within the cell's 6 m x 6 m floor, centred on the world origin.
_FLOOR_HALF = 2.8


def _rotation_z(angle: float) -> RotationMatrix:
    return RotationMatrix.MakeZRotation(angle)


class SceneGenerator:
    """The diagram and the samplers; one instance renders any number of frames."""

    def __init__(self, camera: CameraConfig, noise: DepthNoise, *, noise_variety: bool = False):
        self.camera = camera
        self.noise = noise
        self.noise_variety = noise_variety
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
        load_cell(plant)
        plant.Finalize()
        self.plant = plant
        self.scene_graph = scene_graph
        self.arm = plant.GetModelInstanceByName(UR3_MODEL_NAME)
        self.gripper = plant.GetModelInstanceByName(GRIPPER_MODEL_NAME)
        self.tcp = plant.GetFrameByName(TCP_FRAME_NAME, self.gripper)
        self.wrist = plant.GetFrameByName("wrist_1_link", self.arm)
        # Curved plant shapes (the arm's cylinders and capsules) render 5x faster as meshes.
        simplify_perception_geometry(scene_graph, [plant.get_source_id()])
        self.pool = PeoplePool(scene_graph)
        self._take_floor_out_of_renders(scene_graph)
        add_vtk_renderer(scene_graph, camera)
        color_camera, depth_camera = make_render_cameras(camera)
        _, _, self.X_WB_nominal = resolve_camera_pose(camera, scene_graph, plant)
        self.X_BC = depth_camera.core().sensor_pose_in_camera_body()
        intrinsics = camera_intrinsics(camera)
        self.K = np.asarray(intrinsics.intrinsic_matrix(), dtype=float)
        self.width, self.height = intrinsics.width(), intrinsics.height()
        self.focal_px = intrinsics.focal_x()
        self.z_far = depth_camera.depth_range().max_depth()
        self.sensor = builder.AddSystem(
            RgbdSensor(self.pool.mount, RigidTransform(), color_camera, depth_camera)
        )
        self.sensor.set_name(camera.name)
        builder.Connect(scene_graph.get_query_output_port(), self.sensor.query_object_input_port())
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self.plant_context = plant.GetMyContextFromRoot(self.context)
        self.scene_graph_context = scene_graph.GetMyContextFromRoot(self.context)
        self.sensor_context = self.sensor.GetMyContextFromRoot(self.context)
        self.home_q = np.asarray(RobotRoutine().home_q)

    def _take_floor_out_of_renders(self, scene_graph) -> None:
        """Replaces the rendered floor slab by the analytic plane z = 0 (see _add_floor).

        A floor filling the image costs ~2.5 ms per rendered image here; a plane is a division
        per pixel, has no edge for moved cameras to see past, and hides the body cylinders'
        sunk parts.
        """
        inspector = scene_graph.model_inspector()
        floor_body = self.plant.GetBodyByName("floor")
        floor_frame = self.plant.GetBodyFrameIdOrThrow(floor_body.index())
        (floor_geometry, *_) = inspector.GetGeometries(floor_frame, Role.kPerception)
        label = inspector.GetPerceptionProperties(floor_geometry).GetProperty("label", "id")
        self.floor_label = np.int16(int(label))
        scene_graph.RemoveRole(self.plant.get_source_id(), floor_frame, Role.kPerception)

    def _add_floor(self, X_WC: RigidTransform, depth: np.ndarray, labels: np.ndarray) -> None:
        """Composites the floor plane z = 0 into rendered depth and labels (in place)."""
        K = self.K
        x = ((np.arange(self.width) - K[0, 2]) / K[0, 0]).astype(np.float32)
        y = ((np.arange(self.height) - K[1, 2]) / K[1, 1]).astype(np.float32)
        R = X_WC.rotation().matrix().astype(np.float32)
        # The world z component of each pixel's ray (camera z = 1); the floor is hit for < 0.
        down = (R[2, 0] * x)[None, :] + (R[2, 1] * y + R[2, 2])[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            floor = np.divide(np.float32(-X_WC.translation()[2]), down, out=down)
        nearer = (floor > 0) & (floor < depth) & (floor <= self.z_far)
        np.copyto(depth, floor, where=nearer)
        np.copyto(labels, self.floor_label, where=nearer)

    # ----------------------------------------------------------------------------------------
    # Sampling.

    def _sample_camera(self, rng: np.random.Generator) -> RigidTransform:
        X = self.X_WB_nominal
        if rng.random() < 0.3:  # Moved: elsewhere over the cell, turned, a little tilted.
            dp = np.array(
                [rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-0.45, 0.35)]
            )
            yaw = rng.integers(4) * math.pi / 2 + rng.normal(0.0, math.radians(8.0))
            roll, pitch = rng.normal(0.0, math.radians(4.0), size=2)
        else:  # Jittered: a few cm and degrees.
            dp = np.array([rng.normal(0, 0.03), rng.normal(0, 0.03), rng.normal(0, 0.03)])
            yaw = rng.normal(0.0, math.radians(2.0))
            roll, pitch = rng.normal(0.0, math.radians(1.5), size=2)
        R = RollPitchYaw(roll, pitch, yaw).ToRotationMatrix() @ X.rotation()
        return RigidTransform(R, X.translation() + dp)

    def _sample_person(self, rng: np.random.Generator, used: dict[str, set]) -> Person:
        """A person drawn from the anthropometric ranges (`barrierless.learning.people`), or,
        STAND_IN_SHARE of them, a stand-in of the cell's operators (a round head on a plain
        cylinder)."""
        pool = self.pool
        stand_in = rng.random() < STAND_IN_SHARE
        posture = str(rng.choice(np.array(["stand", "crouch", "bend"]), p=[0.74, 0.12, 0.14]))
        height = rng.uniform(*(CROUCHING_HEIGHT if posture == "crouch" else STANDING_HEIGHT))
        bend = rng.uniform(math.radians(15), math.radians(65)) if posture == "bend" else 0.0
        if stand_in:
            target = np.full(3, rng.uniform(ROUND_HEAD_RADII[0], ROUND_HEAD_RADII[-1]))
            bend = 0.0
        else:
            target = np.array(
                [
                    rng.uniform(*anthropometric_range_m("head_length", TRAINING_MARGIN)) / 2,
                    rng.uniform(*anthropometric_range_m("head_breadth", TRAINING_MARGIN)) / 2,
                    rng.uniform(*anthropometric_range_m("head_height", TRAINING_MARGIN)) / 2,
                ]
            )
        candidates = pool.head_axes.copy()
        round_head = candidates[:, 0] == candidates[:, 2]
        candidates[round_head != stand_in] = np.inf  # stand-ins get round heads, people not
        head = _nearest_unused(candidates, target, used["head"])
        if stand_in:
            body_r = max(rng.uniform(0.17, 0.26), pool.head_radii[head] + 0.05)
            shoulders = neck = None
            hat, hair, arms = None, False, "none"
        else:
            body_r = rng.uniform(0.11, 0.16)
            width = rng.uniform(*anthropometric_range_m("shoulder_breadth_bideltoid")) / 2
            widths = np.array([p.size[0] for p in pool.shoulders])
            shoulders = _nearest_unused(widths, width, used["shoulders"])
            free = [k for k in range(NUM_NECKS) if k not in used["neck"]]
            neck = int(free[int(rng.integers(len(free)))])
            hat = rng.choice(
                np.array(["none", "cap", "hardhat", "hood"]), p=[0.55, 0.15, 0.15, 0.15]
            )
            hat = None if hat == "none" else str(hat)
            hair = bool(rng.random() < 0.65)
            arms = str(
                rng.choice(
                    np.array(["none", "raise_one", "raise_both", "reach_one", "reach_both", "box"]),
                    p=[0.45, 0.1, 0.08, 0.14, 0.1, 0.13],
                )
            )
        body = _nearest_unused(pool.body_radii, body_r, used["body"])
        lean = np.zeros(2)
        yaw = rng.uniform(-math.pi, math.pi)
        if rng.random() < 0.5 or posture == "crouch":
            lean_m = rng.uniform(0.0, 0.15 if posture == "crouch" else 0.07)
            lean = lean_m * np.array([math.cos(yaw), math.sin(yaw)])
        return Person(
            xy=np.zeros(2),
            yaw=yaw,
            height=height,
            head=head,
            body=body,
            shoulders=shoulders,
            neck=neck,
            drop=rng.uniform(*anthropometric_range_m("crown_to_shoulder_drop", TRAINING_MARGIN)),
            hat=hat,
            hair=hair,
            arms=arms,
            lean=lean,
            bend=bend,
            head_yaw=0.0 if stand_in else float(rng.normal(0.0, 0.7)),
            head_pitch=0.0 if stand_in else float(np.clip(rng.normal(0.1, 0.2), -0.4, 0.7)),
            head_roll=0.0 if stand_in else float(rng.normal(0.0, 0.12)),
        )

    def _pixel_to_floor_xy(
        self, X_WC: RigidTransform, uv: np.ndarray, z: float
    ) -> np.ndarray | None:
        """The world xy where the ray through pixel uv meets the plane at height z."""
        ray_C = np.linalg.solve(self.K, np.array([uv[0], uv[1], 1.0]))
        ray_W = X_WC.rotation() @ ray_C
        origin = X_WC.translation()
        if ray_W[2] >= -1e-6:
            return None
        s = (z - origin[2]) / ray_W[2]
        return (origin + s * ray_W)[:2]

    def _sample_head_pixel(self, rng: np.random.Generator) -> np.ndarray:
        if rng.random() < 0.15:  # At or beyond a border: cut heads and bodies.
            across = rng.uniform(-70.0, 40.0)
            side = rng.integers(4)
            if side < 2:
                u = across if side == 0 else self.width - 1 - across
                return np.array([u, rng.uniform(0, self.height)])
            v = across if side == 2 else self.height - 1 - across
            return np.array([rng.uniform(0, self.width), v])
        return np.array([rng.uniform(0, self.width), rng.uniform(0, self.height)])

    def _fits(self, person: Person, others: list[Person]) -> bool:
        x, y = person.xy
        if abs(x) > _FLOOR_HALF or abs(y) > _FLOOR_HALF:
            return False
        r = self.pool.body_radii[person.body]
        if abs(x) < _TABLE_HALF_XY[0] + 0.7 * r and abs(y) < _TABLE_HALF_XY[1] + 0.7 * r:
            return False
        w = person.half_width(self.pool)
        for other in others:
            gap = np.linalg.norm(other.xy - person.xy)
            if gap < 0.95 * (w + other.half_width(self.pool)):
                return False
        return True

    def _place_people(self, rng: np.random.Generator, X_WC: RigidTransform) -> tuple[list, bool]:
        """Samples the people; returns them and whether one stands at the robot for occlusion."""
        if rng.random() < 0.1:
            return [], False
        count = int(rng.choice(np.arange(1, _MAX_PEOPLE + 1), p=[0.3, 0.3, 0.2, 0.12, 0.05, 0.03]))
        used = {"head": set(), "body": set(), "shoulders": set(), "neck": set()}
        people: list[Person] = []
        at_robot = rng.random() < 0.15
        group_left = 0
        for index in range(count):
            person = self._sample_person(rng, used)
            placed = False
            for _ in range(25):
                if index == 0 and at_robot:
                    self._put_at_table(rng, person)
                elif group_left > 0 and people:
                    leader = people[-1]
                    side = 1.0 if rng.random() < 0.5 else -1.0
                    lateral = leader.yaw + side * math.pi / 2
                    gap = leader.half_width(self.pool) + person.half_width(self.pool)
                    gap += rng.uniform(0.0, 0.04)
                    person.xy = leader.xy + gap * np.array([math.cos(lateral), math.sin(lateral)])
                    person.yaw = leader.yaw + rng.normal(0.0, 0.3)
                else:
                    head_z = person.head_center(self.pool)[2]
                    xy = self._pixel_to_floor_xy(X_WC, self._sample_head_pixel(rng), head_z)
                    if xy is None:
                        continue
                    person.xy = xy - person.lean
                if self._fits(person, people):
                    placed = True
                    break
            if not placed:
                group_left = 0
                continue
            used["head"].add(person.head)
            used["body"].add(person.body)
            if person.shoulders is not None:
                used["shoulders"].add(person.shoulders)
            if person.neck is not None:
                used["neck"].add(person.neck)
            people.append(person)
            if group_left > 0:
                group_left -= 1
            elif index + 1 < count and rng.random() < 0.4:
                group_left = int(rng.integers(1, 3))
        return people, at_robot and bool(people)

    def _put_at_table(self, rng: np.random.Generator, person: Person) -> None:
        """At a table side, facing the robot, often crouching and leaning in under its arm."""
        r = self.pool.body_radii[person.body] + rng.uniform(0.0, 0.08)
        hx, hy = _TABLE_HALF_XY
        side = rng.integers(4)
        if side < 2:
            xy = np.array([rng.uniform(-hx, hx), (hy + r) * (1 if side else -1)])
        else:
            xy = np.array([(hx + r) * (1 if side == 3 else -1), rng.uniform(-hy, hy)])
        person.xy = xy
        if rng.random() < 0.6:
            person.height = rng.uniform(CROUCHING_HEIGHT[0], 1.2)
        person.yaw = math.atan2(-xy[1], -xy[0]) + rng.normal(0.0, 0.3)
        person.lean = rng.uniform(0.05, 0.18) * np.array(
            [math.cos(person.yaw), math.sin(person.yaw)]
        )

    def _sample_robot(self, rng: np.random.Generator, target_xy: np.ndarray | None) -> None:
        plant, context = self.plant, self.plant_context
        plant.SetPositions(
            context, self.gripper, np.full(2, rng.uniform(0.0, GRIPPER_STROKE_M / 2))
        )
        for _ in range(10):
            mode = rng.random()
            if target_xy is not None:  # Reach out toward (over) the person at the table.
                q = np.array(
                    [
                        0.0,
                        rng.uniform(-0.8, -0.1),
                        rng.uniform(-0.5, 0.6),
                        rng.uniform(-math.pi, math.pi),
                        rng.uniform(-math.pi, math.pi),
                        rng.uniform(-math.pi, math.pi),
                    ]
                )
                plant.SetPositions(context, self.arm, q)
                p = self.tcp.CalcPoseInWorld(context).translation()
                q[0] = math.atan2(target_xy[1], target_xy[0]) - math.atan2(p[1], p[0])
                q[0] += rng.normal(0.0, 0.15)
            elif mode < 0.4:  # Around the routine's home pose.
                q = self.home_q + rng.normal(0.0, 0.35, size=6)
            else:
                q = np.array(
                    [
                        rng.uniform(-math.pi, math.pi),
                        rng.uniform(-math.pi, 0.0),
                        rng.uniform(-2.6, 2.6),
                        rng.uniform(-math.pi, math.pi),
                        rng.uniform(-math.pi, math.pi),
                        rng.uniform(-math.pi, math.pi),
                    ]
                )
            plant.SetPositions(context, self.arm, q)
            low = min(
                self.tcp.CalcPoseInWorld(context).translation()[2],
                self.wrist.CalcPoseInWorld(context).translation()[2],
            )
            if low > _TABLE_TOP_Z + 0.05:
                return

    # ----------------------------------------------------------------------------------------
    # Poses.

    def _crate_poses(self, rng: np.random.Generator, X_WC: RigidTransform, poses: dict) -> None:
        if rng.random() >= 0.3:
            return
        for k in rng.permutation(NUM_CRATES)[: int(rng.integers(1, 3))]:
            size = self.pool.crates[k].size
            xy = self._pixel_to_floor_xy(X_WC, self._sample_head_pixel(rng), 0.0)
            if xy is None:
                continue
            if abs(xy[0]) < _TABLE_HALF_XY[0] + 0.5 and abs(xy[1]) < _TABLE_HALF_XY[1] + 0.5:
                continue
            X = RigidTransform(_rotation_z(rng.uniform(-math.pi, math.pi)), [*xy, size[2] / 2])
            poses[int(k), "crates"] = X

    # ----------------------------------------------------------------------------------------
    # One frame.

    def frame(self, rng: np.random.Generator, keep_labels: bool):
        X_WB = self._sample_camera(rng)
        X_WC = X_WB @ self.X_BC
        people, at_robot = self._place_people(rng, X_WC)
        self._sample_robot(rng, people[0].xy if at_robot else None)
        poses: dict = {}
        arms = list(rng.permutation(NUM_ARMS))
        boxes = list(rng.permutation(NUM_BOXES))
        for person in people:
            person_poses(rng, person, self.pool, poses, arms, boxes)
        self._crate_poses(rng, X_WC, poses)
        return self.render(rng, people, poses, X_WB, keep_labels)

    def render(
        self,
        rng: np.random.Generator,
        people: list[Person],
        poses: dict,
        X_WB: RigidTransform,
        keep_labels: bool,
    ):
        """Renders the posed pool parts (``poses``: (pool index, group) -> world pose; the
        others are parked) from the camera body pose X_WB, with the robot where the plant
        context holds it, and draws the depth noise from ``rng``.

        Returns:
            depth_mm, heads, head_labels, labels (or None), X_WC (see ``generate_frames``).
        """
        X_WC = X_WB @ self.X_BC
        pose_vector = FramePoseVector()
        for group in PeoplePool.GROUPS:
            for index, part in enumerate(getattr(self.pool, group)):
                pose_vector.set_value(part.frame_id, poses.get((index, group), _X_PARKED))
        pose_vector.set_value(self.pool.mount, X_WB)
        self.scene_graph.get_source_pose_port(self.pool.source_id).FixValue(
            self.scene_graph_context, pose_vector
        )
        depth = self.sensor.depth_image_32F_output_port().Eval(self.sensor_context).data[:, :, 0]
        labels = self.sensor.label_image_output_port().Eval(self.sensor_context).data[:, :, 0]
        depth, labels = depth.copy(), labels.copy()
        self._add_floor(X_WC, depth, labels)
        noise = self.noise
        if self.noise_variety:
            noise = sample_depth_noise(rng, self.noise)
            if rng.random() < SHADOW_SHARE:
                side = 1 if rng.random() < 0.5 else -1
                shadow = projector_shadow(
                    depth, focal_px=self.focal_px, baseline_m=noise.baseline, side=side
                )
                depth[shadow] = np.inf
        depth_mm = apply_kinect_noise(depth, noise=noise, focal_px=self.focal_px, rng=rng)
        heads, head_labels = self._ground_truth(people, X_WC, labels)
        return depth_mm, heads, head_labels, (labels if keep_labels else None), X_WC

    def _ground_truth(self, people: list[Person], X_WC: RigidTransform, labels: np.ndarray):
        if not people:
            return np.zeros((0, 4)), np.zeros(0, dtype=np.int64)
        pool = self.pool
        head_ids = np.array([p.head for p in people])
        centers = np.array([p.head_center(pool) for p in people])
        radii = pool.head_radii[head_ids]
        uv = project_points(self.K, X_WC, centers)
        p_C = (centers - X_WC.translation()) @ X_WC.rotation().matrix()
        focal = math.sqrt(self.K[0, 0] * self.K[1, 1])
        distance = np.linalg.norm(p_C, axis=1)
        sin_alpha = radii / distance
        cos_theta = p_C[:, 2] / distance
        denominator = np.maximum(cos_theta**2 - sin_alpha**2, 1e-9)
        minor = focal * sin_alpha / np.sqrt(denominator)
        major = focal * sin_alpha * np.sqrt(1 - sin_alpha**2) / denominator
        radius_px = np.sqrt(minor * major)
        # Hats and hair widen the head seen from above.
        widen = np.array(
            [HAT_WIDENING.get(p.hat, 1.04 if p.hair else 1.0) for p in people], dtype=float
        )
        lab = labels.reshape(-1)
        in_range = (lab >= FIRST_HEAD_LABEL) & (lab < FIRST_HEAD_LABEL + NUM_HEADS)
        counts = np.bincount(lab[in_range] - FIRST_HEAD_LABEL, minlength=NUM_HEADS)
        visible = counts[head_ids] / (math.pi * (radius_px * widen) ** 2)
        heads = np.column_stack([uv, radius_px, np.clip(visible, 0.0, 1.0)])
        return heads, (FIRST_HEAD_LABEL + head_ids).astype(np.int64)


def _nearest_unused(values: np.ndarray, target, used: set) -> int:
    """The index of the pool entry nearest to ``target`` (a value, or a row of ``values``)."""
    values = np.asarray(values, dtype=float)
    distance = np.abs(values - target)
    if distance.ndim > 1:
        distance = np.linalg.norm(distance, axis=1)
    order = np.argsort(distance, kind="stable")
    for index in order:
        if int(index) not in used:
            return int(index)
    raise ValueError(f"no unused pool entry left for target={target!r}")
