"""The walls as triangles, for viewers (XDMF, VTK, rerun): each plane clipped to the domain
box, a convex polygon, split into a fan of triangles (the box's own walls are its faces);
each cylinder as 48 facets around, over its length or the domain's extent along its axis;
each mesh as its triangles, all in the walls' current pose."""

from __future__ import annotations

import itertools

import numpy as np


def _box_edges(lo, hi):
    corners = np.array(list(itertools.product(*zip(lo, hi))), dtype=np.float64)
    edges = []
    for i, j in itertools.combinations(range(8), 2):
        if np.count_nonzero(corners[i] != corners[j]) == 1:
            edges.append((corners[i], corners[j]))
    return edges


def clip_plane(point, normal, lo, hi) -> np.ndarray:
    """The polygon (K, 3) where the plane through ``point`` with ``normal`` cuts the box
    [lo, hi], its vertices in order around its centre; (0, 3) where it misses the box."""
    point, normal = np.asarray(point, float), np.asarray(normal, float)
    pts = []
    for a, b in _box_edges(np.asarray(lo, float), np.asarray(hi, float)):
        da, db = (a - point) @ normal, (b - point) @ normal
        if da == 0.0:
            pts.append(a)
        if db == 0.0:
            pts.append(b)
        if da * db < 0.0:
            pts.append(a + (b - a) * (da / (da - db)))
    if len(pts) < 3:
        return np.zeros((0, 3))
    pts = np.unique(np.round(np.array(pts), 12), axis=0)
    if pts.shape[0] < 3:
        return np.zeros((0, 3))
    centre = pts.mean(axis=0)
    u = pts[0] - centre
    u /= np.linalg.norm(u)
    w = np.cross(normal, u)
    angle = np.arctan2((pts - centre) @ w, (pts - centre) @ u)
    return pts[np.argsort(angle)]


def wall_triangles(points, normals, lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) m, triangles (T, 3) indices) of every wall plane within the box."""
    verts, tris = [], []
    for p, n in zip(points, normals):
        poly = clip_plane(p, n, lo, hi)
        if poly.shape[0] < 3:
            continue
        base = sum(v.shape[0] for v in verts)
        verts.append(poly)
        tris += [(base, base + k, base + k + 1) for k in range(1, poly.shape[0] - 1)]
    if not verts:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return np.concatenate(verts), np.array(tris, dtype=np.int64)


CYLINDER_FACETS = 48


def cylinder_triangles(point, axis, radius, lo_len, hi_len, lo, hi):
    """(vertices, triangles) of a cylinder's side; an infinite one spans the box along its
    axis."""
    point, axis = np.asarray(point, float), np.asarray(axis, float)
    if not np.isfinite(lo_len):
        corners = np.array(list(itertools.product(*zip(lo, hi))), dtype=np.float64)
        along = (corners - point) @ axis
        lo_len, hi_len = float(along.min()), float(along.max())
    u = np.cross(axis, [1.0, 0.0, 0.0])
    if np.linalg.norm(u) < 1e-6:
        u = np.cross(axis, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(axis, u)
    phi = np.linspace(0.0, 2.0 * np.pi, CYLINDER_FACETS, endpoint=False)
    ring = radius * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * w)
    verts = np.concatenate([point + lo_len * axis + ring, point + hi_len * axis + ring])
    k = CYLINDER_FACETS
    tris = []
    for a in range(k):
        b = (a + 1) % k
        tris += [(a, b, k + a), (b, k + b, k + a)]
    return verts, np.array(tris, dtype=np.int64)


def wall_surfaces(walls) -> list[tuple[str, np.ndarray, np.ndarray, bool, bool]]:
    """(name, vertices (V, 3) m, triangles (T, 3), moving, plane) of each wall of a WallSet in its
    current pose, in the order of ``walls.wall_names()``; a plane that misses the domain has
    no triangles."""
    from ..kernels import wall_rows as W

    lo, hi = walls.scene.domain.lo, walls.scene.domain.hi
    out = []
    for q, (g, name) in enumerate(zip(walls.geo, walls.wall_names())):
        moving = walls.motions[q] is not None
        if g[W.G_KIND] == W.K_PLANE:
            v, t = wall_triangles([g[W.G_POINT:W.G_POINT + 3]], [g[W.G_DIR:W.G_DIR + 3]], lo, hi)
        else:
            v, t = cylinder_triangles(g[W.G_POINT:W.G_POINT + 3], g[W.G_DIR:W.G_DIR + 3],
                                      g[W.G_RADIUS], g[W.G_LO], g[W.G_HI], lo, hi)
        out.append((name, v, t, moving, bool(g[W.G_KIND] == W.K_PLANE)))
    names = walls.wall_names()[walls.n_analytic:]
    if walls.mesh is not None:
        m = walls.mesh
        for k, name in enumerate(names):
            used = np.flatnonzero(m.tri_mesh == k)
            faces = m.faces[used]
            keep, inverse = np.unique(faces, return_inverse=True)
            out.append((name, m.verts[keep].copy(), inverse.reshape(-1, 3).astype(np.int64),
                        m.motions[k] is not None, False))
    return out


def all_wall_triangles(walls) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) m, triangles (T, 3)) of every wall of a WallSet, now, in one mesh."""
    verts, tris, base = [], [], 0
    for _, v, t, _, _ in wall_surfaces(walls):
        verts.append(v)
        tris.append(t + base)
        base += v.shape[0]
    if not verts:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return np.concatenate(verts), np.concatenate(tris)
