"""The planar walls as triangles, for viewers (XDMF, VTK): each plane clipped to the domain
box, a convex polygon, split into a fan of triangles. The box's own walls are its faces."""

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
