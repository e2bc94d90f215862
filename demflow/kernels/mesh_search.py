"""Candidate triangles of each particle (CPU, at list builds): the triangles closer than
R + skin to its centre, in ascending triangle id.

Each mesh's triangles are binned once, in the mesh's reference pose, into a uniform grid over
its bounding box grown by the reach ``pad``: a triangle enters every cell whose centre lies
within pad + the cell's half-diagonal of it, so the cell holding a point lists every triangle
within pad of that point. A rigid motion keeps distances, so a moving mesh needs no new grid:
at a build each particle's centre is carried back into the mesh's reference frame to find its
cell, and the cell's triangles are then tested exactly in their present pose
(:func:`wall_rows.triangle_distance_sq`). A centre outside the grown box is farther than pad
from every triangle of that mesh. Cells list their triangles in ascending id and meshes follow
one another in id, so each particle's candidates come out sorted.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from . import jitable  # noqa: F401  (registers the row functions)
from . import wall_rows
from .dispatch import jit, parallel_kernel

MAX_CELLS = 64          # per axis


@jit
def _bin(tri_f, lo, h, dims, pad):
    """(cell, triangle) of every cell each triangle enters, triangles in ascending id: one
    pass of the exact distance tests (a count pass and a fill pass each made them all)."""
    half_diag = 0.5 * math.sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2])
    cut = pad + half_diag
    cut_sq = cut * cut
    hits = np.empty((max(4 * tri_f.shape[0], 16), 2), dtype=np.int64)   # (cell, triangle)
    total = 0
    k_lo = np.empty(3, dtype=np.int64)
    k_hi = np.empty(3, dtype=np.int64)
    for t in range(tri_f.shape[0]):
        for d in range(3):
            a = min(tri_f[t, d], tri_f[t, 3 + d], tri_f[t, 6 + d]) - cut
            b = max(tri_f[t, d], tri_f[t, 3 + d], tri_f[t, 6 + d]) + cut
            k_lo[d] = max(int(math.floor((a - lo[d]) / h[d])), 0)
            k_hi[d] = min(int(math.floor((b - lo[d]) / h[d])), dims[d] - 1)
        for cz in range(k_lo[2], k_hi[2] + 1):
            for cy in range(k_lo[1], k_hi[1] + 1):
                for cx in range(k_lo[0], k_hi[0] + 1):
                    px = lo[0] + (cx + 0.5) * h[0]
                    py = lo[1] + (cy + 0.5) * h[1]
                    pz = lo[2] + (cz + 0.5) * h[2]
                    if wall_rows.triangle_distance_sq(t, px, py, pz, tri_f) > cut_sq:
                        continue
                    if total == hits.shape[0]:       # grow the buffer
                        more = np.empty((2 * total, 2), dtype=np.int64)
                        more[:total] = hits
                        hits = more
                    hits[total, 0] = cx + dims[0] * (cy + dims[1] * cz)
                    hits[total, 1] = t
                    total += 1
    return hits[:total, 0], hits[:total, 1]


@jit
def _by_cell(cells, tris, n_cells):
    """(start (n_cells + 1), members): the pairs of :func:`_bin` grouped by cell by a
    counting sort, which keeps each cell's triangles in ascending id."""
    start = np.zeros(n_cells + 1, dtype=np.int64)
    for c in cells:
        start[c + 1] += 1
    for c in range(n_cells):
        start[c + 1] += start[c]
    fill = start[:n_cells].copy()
    members = np.empty(cells.shape[0], dtype=np.int64)
    for k in range(cells.shape[0]):
        members[fill[cells[k]]] = tris[k]
        fill[cells[k]] += 1
    return start, members


@parallel_kernel
def _candidates(n, x, xc, radius, reach, tri_f, lo, h, dims, start, members, fill, offsets,
                pos, out):
    """Count or write each row's candidates among one mesh's triangles
    (:func:`~demflow.kernels.wall_rows.mesh_candidates_row`, which the GPU's kernel runs too);
    ``xc`` are the centres in the mesh's reference frame, ``x`` in the present one."""
    for i in prange(n):
        wall_rows.mesh_candidates_row(i, x, xc, radius, reach, tri_f, lo, h, dims, start,
                                      members, fill, offsets, pos, out)


@jit
def nearest_triangles(n, x, offsets, tris, tri_f):
    """(distance (m), triangle) of each row's nearest candidate (inf, -1 without one)."""
    dist = np.full(n, np.inf)
    best = np.full(n, -1, dtype=np.int64)
    for i in range(n):
        for e in range(offsets[i], offsets[i + 1]):
            d2 = wall_rows.triangle_distance_sq(tris[e], x[i, 0], x[i, 1], x[i, 2], tri_f)
            if d2 < dist[i] * dist[i]:
                dist[i] = math.sqrt(d2)
                best[i] = tris[e]
    return dist, best


class MeshGrid:
    """One mesh's triangles (ids ``rows`` of ``ref_tri_f``, in its reference pose) binned
    over their bounding box grown by ``pad`` (m)."""

    def __init__(self, ref_tri_f, rows, pad):
        self.empty = len(rows) == 0
        if self.empty:
            return
        corners = ref_tri_f[rows][:, wall_rows.T_A:wall_rows.T_A + 9].reshape(-1, 3)
        # the rotation back into the reference frame rounds: a little more than pad keeps
        # every triangle within pad of a centre in the centre's cell
        slack = 1e-9 * (pad + float(np.abs(corners).max(initial=0.0)))
        self.pad = pad + slack
        lo = corners.min(axis=0) - self.pad
        hi = corners.max(axis=0) + self.pad
        ext = hi - lo
        h = np.maximum(ext / MAX_CELLS, 2.0 * pad)
        dims = np.maximum(np.ceil(ext / h).astype(np.int64), 1)
        h = ext / dims
        local = np.ascontiguousarray(ref_tri_f[rows])
        cells, tris = _bin(local, lo, h, dims, self.pad)
        start, members = _by_cell(cells, tris, int(np.prod(dims)))
        self.lo, self.h, self.dims = lo, h, dims
        self.start, self.members = start, np.asarray(rows, dtype=np.int64)[members]

    def scan(self, n, x, xc, radius, reach, tri_f, fill, offsets, pos, out):
        _candidates(n, x, xc, radius, reach, tri_f, self.lo, self.h, self.dims, self.start,
                    self.members, fill, offsets, pos, out)


def candidates(grids, centres, n, x, radius, reach, tri_f):
    """(offsets (n + 1), triangle ids): each row's triangles within R + reach (m) of its
    centre x, over the meshes' ``grids``; ``centres[k]`` are the centres in mesh k's
    reference frame."""
    offsets = np.zeros(n + 1, dtype=np.int64)
    pos = np.zeros(n, dtype=np.int64)
    none = np.zeros(0, dtype=np.int64)
    for grid, xc in zip(grids, centres):
        if not grid.empty:
            grid.scan(n, x, xc, radius, reach, tri_f, False, offsets, pos, none)
    np.cumsum(pos, out=offsets[1:])
    out = np.empty(int(offsets[-1]), dtype=np.int64)
    pos[:] = 0
    for grid, xc in zip(grids, centres):
        if not grid.empty:
            grid.scan(n, x, xc, radius, reach, tri_f, True, offsets, pos, out)
    return offsets, out


@jit
def pose_triangles(vert_rows, ref_verts, r, origin, shift, rows, ref_tri_f, faces, verts,
                   tri_f):
    """Vertices ``vert_rows`` and triangles ``rows`` of a rigidly moved mesh: each vertex at
    R (p - O) + O + shift, each triangle's normal and edge normals R n from the reference
    pose's. Every vector is turned by the same expression, so the negated edge normals of flat
    neighbours stay exact negatives."""
    for e in range(vert_rows.shape[0]):
        v = vert_rows[e]
        qx = ref_verts[v, 0] - origin[0]
        qy = ref_verts[v, 1] - origin[1]
        qz = ref_verts[v, 2] - origin[2]
        for c in range(3):
            verts[v, c] = (r[c, 0] * qx + r[c, 1] * qy + r[c, 2] * qz) + origin[c] + shift[c]
    for e in range(rows.shape[0]):
        t = rows[e]
        for k in range(3):
            for c in range(3):
                tri_f[t, wall_rows.T_A + 3 * k + c] = verts[faces[t, k], c]
        for q in range(4):
            base = wall_rows.T_N + 3 * q
            vx = ref_tri_f[t, base]
            vy = ref_tri_f[t, base + 1]
            vz = ref_tri_f[t, base + 2]
            for c in range(3):
                tri_f[t, base + c] = r[c, 0] * vx + r[c, 1] * vy + r[c, 2] * vz
