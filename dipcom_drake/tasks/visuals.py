"""Geometry that shows task state to the cameras and Meshcat (never to contact)."""

from __future__ import annotations

import numpy as np
from pydrake.common import MemoryFile
from pydrake.geometry import (Box, GeometryInstance, IllustrationProperties, InMemoryMesh, Mesh,
                              PerceptionProperties, Rgba)
from pydrake.math import RigidTransform


def _visual(instance: GeometryInstance, rgb) -> GeometryInstance:
    """`instance` with illustration and perception roles only, in colour `rgb`."""
    color = Rgba(*rgb, 1.0)
    perception = PerceptionProperties()
    perception.AddProperty("phong", "diffuse", color)
    instance.set_perception_properties(perception)
    illustration = IllustrationProperties()
    illustration.AddProperty("phong", "diffuse", color)
    instance.set_illustration_properties(illustration)
    return instance


def colored_box(X_WB, size, name: str, rgb) -> GeometryInstance:
    """A box with illustration and perception roles only, in colour `rgb`."""
    return _visual(GeometryInstance(X_WB, Box(*size), name), rgb)


# The 6 faces of a unit box as corner indices (corner bit 0: +x, bit 1: +y, bit 2: +z) with
# their outward normals (the corners ordered counter-clockwise seen from outside below).
_BOX_FACES = (((0, 2, 6, 4), (-1.0, 0.0, 0.0)), ((1, 5, 7, 3), (1.0, 0.0, 0.0)),
              ((0, 4, 5, 1), (0.0, -1.0, 0.0)), ((2, 3, 7, 6), (0.0, 1.0, 0.0)),
              ((0, 1, 3, 2), (0.0, 0.0, -1.0)), ((4, 6, 7, 5), (0.0, 0.0, 1.0)))
_CORNERS = np.array([[(i >> 0) & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)],
                    dtype=float) - 0.5


def _outward(quad, normal):
    a, b, c = (_CORNERS[i] for i in quad[:3])
    return quad if np.cross(b - a, c - a) @ np.asarray(normal) > 0 else quad[::-1]


_BOX_FACES = tuple((_outward(quad, n), n) for quad, n in _BOX_FACES)


def boxes_obj(boxes) -> str:
    """OBJ text of boxes [(X_WB RigidTransform, (sx, sy, sz)), ...] as one mesh in W (flat
    normals; Drake's renderers need normals)."""
    vertices, normals, faces = [], [], []
    for X_WB, size in boxes:
        R = X_WB.rotation().matrix()
        p = X_WB.translation()
        base = len(vertices)
        vertices.extend((_CORNERS * np.asarray(size, dtype=float)) @ R.T + p)
        for quad, n in _BOX_FACES:
            normals.append(R @ np.asarray(n))
            k = len(normals)
            a, b, c, d = (base + i + 1 for i in quad)
            faces.append(f"f {a}//{k} {b}//{k} {c}//{k}")
            faces.append(f"f {a}//{k} {c}//{k} {d}//{k}")
    lines = [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in vertices]
    lines += [f"vn {x:.6f} {y:.6f} {z:.6f}" for x, y, z in normals]
    return "\n".join(lines + faces) + "\n"


def colored_boxes(boxes, name: str, rgb) -> GeometryInstance:
    """Boxes [(X_WB, size), ...] of one colour as ONE geometry (an in-memory mesh in W),
    with illustration and perception roles only.

    A renderer pays per geometry: 264 pencil-mark boxes took the 96x96 front camera about
    20 ms per frame, the same boxes as one mesh per grey level a few ms."""
    mesh = Mesh(InMemoryMesh(mesh_file=MemoryFile(boxes_obj(boxes), ".obj", name)))
    return _visual(GeometryInstance(RigidTransform(), mesh, name), rgb)
