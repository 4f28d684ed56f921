"""The pool of people geometries that the training scene generator (`barrierless.learning.scenes`)
poses, and the anthropometric ranges they are drawn from.

Changing shapes or registering geometry per frame is slow, so the people are built once from a
fixed pool: ellipsoidal heads of NUM_HEADS sizes, each with its own hair volume, cap (dome and
visor), hard hat (dome and brim) and hood; necks, torso cylinders, shoulder ellipsoids, arms,
boxes and floor crates, all as low-poly meshes. :func:`person_poses` poses one :class:`Person`
(standing, crouching or bending, the head at any yaw). The render labels of the parts are
defined here (see the module docstring of `barrierless.learning.scenes`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.geometry import (
    Box,
    Cylinder,
    Ellipsoid,
    GeometryFrame,
    GeometryInstance,
    PerceptionProperties,
    RenderLabel,
    Rgba,
)
from pydrake.math import RigidTransform, RotationMatrix

from barrierless.systems.low_poly import low_poly_shape

# Render labels of the people parts (the plant's bodies keep theirs, < 100).
FIRST_BODY_LABEL = 100
FIRST_HEAD_LABEL = 200
ACCESSORY_LABEL = 300
CLUTTER_LABEL = 301

ANTHROPOMETRY_SOURCE = (
    "ANSUR II (Gordon et al. 2014, '2012 Anthropometric Survey of U.S. Army Personnel', "
    "NATICK/TR-15/007): 5th percentile of the women to 95th percentile of the men, rounded to "
    "5 mm; crown-to-shoulder drop = stature - acromial height (means of both, +-1.645 SD of the "
    "difference taken as ~25 mm); head height = menton to vertex (DIN 33402-2 order)"
)
ANTHROPOMETRY_MM: dict[str, tuple[float, float]] = {
    # measure: (5th percentile, 95th percentile), millimetres, adults of both sexes.
    "stature": (1525.0, 1870.0),
    "head_breadth": (140.0, 165.0),
    "head_length": (175.0, 210.0),
    "head_height": (210.0, 250.0),
    "crown_to_shoulder_drop": (255.0, 345.0),
    "shoulder_breadth_bideltoid": (395.0, 555.0),
    "chest_depth": (215.0, 290.0),
    "neck_breadth": (95.0, 135.0),
}
"""The adult ranges the training bodies are drawn from (see ANTHROPOMETRY_SOURCE). The
training family samples each measure over this range widened by TRAINING_MARGIN on each side,
so that the extremes lie inside what the detector was trained on."""
TRAINING_MARGIN = 0.05


def anthropometric_range_m(name: str, margin: float = 0.0) -> tuple[float, float]:
    """The 5th-95th percentile range of a measure in metres, widened by ``margin`` of its span
    on each side."""
    lo, hi = ANTHROPOMETRY_MM[name]
    span = hi - lo
    return ((lo - margin * span) / 1000.0, (hi + margin * span) / 1000.0)


# Round heads: the cell's own stand-in operators (systems/operators.py) have sphere heads of
# 0.10-0.12 m; the detector must keep finding them.
ROUND_HEAD_RADII = (0.095, 0.105, 0.115, 0.12)
NUM_ANTHROPOMETRIC_HEADS = 12
NUM_HEADS = NUM_ANTHROPOMETRIC_HEADS + len(ROUND_HEAD_RADII)
NUM_BODIES = 16
NUM_SHOULDERS = 12
NUM_NECKS = 6
NUM_ARMS = 12
NUM_BOXES = 4
NUM_CRATES = 4
BODY_LENGTH = 1.9
BODY_RADIUS = (0.11, 0.26)
"""Torso cylinder radii, m: about half the chest depth under shoulders (0.11-0.16), or the whole
width of a cell stand-in (a sphere head on a cylinder, as `systems/operators.py` draws them;
0.17-0.26)."""

SKIN = Rgba(0.8, 0.6, 0.5, 1.0)


def head_semi_axes() -> np.ndarray:
    """(NUM_HEADS, 3) semi-axes (half length along the face, half breadth, half height), m.

    Head 0 is every measure at its 5th percentile, head NUM_ANTHROPOMETRIC_HEADS - 1 every
    measure at its 95th; the ones between mix small and large lengths and breadths (a
    deterministic scatter over the training ranges); the last ones are round (spheres).
    """
    length = anthropometric_range_m("head_length", TRAINING_MARGIN)
    breadth = anthropometric_range_m("head_breadth", TRAINING_MARGIN)
    height = anthropometric_range_m("head_height", TRAINING_MARGIN)
    p5 = np.array([ANTHROPOMETRY_MM[k][0] for k in ("head_length", "head_breadth", "head_height")])
    p95 = np.array([ANTHROPOMETRY_MM[k][1] for k in ("head_length", "head_breadth", "head_height")])
    rows = [p5 / 2000.0]
    n_inner = NUM_ANTHROPOMETRIC_HEADS - 2
    golden = (math.sqrt(5) - 1) / 2
    for k in range(n_inner):
        s, t = (k + 0.5) / n_inner, (0.3 + k * golden) % 1.0
        rows.append(
            [
                (length[0] + s * (length[1] - length[0])) / 2,
                (breadth[0] + t * (breadth[1] - breadth[0])) / 2,
                (height[0] + (0.5 * s + 0.5 * t) * (height[1] - height[0])) / 2,
            ]
        )
    rows.append(p95 / 2000.0)
    rows += [[r, r, r] for r in ROUND_HEAD_RADII]
    return np.array(rows, dtype=float)


@dataclasses.dataclass
class PoolPart:
    """One pool geometry, on its own frame; ``offset`` is its pose in its owner's frame."""

    frame_id: object
    size: tuple[float, ...]
    offset: RigidTransform = dataclasses.field(default_factory=RigidTransform)


@dataclasses.dataclass
class Person:
    """One sampled person (world frame, metres).

    ``height`` is the top of the skull above the floor (crouching people are lower); the hat or
    hair adds to it. ``bend`` pitches the upper body forward about the hip; ``head_yaw``,
    ``head_pitch`` and ``head_roll`` turn the head relative to the upper body; ``lean`` moves the
    upper body horizontally.
    """

    xy: np.ndarray
    yaw: float
    height: float
    head: int
    body: int
    shoulders: int | None
    neck: int | None
    drop: float
    hat: str | None
    hair: bool
    arms: str
    lean: np.ndarray
    bend: float = 0.0
    head_yaw: float = 0.0
    head_pitch: float = 0.0
    head_roll: float = 0.0

    def upper_body(self, pool: PeoplePool) -> tuple[RigidTransform, float]:
        """The pose of the upright upper body's frame (x forward, z up, origin on the floor
        under the body axis, then bent about the hip) and the hip height."""
        hip_z = 0.5 * self.height
        R = RotationMatrix.MakeZRotation(self.yaw) @ RotationMatrix.MakeYRotation(self.bend)
        p_hip = np.array([*(self.xy + self.lean), hip_z])
        return RigidTransform(R, p_hip) @ RigidTransform([0.0, 0.0, -hip_z]), hip_z

    def head_pose(self, pool: PeoplePool) -> RigidTransform:
        """The head ellipsoid's pose (its centre and axes) in the world."""
        a, b, c = pool.head_axes[self.head]
        X_WU, _ = self.upper_body(pool)
        R_head = (
            RotationMatrix.MakeZRotation(self.head_yaw)
            @ RotationMatrix.MakeYRotation(self.head_pitch)
            @ RotationMatrix.MakeXRotation(self.head_roll)
        )
        return X_WU @ RigidTransform(R_head, [0.2 * a, 0.0, self.height - c])

    def head_center(self, pool: PeoplePool) -> np.ndarray:
        return self.head_pose(pool).translation()

    def half_width(self, pool: PeoplePool) -> float:
        width = pool.body_radii[self.body]
        if self.shoulders is not None:
            width = max(width, pool.shoulders[self.shoulders].size[0])
        return width


class PeoplePool:
    """The people geometries, registered once with the SceneGraph."""

    def __init__(self, scene_graph):
        self.source_id = scene_graph.RegisterSource("scene_people")
        self._scene_graph = scene_graph
        self.head_axes = head_semi_axes()
        self.head_radii = np.sqrt(self.head_axes[:, 0] * self.head_axes[:, 1])
        self.body_radii = np.linspace(*BODY_RADIUS, NUM_BODIES)
        self.heads, self.hair, self.caps, self.visors = [], [], [], []
        self.hardhats, self.brims, self.hoods = [], [], []
        for j, (a, b, c) in enumerate(self.head_axes):
            label = FIRST_HEAD_LABEL + j
            self.heads.append(self._add(f"head_{j}", (a, b, c), label))
            volume = 0.006 + 0.034 * ((j * 0.618034) % 1.0)  # hair 6-40 mm thick on top
            hair = (a + 0.6 * volume, b + 0.6 * volume, 0.72 * c + volume)
            self.hair.append(self._add(f"hair_{j}", hair, label, [-0.1 * a, 0, 0.28 * c]))
            cap = (1.05 * a, 1.06 * b, 0.55 * c)
            self.caps.append(self._add(f"cap_{j}", cap, label, [0, 0, 0.5 * c]))
            visor = (0.09, 1.4 * b, 0.012)
            self.visors.append(
                self._add(f"visor_{j}", visor, label, [a + 0.035, 0, 0.42 * c], box=True)
            )
            hardhat = (1.22 * a, 1.28 * b, 0.62 * c)
            self.hardhats.append(self._add(f"hardhat_{j}", hardhat, label, [0, 0, 0.5 * c]))
            brim = (1.45 * a, 1.42 * b, 0.015)
            self.brims.append(self._add(f"brim_{j}", brim, label, [0.05 * a, 0, 0.42 * c]))
            hood = (1.28 * a, 1.3 * b, 1.12 * c)
            self.hoods.append(self._add(f"hood_{j}", hood, label, [-0.22 * a, 0, 0.08 * c]))
        self.bodies = [
            self._add(f"body_{j}", (r, BODY_LENGTH), FIRST_BODY_LABEL + j, cylinder=True)
            for j, r in enumerate(self.body_radii)
        ]
        shoulder_m = anthropometric_range_m("shoulder_breadth_bideltoid", TRAINING_MARGIN)
        depth_m = anthropometric_range_m("chest_depth", TRAINING_MARGIN)
        self.shoulders = []
        for k, t in enumerate(np.linspace(0.0, 1.0, NUM_SHOULDERS)):
            width = shoulder_m[0] + t * (shoulder_m[1] - shoulder_m[0])
            depth = depth_m[0] + ((0.37 + 0.618 * k) % 1.0) * (depth_m[1] - depth_m[0])
            size = (width / 2, depth / 2 + 0.01, 0.085)
            label = FIRST_BODY_LABEL + NUM_BODIES + k
            self.shoulders.append(self._add(f"shoulders_{k}", size, label))
        neck_m = anthropometric_range_m("neck_breadth", TRAINING_MARGIN)
        self.necks = [
            self._add(
                f"neck_{k}",
                (r / 2, 0.24),
                FIRST_BODY_LABEL + NUM_BODIES + NUM_SHOULDERS + k,
                cylinder=True,
            )
            for k, r in enumerate(np.linspace(*neck_m, NUM_NECKS))
        ]
        self.arms = []
        for k in range(NUM_ARMS):
            size = (0.045 + 0.01 * (k % 3) / 2, 0.62 + 0.1 * (k % 4) / 3)
            self.arms.append(self._add(f"arm_{k}", size, ACCESSORY_LABEL, cylinder=True))
        box_sizes = [(0.30, 0.40, 0.25), (0.35, 0.45, 0.30), (0.25, 0.35, 0.20)]
        self.boxes = [
            self._add(f"box_{k}", box_sizes[k % 3], ACCESSORY_LABEL, box=True)
            for k in range(NUM_BOXES)
        ]
        crate_sizes = [(0.6, 0.4, 0.45), (0.5, 0.5, 0.9), (0.4, 0.3, 0.3), (1.0, 0.6, 0.7)]
        self.crates = [
            self._add(f"crate_{k}", crate_sizes[k % 4], CLUTTER_LABEL, box=True)
            for k in range(NUM_CRATES)
        ]
        self.mount = scene_graph.RegisterFrame(self.source_id, GeometryFrame("camera_mount"))

    GROUPS = (
        "heads",
        "hair",
        "caps",
        "visors",
        "hardhats",
        "brims",
        "hoods",
        "bodies",
        "shoulders",
        "necks",
        "arms",
        "boxes",
        "crates",
    )

    def _add(
        self,
        name: str,
        size,
        label: int,
        offset=(0.0, 0.0, 0.0),
        *,
        box: bool = False,
        cylinder: bool = False,
    ) -> PoolPart:
        if box:
            shape = Box(*size)
        elif cylinder:
            shape = Cylinder(*size)
        else:
            shape = Ellipsoid(*size)
        frame_id = self._scene_graph.RegisterFrame(self.source_id, GeometryFrame(name))
        instance = GeometryInstance(RigidTransform(), low_poly_shape(shape) or shape, name)
        perception = PerceptionProperties()
        perception.AddProperty("label", "id", RenderLabel(int(label)))
        perception.AddProperty("phong", "diffuse", SKIN)
        instance.set_perception_properties(perception)
        self._scene_graph.RegisterGeometry(self.source_id, frame_id, instance)
        return PoolPart(
            frame_id=frame_id,
            size=tuple(float(s) for s in size),
            offset=RigidTransform(np.asarray(offset, dtype=float)),
        )


def _along(direction: np.ndarray) -> RotationMatrix:
    """A rotation whose z axis points along ``direction``."""
    return RotationMatrix.MakeFromOneVector(direction, 2)


# Head accessories: the pool groups posed with the head for each hat (hair goes with none/hood).
_HAT_PARTS = {None: (), "cap": ("caps", "visors"), "hardhat": ("hardhats", "brims")}
_HAT_PARTS["hood"] = ("hoods",)
HAT_WIDENING = {"hardhat": 1.35, "hood": 1.28, "cap": 1.06}
"""How much wider than the head (equivalent radius) each hat looks from above."""


def person_poses(
    rng: np.random.Generator,
    person: Person,
    pool: PeoplePool,
    poses: dict,
    arms: list,
    boxes: list,
) -> None:
    """Adds the world poses of a person's parts to ``poses`` (keys: (pool index, group)),
    drawing the arms' directions from ``rng`` and their geometries from ``arms`` / ``boxes``."""
    X_WH = person.head_pose(pool)
    poses[person.head, "heads"] = X_WH
    groups = list(_HAT_PARTS[person.hat])
    if person.hair and person.hat in (None, "hood"):
        groups.append("hair")
    for group in groups:
        part = getattr(pool, group)[person.head]
        poses[person.head, group] = X_WH @ part.offset
    X_WU, _ = person.upper_body(pool)
    a, b, c = pool.head_axes[person.head]
    if person.shoulders is None:  # A cell stand-in: the cylinder ends under the head.
        half_width = pool.body_radii[person.body]
        shoulder_z = person.height - 2 * c
    else:
        half_width = pool.shoulders[person.shoulders].size[0]
        shoulder_z = person.height - person.drop - 0.03
        # The shoulders' width (the ellipsoid's x axis) lies across the body.
        poses[person.shoulders, "shoulders"] = X_WU @ RigidTransform(
            RotationMatrix.MakeZRotation(math.pi / 2), [0.0, 0.0, shoulder_z]
        )
    if person.neck is not None:  # From inside the shoulders up into the head.
        neck_length = pool.necks[person.neck].size[1]
        poses[person.neck, "necks"] = X_WU @ RigidTransform(
            [0.0, 0.0, person.height - c - 0.5 * neck_length + 0.02]
        )
    # Torso: a long cylinder along the bent axis whose top is the shoulders' centre.
    R_WU = X_WU.rotation()
    axis = R_WU.col(2)
    top = X_WU @ np.array([0.0, 0.0, shoulder_z])
    poses[person.body, "bodies"] = RigidTransform(R_WU, top - 0.5 * BODY_LENGTH * axis)
    if person.arms == "none" or len(arms) < 2:
        return
    forward = np.array([math.cos(person.yaw), math.sin(person.yaw), 0.0])
    lateral = np.array([-math.sin(person.yaw), math.cos(person.yaw), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    box_index = boxes.pop() if person.arms == "box" and boxes else None
    sides = [1.0, -1.0]
    if person.arms in ("raise_one", "reach_one"):
        sides = [sides[int(rng.integers(2))]]
    elevation, length, shoulder = 0.0, 0.6, top
    for side in sides:
        arm = arms.pop()
        radius, length = pool.arms[arm].size
        if person.arms.startswith("raise"):
            elevation = rng.uniform(math.radians(45), math.radians(88))
            azimuth = rng.uniform(math.radians(-45), math.radians(60))
        elif person.arms.startswith("reach"):
            elevation = rng.uniform(math.radians(-30), math.radians(25))
            azimuth = rng.uniform(math.radians(-25), math.radians(40))
        else:
            elevation = rng.uniform(math.radians(-40), math.radians(-15))
            azimuth = rng.uniform(math.radians(-12), math.radians(0))
        horizontal = math.cos(azimuth) * forward + math.sin(azimuth) * side * lateral
        direction = math.cos(elevation) * horizontal + math.sin(elevation) * up
        shoulder = X_WU @ np.array([0.0, side * (half_width - radius - 0.02), shoulder_z])
        poses[arm, "arms"] = RigidTransform(_along(direction), shoulder + 0.5 * length * direction)
    if box_index is not None:
        size = pool.boxes[box_index].size
        hand_z = shoulder[2] + math.sin(elevation) * length
        reach = math.cos(elevation) * length
        base = np.array([*(person.xy + person.lean), 0.0])
        p_box = base + max(half_width + size[0] / 2, reach) * forward + hand_z * up
        poses[box_index, "boxes"] = RigidTransform(RotationMatrix.MakeZRotation(person.yaw), p_box)
