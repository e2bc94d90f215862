"""Uniform cell grid and CSR neighbour lists (numba, CPU).

The grid has cubic cells no smaller than the largest cutoff 2 r_max + skin, so that all partners of a particle lie in its own and the 26 adjacent cells.
The grid spans the bounding box of the particles at each build. A neighbour list holds, for every owned particle i, the indices of all particles j (owned or
ghost) with |x_i - x_j| < r_i + r_j + skin, each row sorted by the partner's global id. The
list is counted first and then filled, so it can never overflow.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from .dispatch import jit, parallel_kernel

def grid_for(x, n, cell_size):
    """A grid over the bounding box of the first n points, cells of edge >= ``cell_size`` (m).

    The cell count is bounded by a few cells per particle, so that a sparse scene (a particle
    rolling across a large domain) never allocates a huge grid. Returns (lo, inv_h, dims).
    """
    if n == 0:
        return np.zeros(3), np.ones(3), np.ones(3, dtype=np.int64)
    pts = np.asarray(x[:n], dtype=np.float64)
    lo = pts.min(axis=0)
    extent = np.maximum(pts.max(axis=0) - lo, 0.0)
    budget = 4 * n + 64
    size = float(cell_size)
    while True:
        dims = np.floor(extent / size).astype(np.int64) + 1
        if int(np.prod(dims)) <= budget:
            break
        size *= 1.26
    inv_h = 1.0 / size * np.ones(3)
    return lo, inv_h, dims


@parallel_kernel
def cell_index(n, x, lo, inv_h, dims):
    """Linear cell index (x fastest) of the first n particles; outside points are clamped."""
    out = np.empty(n, dtype=np.int64)
    for i in prange(n):
        c = 0
        stride = 1
        for d in range(3):
            k = int((x[i, d] - lo[d]) * inv_h[d])
            if k < 0:
                k = 0
            elif k >= dims[d]:
                k = dims[d] - 1
            c += k * stride
            stride *= dims[d]
        out[i] = c
    return out


@jit
def bin_by_cell(cell, n_cells):
    """Stable counting sort: returns (start (n_cells + 1), order) with order grouped by cell."""
    start = np.zeros(n_cells + 1, dtype=np.int64)
    for i in range(cell.shape[0]):
        start[cell[i] + 1] += 1
    for c in range(n_cells):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(cell.shape[0], dtype=np.int64)
    for i in range(cell.shape[0]):
        c = cell[i]
        order[fill[c]] = i
        fill[c] += 1
    return start, order


@jit
def _visit_count(i, x, radius, skin, cell, start, order, dims):
    c = cell[i]
    cx = c % dims[0]
    cy = (c // dims[0]) % dims[1]
    cz = c // (dims[0] * dims[1])
    count = 0
    for dz in range(-1, 2):
        z = cz + dz
        if z < 0 or z >= dims[2]:
            continue
        for dy in range(-1, 2):
            y = cy + dy
            if y < 0 or y >= dims[1]:
                continue
            for dx in range(-1, 2):
                xx = cx + dx
                if xx < 0 or xx >= dims[0]:
                    continue
                cc = xx + dims[0] * (y + dims[1] * z)
                for s in range(start[cc], start[cc + 1]):
                    j = order[s]
                    if j == i:
                        continue
                    rx = x[j, 0] - x[i, 0]
                    ry = x[j, 1] - x[i, 1]
                    rz = x[j, 2] - x[i, 2]
                    cut = radius[i] + radius[j] + skin
                    if rx * rx + ry * ry + rz * rz < cut * cut:
                        count += 1
    return count


@parallel_kernel
def count_neighbours(n_rows, x, radius, skin, cell, start, order, dims):
    counts = np.empty(n_rows, dtype=np.int64)
    for i in prange(n_rows):
        counts[i] = _visit_count(i, x, radius, skin, cell, start, order, dims)
    return counts


@parallel_kernel
def fill_neighbours(n_rows, x, radius, skin, cell, start, order, dims, gid, offsets, nbr, nbr_gid):
    """Fill each row, then insertion-sort it by partner global id (rows are short)."""
    for i in prange(n_rows):
        c = cell[i]
        cx = c % dims[0]
        cy = (c // dims[0]) % dims[1]
        cz = c // (dims[0] * dims[1])
        k = offsets[i]
        for dz in range(-1, 2):
            z = cz + dz
            if z < 0 or z >= dims[2]:
                continue
            for dy in range(-1, 2):
                y = cy + dy
                if y < 0 or y >= dims[1]:
                    continue
                for dx in range(-1, 2):
                    xx = cx + dx
                    if xx < 0 or xx >= dims[0]:
                        continue
                    cc = xx + dims[0] * (y + dims[1] * z)
                    for s in range(start[cc], start[cc + 1]):
                        j = order[s]
                        if j == i:
                            continue
                        rx = x[j, 0] - x[i, 0]
                        ry = x[j, 1] - x[i, 1]
                        rz = x[j, 2] - x[i, 2]
                        cut = radius[i] + radius[j] + skin
                        if rx * rx + ry * ry + rz * rz < cut * cut:
                            nbr[k] = j
                            nbr_gid[k] = gid[j]
                            k += 1
        lo = offsets[i]
        for a in range(lo + 1, offsets[i + 1]):
            g = nbr_gid[a]
            jj = nbr[a]
            b = a - 1
            while b >= lo and nbr_gid[b] > g:
                nbr_gid[b + 1] = nbr_gid[b]
                nbr[b + 1] = nbr[b]
                b -= 1
            nbr_gid[b + 1] = g
            nbr[b + 1] = jj


@parallel_kernel
def find_mirrors(n_rows, gid, offsets, nbr, nbr_gid, mirror):
    """mirror[k]: the entry of row j = nbr[k] that points back at i, or -1 for a ghost j."""
    for i in prange(n_rows):
        g = gid[i]
        for k in range(offsets[i], offsets[i + 1]):
            j = nbr[k]
            if j >= n_rows:
                mirror[k] = -1
                continue
            lo = offsets[j]
            hi = offsets[j + 1]
            while lo < hi:
                mid = (lo + hi) // 2
                if nbr_gid[mid] < g:
                    lo = mid + 1
                else:
                    hi = mid
            mirror[k] = lo


@parallel_kernel
def remap_history(n_rows, perm, old_offsets, old_nbr_gid, old_spring, offsets, nbr_gid, spring):
    """Carry each contact's tangential spring to the new list by partner global id.

    Both rows are sorted by partner global id, so one merge per particle suffices. Row i of
    the new list belongs to the particle that was row perm[i] of the old one.
    """
    for i in prange(n_rows):
        o = perm[i]
        a = old_offsets[o]
        a_end = old_offsets[o + 1]
        for k in range(offsets[i], offsets[i + 1]):
            g = nbr_gid[k]
            while a < a_end and old_nbr_gid[a] < g:
                a += 1
            if a < a_end and old_nbr_gid[a] == g:
                spring[k, 0] = old_spring[a, 0]
                spring[k, 1] = old_spring[a, 1]
                spring[k, 2] = old_spring[a, 2]
            else:
                spring[k, 0] = 0.0
                spring[k, 1] = 0.0
                spring[k, 2] = 0.0


def brute_force_neighbours(x, radius, skin, gid, n_rows=None):
    """Reference neighbour sets (numpy, O(N^2)): for tests only."""
    n_rows = x.shape[0] if n_rows is None else n_rows
    rows = []
    for i in range(n_rows):
        d = np.linalg.norm(x - x[i], axis=1)
        hit = np.nonzero(d < radius[i] + radius + skin)[0]
        hit = hit[hit != i]
        rows.append(sorted(int(gid[j]) for j in hit))
    return rows
