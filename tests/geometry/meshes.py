"""Small STL meshes for the geometry tests, written with numpy-stl (binary unless asked)."""

from __future__ import annotations

import math

import numpy as np


def write_stl(path, triangles, ascii=False) -> str:
    from stl import Mode
    from stl import mesh as stl_mesh

    tri = np.asarray(triangles, dtype=np.float64).reshape(-1, 3, 3)
    m = stl_mesh.Mesh(np.zeros(tri.shape[0], dtype=stl_mesh.Mesh.dtype))
    m.vectors[:] = tri
    with np.errstate(invalid="ignore"):     # the normals of a non-finite test triangle
        m.save(str(path), mode=Mode.ASCII if ascii else Mode.BINARY)
    return str(path)


def square(half=1.0, normal=(0.0, 0.0, 1.0)):
    """Two triangles covering [-half, half]^2 in the plane through the origin with ``normal``
    (their shared edge is the diagonal from (-half, -half) to (half, half))."""
    a, b, c, d = ([-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0])
    tri = np.array([[a, b, c], [a, c, d]], dtype=np.float64)
    return _onto(tri, normal)


def fan(sides=6, radius=1.0, apex=0.0):
    """A fan of ``sides`` triangles around a vertex at (0, 0, apex), rim at z = 0."""
    tri = []
    for k in range(sides):
        p0 = (radius * math.cos(2 * math.pi * k / sides), radius * math.sin(2 * math.pi * k / sides), 0.0)
        p1 = (radius * math.cos(2 * math.pi * (k + 1) / sides),
              radius * math.sin(2 * math.pi * (k + 1) / sides), 0.0)
        tri.append([(0.0, 0.0, apex), p0, p1])
    return np.array(tri, dtype=np.float64)


def _onto(tri, normal):
    n = np.asarray(normal, dtype=np.float64)
    n /= np.linalg.norm(n)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, n)
    s = np.linalg.norm(axis)
    if s == 0.0:
        return tri
    axis /= s
    angle = math.atan2(s, z @ n)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    r = np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)
    return tri @ r.T
