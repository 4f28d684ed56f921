"""Triangle meshes of the held-out family, built from stacks of superelliptic rings.

One primitive, :func:`ring_stack`: rings of ``sides`` vertices at heights ``z`` of a local frame,
each a superellipse ``|x / rx|^e + |y / ry|^e = 1`` centred at ``(cx, 0)``, joined into a closed
surface with a fan at each end. Heads, torsos, limbs, hats, boxes and clutter are all stacks
moved into place by 4x4 transforms; :class:`MeshBuilder` gathers them into one mesh and writes it
as an in-memory OBJ (vertex normals averaged from the faces).
"""

from __future__ import annotations

import numpy as np
from pydrake.common import MemoryFile
from pydrake.geometry import InMemoryMesh, Mesh


def ring_stack(
    z: np.ndarray,
    rx: np.ndarray,
    ry: np.ndarray,
    *,
    cx: np.ndarray | None = None,
    exponent: float = 2.0,
    sides: int = 20,
) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n * sides + 2, 3) and triangles of a closed stack of superelliptic rings.

    Args:
        z: Ring heights, increasing (n >= 2).
        rx: Ring half-widths along x (> 0).
        ry: Ring half-widths along y (> 0).
        cx: Ring centres along x (default 0).
        exponent: Superellipse exponent (2: ellipses; larger: squarer rings).
        sides: Vertices per ring.
    """
    z = np.asarray(z, dtype=float)
    n = len(z)
    cx = np.zeros(n) if cx is None else np.asarray(cx, dtype=float)
    t = 2 * np.pi * np.arange(sides) / sides
    c, s = np.cos(t), np.sin(t)
    power = 2.0 / exponent
    ux = np.sign(c) * np.abs(c) ** power
    uy = np.sign(s) * np.abs(s) ** power
    x = cx[:, None] + np.asarray(rx, dtype=float)[:, None] * ux[None, :]
    y = np.asarray(ry, dtype=float)[:, None] * uy[None, :]
    rings = np.stack([x, y, np.repeat(z[:, None], sides, axis=1)], axis=-1).reshape(-1, 3)
    bottom = [cx[0], 0.0, z[0]]
    top = [cx[-1], 0.0, z[-1]]
    vertices = np.vstack([rings, [bottom, top]])
    k = np.arange(sides)
    k1 = (k + 1) % sides
    faces = []
    for ring in range(n - 1):
        a, b = ring * sides + k, ring * sides + k1
        faces += [np.column_stack([a, b, b + sides]), np.column_stack([a, b + sides, a + sides])]
    faces.append(np.column_stack([np.full(sides, n * sides), k1, k]))
    last = (n - 1) * sides
    faces.append(np.column_stack([np.full(sides, n * sides + 1), last + k, last + k1]))
    return vertices, np.vstack(faces)


def profile_stack(
    half_height: float,
    rx: float,
    ry: float,
    *,
    fullness: float = 0.7,
    exponent: float = 2.0,
    levels: int = 10,
    sides: int = 20,
    cx_slope: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """A closed blob centred at the origin: rings at ``z = h sin(phi)`` of half-widths
    ``r cos(phi)^fullness`` (1: an ellipsoid; smaller: fuller, flatter-topped)."""
    phi = np.linspace(-np.pi / 2, np.pi / 2, levels + 2)[1:-1]
    shape = np.cos(phi) ** fullness
    z = half_height * np.sin(phi)
    return ring_stack(z, rx * shape, ry * shape, cx=cx_slope * z, exponent=exponent, sides=sides)


def tube(
    p0: np.ndarray, p1: np.ndarray, r0: float, r1: float, *, sides: int = 12
) -> tuple[np.ndarray, np.ndarray]:
    """A tapered, round-ended tube from p0 to p1 (radii r0, r1), in the frame of p0 and p1."""
    p0, p1 = np.asarray(p0, dtype=float), np.asarray(p1, dtype=float)
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    u = np.array([0.0, 0.0, 1.0]) if length < 1e-9 else axis / length
    # Rounded ends: quarter circles of the end radii.
    ends = np.linspace(0.0, np.pi / 2, 4)
    z = np.concatenate([-r0 * np.cos(ends), length + r1 * np.sin(ends)])
    r = np.concatenate([r0 * np.sin(ends), r1 * np.cos(ends)])
    r = np.maximum(r, 1e-3)
    vertices, faces = ring_stack(z, r, r, sides=sides)
    return transform(vertices, frame_along(u, p0)), faces


def frame_along(axis: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """A 4x4 transform whose z axis is ``axis`` (unit) and whose origin is ``origin``."""
    z = np.asarray(axis, dtype=float)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, origin
    return T


def pose(yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0, p=(0.0, 0.0, 0.0)) -> np.ndarray:
    """A 4x4 transform: rotation Rz(yaw) Ry(pitch) Rx(roll), then translation p."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    T = np.eye(4)
    T[:3, :3] = Rz @ Ry @ Rx
    T[:3, 3] = p
    return T


def transform(vertices: np.ndarray, T: np.ndarray) -> np.ndarray:
    return vertices @ T[:3, :3].T + T[:3, 3]


class MeshBuilder:
    """Collects stacks into one triangle mesh."""

    def __init__(self):
        self._vertices: list[np.ndarray] = []
        self._faces: list[np.ndarray] = []
        self._count = 0

    def add(self, part: tuple[np.ndarray, np.ndarray], T: np.ndarray | None = None) -> None:
        vertices, faces = part
        if T is not None:
            vertices = transform(vertices, T)
        self._vertices.append(vertices)
        self._faces.append(faces + self._count)
        self._count += len(vertices)

    def __bool__(self) -> bool:
        return self._count > 0

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.vstack(self._vertices), np.vstack(self._faces)

    def mesh(self, name: str) -> Mesh:
        """The mesh as a Drake Mesh (an in-memory OBJ)."""
        vertices, faces = self.arrays()
        return Mesh(InMemoryMesh(mesh_file=MemoryFile(obj_text(vertices, faces), ".obj", name)))


def obj_text(vertices: np.ndarray, faces: np.ndarray) -> str:
    """Wavefront OBJ text of a triangle mesh with area-weighted vertex normals."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    face_normals = np.cross(b - a, c - a)
    normals = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(normals, faces[:, k], face_normals)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.where(length > 1e-12, normals / np.maximum(length, 1e-12), [0.0, 0.0, 1.0])
    lines = [f"v {x:.5f} {y:.5f} {z:.5f}" for x, y, z in vertices]
    lines += [f"vn {x:.4f} {y:.4f} {z:.4f}" for x, y, z in normals]
    lines += ["f {0}//{0} {1}//{1} {2}//{2}".format(*f) for f in (faces + 1).tolist()]
    return "\n".join(lines) + "\n"
