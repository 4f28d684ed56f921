"""Low-poly perception geometry: triangle meshes standing in for curved shapes in the renderer.

RenderEngineVtk tessellates spheres, ellipsoids, cylinders and capsules finely; on the
software renderer here each one in view costs about 0.5-0.7 ms per image. Meshes of a few
hundred triangles render for ~0.15 ms plus their fill and differ from the true surface by
under 2 % of the radius (2 mm on a head), far below the Kinect's noise.
:func:`simplify_perception_geometry` swaps them in for a SceneGraph's perception role.
"""

from __future__ import annotations

import numpy as np
from pydrake.common import MemoryFile
from pydrake.geometry import (
    Capsule,
    Cylinder,
    Ellipsoid,
    GeometryInstance,
    InMemoryMesh,
    Mesh,
    PerceptionProperties,
    Role,
    SceneGraph,
    Shape,
    Sphere,
)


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
