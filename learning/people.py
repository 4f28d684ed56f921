"""The pool of people geometries that the scene generator (`barrierless.learning.scenes`) poses.

Changing shapes or registering geometry per frame is slow, so the people are built once from a
fixed pool: head spheres of NUM_HEADS radii, each with its own helmet, cap and visor, body
cylinders, shoulder ellipsoids, arms, boxes and floor crates, all as low-poly meshes. The render
labels of the parts are defined here (see the module docstring of `barrierless.learning.scenes`).
"""

from __future__ import annotations

import dataclasses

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
    Sphere,
)
from pydrake.math import RigidTransform

from barrierless.systems.low_poly import low_poly_shape

# Render labels of the people parts (the plant's bodies keep theirs, < 100).
FIRST_BODY_LABEL = 100
FIRST_HEAD_LABEL = 200
ACCESSORY_LABEL = 300
CLUTTER_LABEL = 301

# Ranges of the people (metres).
BODY_RADIUS = (0.17, 0.26)
HEAD_RADIUS = (0.085, 0.12)

# The pool.
NUM_HEADS = 12
NUM_BODIES = 12
NUM_SHOULDERS = 6
NUM_ARMS = 12
NUM_BOXES = 4
NUM_CRATES = 4
BODY_LENGTH = 1.9

SKIN = Rgba(0.8, 0.6, 0.5, 1.0)


@dataclasses.dataclass
class PoolPart:
    """One pool geometry, on its own frame."""

    frame_id: object
    size: tuple[float, ...]


@dataclasses.dataclass
class Person:
    """One sampled person (world frame, metres)."""

    xy: np.ndarray
    yaw: float
    height: float
    head: int
    body: int
    shoulders: int | None
    hat: str | None
    arms: str
    lean: np.ndarray

    def head_center(self, pool: PeoplePool) -> np.ndarray:
        r = pool.head_radii[self.head]
        return np.array([*(self.xy + self.lean), self.height - r])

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
        self.head_radii = np.linspace(*HEAD_RADIUS, NUM_HEADS)
        self.body_radii = np.linspace(*BODY_RADIUS, NUM_BODIES)
        self.heads, self.helmets, self.caps, self.visors = [], [], [], []
        for j, r in enumerate(self.head_radii):
            label = FIRST_HEAD_LABEL + j
            self.heads.append(self._add(f"head_{j}", Sphere(r), (r,), label))
            helmet = (1.3 * r, 1.2 * r, 0.75 * r)
            self.helmets.append(self._add(f"helmet_{j}", Ellipsoid(*helmet), helmet, label))
            cap = (1.03 * r, 0.5 * r)
            self.caps.append(self._add(f"cap_{j}", Cylinder(*cap), cap, label))
            visor = (0.10, 1.4 * r, 0.012)
            self.visors.append(self._add(f"visor_{j}", Box(*visor), visor, label))
        self.bodies = [
            self._add(f"body_{j}", Cylinder(r, BODY_LENGTH), (r, BODY_LENGTH), FIRST_BODY_LABEL + j)
            for j, r in enumerate(self.body_radii)
        ]
        self.shoulders = []
        for k, a in enumerate(np.linspace(0.20, 0.27, NUM_SHOULDERS)):
            size = (a, 0.55 * a, 0.09)
            label = FIRST_BODY_LABEL + NUM_BODIES + k
            self.shoulders.append(self._add(f"shoulders_{k}", Ellipsoid(*size), size, label))
        self.arms = []
        for k in range(NUM_ARMS):
            size = (0.045 + 0.01 * (k % 3) / 2, 0.62 + 0.1 * (k % 4) / 3)
            self.arms.append(self._add(f"arm_{k}", Cylinder(*size), size, ACCESSORY_LABEL))
        box_sizes = [(0.30, 0.40, 0.25), (0.35, 0.45, 0.30), (0.25, 0.35, 0.20)]
        self.boxes = [
            self._add(f"box_{k}", Box(*box_sizes[k % 3]), box_sizes[k % 3], ACCESSORY_LABEL)
            for k in range(NUM_BOXES)
        ]
        crate_sizes = [(0.6, 0.4, 0.45), (0.5, 0.5, 0.9), (0.4, 0.3, 0.3), (1.0, 0.6, 0.7)]
        self.crates = [
            self._add(f"crate_{k}", Box(*crate_sizes[k % 4]), crate_sizes[k % 4], CLUTTER_LABEL)
            for k in range(NUM_CRATES)
        ]
        self.mount = scene_graph.RegisterFrame(self.source_id, GeometryFrame("camera_mount"))
        self.all_parts = (
            self.heads
            + self.helmets
            + self.caps
            + self.visors
            + self.bodies
            + self.shoulders
            + self.arms
            + self.boxes
            + self.crates
        )

    def _add(self, name: str, shape, size: tuple[float, ...], label: int) -> PoolPart:
        frame_id = self._scene_graph.RegisterFrame(self.source_id, GeometryFrame(name))
        instance = GeometryInstance(RigidTransform(), low_poly_shape(shape) or shape, name)
        perception = PerceptionProperties()
        perception.AddProperty("label", "id", RenderLabel(int(label)))
        perception.AddProperty("phong", "diffuse", SKIN)
        instance.set_perception_properties(perception)
        self._scene_graph.RegisterGeometry(self.source_id, frame_id, instance)
        return PoolPart(frame_id=frame_id, size=tuple(float(s) for s in size))
