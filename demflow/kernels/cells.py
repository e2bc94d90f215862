"""Uniform cell grid and CSR neighbour lists (numba, CPU).

The grid has cubic cells no smaller than the largest cutoff 2 r_max + skin, so that all partners of a particle lie in its own and the 26 adjacent cells.
The grid spans the bounding box of the particles at each build. A neighbour list holds, for every owned particle i, the indices of all particles j (owned or
ghost) with |x_i - x_j| < r_i + r_j + skin, each row sorted by the partner's global id. The
list is counted first and then filled, so it can never overflow.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from . import jitable  # noqa: F401  (registers the row functions)
from . import rows
from .dispatch import jit, parallel_kernel

def grid_for(x, n, cell_size):
    """A grid over the bounding box of the first n points, cells of edge >= ``cell_size`` (m).
    Returns (lo, inv_h, dims)."""
    if n == 0:
        return grid_for_bounds(None, None, 0, cell_size)
    lo, hi = bounding_box(x, n)
    return grid_for_bounds(lo, hi, n, cell_size)


@jit
def bounding_box(x, n):
    """(lo, hi) of the first n points (m, float64), in one pass over them."""
    lo = np.empty(3)
    hi = np.empty(3)
    for d in range(3):
        lo[d] = x[0, d]
        hi[d] = x[0, d]
    for i in range(1, n):
        for d in range(3):
            v = x[i, d]
            if v < lo[d]:
                lo[d] = v
            elif v > hi[d]:
                hi[d] = v
    return lo, hi


@jit
def row_bounds(x, idx):
    """(lo, hi) of the points x[idx], in one pass and without a gather; +inf and -inf for no
    point (an RCB group's extent)."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for t in range(idx.shape[0]):
        i = idx[t]
        for d in range(3):
            v = x[i, d]
            if v < lo[d]:
                lo[d] = v
            if v > hi[d]:
                hi[d] = v
    return lo, hi


@jit
def split_below(src, start, stop, t, dst):
    """Write src[start:stop] into dst[start:stop], its values below t first (in order) and
    the others after them (reversed); return the index of the first value >= t. Without a
    branch on the values (both ends written for every value, the wrong one overwritten
    later): Hoare's swapping partition mispredicted half its branches on a flow's
    coordinates."""
    low, high = start, stop - 1
    for i in range(start, stop):
        v = src[i]
        below = v < t
        dst[low] = v
        dst[high] = v
        low += below
        high -= 1 - below
    return low


@jit
def column_at(x, idx, axis):
    """x[idx, axis] as a new contiguous array, in one pass (an RCB group's coordinates)."""
    out = np.empty(idx.shape[0], dtype=x.dtype)
    for t in range(idx.shape[0]):
        out[t] = x[idx[t], axis]
    return out


def grid_for_bounds(lo, hi, n, cell_size):
    """The grid of n points within [lo, hi] (m), cells of edge >= ``cell_size``.

    The cell count is bounded by a few cells per particle, so that a sparse scene (a particle
    rolling across a large domain) never allocates a huge grid. Returns (lo, inv_h, dims).
    """
    if n == 0:
        return np.zeros(3), np.ones(3), np.ones(3, dtype=np.int64)
    lo = np.asarray(lo, dtype=np.float64)
    extent = np.maximum(np.asarray(hi, dtype=np.float64) - lo, 0.0)
    # a non-finite bound (a NaN or infinite position, reported by the guards) gives one
    # cell along that axis rather than no grid at all
    extent = np.where(np.isfinite(extent), extent, 0.0)
    lo = np.where(np.isfinite(lo), lo, 0.0)
    budget = 4 * n + 64
    size = float(cell_size)
    while True:
        # counted in floats first: an extent of 1e200 m (an unstable step) must give a
        # coarse grid, not an int64 overflow
        per_axis = np.floor(extent / size) + 1.0
        if float(np.prod(per_axis)) <= budget:
            dims = per_axis.astype(np.int64)
            break
        size *= 1.26 if float(np.prod(per_axis)) < 1e30 else float(np.prod(per_axis)) ** (1 / 3)
    inv_h = 1.0 / size * np.ones(3)
    return lo, inv_h, dims


@parallel_kernel
def cell_index(n, x, lo, inv_h, dims):
    """Linear cell index (x fastest) of the first n particles; outside points are clamped."""
    out = np.empty(n, dtype=np.int64)
    for i in prange(n):
        out[i] = rows.cell_of(np.int64(i), x, lo, inv_h, dims)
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
def nearly_in_order(perm):
    """True when the permutation breaks the row order in fewer than 1 place in 64: the
    re-ordering of a rebuild would then move every row to gain almost no locality."""
    n = perm.shape[0]
    breaks = 0
    for i in range(1, n):
        if perm[i] != perm[i - 1] + 1:
            breaks += 1
    return breaks * 64 < n


@parallel_kernel
def count_neighbours(n_rows, x, radius, mass, skin, cell, start, order, dims):
    counts = np.empty(n_rows, dtype=np.int64)
    none = np.empty(0, dtype=np.int64)
    for i in prange(n_rows):
        counts[i] = rows.neighbours_of(np.int64(i), x, radius, mass, skin, cell, start, order,
                                       dims, none, 0, none, none, False, 0)
    return counts


@parallel_kernel
def fill_neighbours(n_rows, x, radius, mass, skin, cell, start, order, dims, gid, offsets, nbr,
                    nbr_gid):
    """Fill each row, then sort it by partner global id."""
    for i in prange(n_rows):
        rows.neighbours_of(np.int64(i), x, radius, mass, skin, cell, start, order, dims, gid,
                           offsets[i], nbr, nbr_gid, True, offsets[i + 1])
        rows.sort_row(offsets[i], offsets[i + 1], nbr, nbr_gid)


@parallel_kernel
def fill_chunks(n_rows, n_chunks, x, radius, mass, skin, cell, start, order, dims, gid, base,
                cap_end, nbr, nbr_gid, row_end, split, n_comp):
    """Fill the rows in one pass, without counting them first: the rows are cut into
    ``n_chunks`` consecutive ranges, and range c writes its rows one after the other from
    entry base[c], below cap_end[c] (capacities estimated from the previous list). Each row is
    sorted by partner id as it is written; row_end[i] is its end entry, split[i] its first
    entry with a higher-id partner (as :func:`row_splits`) and n_comp[i] the number of pairs
    it computes in the CPU two-pass kernel (its lower-id partners and its higher-id ghosts).
    Returns, per range, its entry count, or -1 where it ran out of room (then nothing of it
    is valid and the caller counts the rows first). The rows are the same however many
    ranges there are; :func:`compact_chunks` closes the gaps between them."""
    used = np.empty(n_chunks, dtype=np.int64)
    for c in prange(n_chunks):
        lo = c * n_rows // n_chunks
        hi = (c + 1) * n_rows // n_chunks
        k = base[c]
        end = cap_end[c]
        full = False
        for i in range(lo, hi):
            count = rows.neighbours_of(np.int64(i), x, radius, mass, skin, cell, start, order,
                                       dims, gid, k, nbr, nbr_gid, True, end)
            if k + count > end:
                full = True
                break
            rows.sort_row(k, k + count, nbr, nbr_gid)
            gi = gid[i]
            mid = k
            while mid < k + count and nbr_gid[mid] < gi:
                mid += 1
            n_comp[i] = rows.computed_pairs(k, mid, k + count, nbr, n_rows)
            k += count
            row_end[i] = k
            split[i] = mid
        used[c] = -1 if full else k - base[c]
    return used


@jit
def compact_chunks(n_rows, base, used, nbr, nbr_gid, row_end, split, offsets):
    """Move the ranges of :func:`fill_chunks` down to close the gaps between them (in order,
    each to a lower or equal place, so no entry is overwritten before it is moved), and set
    offsets (n_rows + 1) and split to the packed entries. Returns the entry count."""
    n_chunks = base.shape[0]
    dst = 0
    offsets[0] = 0
    for c in range(n_chunks):
        lo = c * n_rows // n_chunks
        hi = (c + 1) * n_rows // n_chunks
        src = base[c]
        shift = src - dst
        if shift:
            for q in range(used[c]):
                nbr[dst + q] = nbr[src + q]
                nbr_gid[dst + q] = nbr_gid[src + q]
        for i in range(lo, hi):
            offsets[i + 1] = row_end[i] - shift
            split[i] = split[i] - shift
        dst += used[c]
    return dst


@parallel_kernel
def _number_from(n_rows, gid, offsets, nbr, nbr_gid, first, slot):
    for i in prange(n_rows):
        gi = gid[i]
        s = first[i]
        for k in range(offsets[i], offsets[i + 1]):
            if gi > nbr_gid[k] or nbr[k] >= n_rows:
                slot[k] = s
                s += 1


@parallel_kernel
def pair_counts(n_rows, offsets, split, nbr):
    """n_comp[i]: the pairs row i computes in the CPU two-pass kernel (rows.computed_pairs),
    for a list filled after a count (:func:`fill_chunks` gives them itself)."""
    n_comp = np.empty(n_rows, dtype=np.int64)
    for i in prange(n_rows):
        n_comp[i] = rows.computed_pairs(offsets[i], split[i], offsets[i + 1], nbr, n_rows)
    return n_comp


def slots_from_counts(n_rows, gid, offsets, nbr, nbr_gid, n_comp, slot) -> int:
    """slot[k]: the row of the pair buffer (and spring) that holds entry k's pair, from the
    rows' computed-pair counts. Each pair has one row, numbered in list order at its
    computing entry (the higher id's, or the owned side of a pair with a ghost:
    cpu.pair_pass), row i from the sum of the counts of the rows before it; the other entry
    of an owned pair finds it in the partner's row by bisection. Returns the number of
    pairs."""
    first = np.zeros(n_rows + 1, dtype=np.int64)
    np.cumsum(n_comp[:n_rows], out=first[1:])
    _number_from(n_rows, gid, offsets, nbr, nbr_gid, first, slot)
    _share_slots(n_rows, gid, offsets, nbr, nbr_gid, slot)
    return int(first[n_rows])


@parallel_kernel
def find_mirrors(n_rows, gid, offsets, nbr, nbr_gid, mirror):
    """mirror[k]: the entry of row j = nbr[k] that points back at i, or -1 for a ghost j."""
    for i in prange(n_rows):
        rows.mirrors_of(np.int64(i), n_rows, gid, offsets, nbr, nbr_gid, mirror)


@parallel_kernel
def _share_slots(n_rows, gid, offsets, nbr, nbr_gid, slot):
    for i in prange(n_rows):
        gi = gid[i]
        for k in range(offsets[i], offsets[i + 1]):
            j = nbr[k]
            if gi > nbr_gid[k] or j >= n_rows:
                continue
            slot[k] = slot[rows.entry_of(j, gi, offsets, nbr_gid)]


def buffer_slots(n_rows, gid, offsets, split, nbr, nbr_gid, buffer_base, buffer_slot) -> int:
    """The pair buffer laid out in the order the gather reads it: row i's entries with a
    higher-id partner, split[i] to its end, own buffer rows buffer_base[i] on, one each in
    list order (buffer_base: n_rows + 1, set here), so that cpu.gather_pass reads the buffer
    front to back. buffer_slot[k]: the buffer row that computing entry k writes (the
    partner's entry of the pair, or k's own for a pair with a higher-id ghost); unset at an
    entry that stores nothing (a lower-id ghost's). Returns the number of buffer rows."""
    buffer_base[0] = 0
    np.cumsum(offsets[1:n_rows + 1] - split[:n_rows], out=buffer_base[1:n_rows + 1])
    _buffer_slots(n_rows, gid, offsets, split, nbr, nbr_gid, buffer_base, buffer_slot)
    return int(buffer_base[n_rows])


@parallel_kernel
def _buffer_slots(n_rows, gid, offsets, split, nbr, nbr_gid, buffer_base, buffer_slot):
    for i in prange(n_rows):
        gi = gid[i]
        mid = split[i]
        for k in range(offsets[i], offsets[i + 1]):
            j = nbr[k]
            if k >= mid:
                if j >= n_rows:        # a higher-id ghost: i computes and stores its side
                    buffer_slot[k] = buffer_base[i] + (k - mid)
            elif j < n_rows:           # i computes the pair, j's side goes to j's entry
                e = rows.entry_of(j, gi, offsets, nbr_gid)
                buffer_slot[k] = buffer_base[j] + (e - split[j])


def pair_slots(n_rows, gid, offsets, nbr, nbr_gid, slot) -> int:
    """:func:`slots_from_counts` for a list given without its splits and counts."""
    split = row_splits(n_rows, gid, offsets, nbr_gid)
    return slots_from_counts(n_rows, gid, offsets, nbr, nbr_gid,
                             pair_counts(n_rows, offsets, split, nbr), slot)


@parallel_kernel
def row_splits(n_rows, gid, offsets, nbr_gid):
    """split[i]: the first entry of row i whose partner has a higher global id (rows are
    sorted by partner id, so the entries below it are the lower-id partners)."""
    split = np.empty(n_rows, dtype=np.int64)
    for i in prange(n_rows):
        gi = gid[i]
        k = offsets[i]
        end = offsets[i + 1]
        while k < end and nbr_gid[k] < gi:
            k += 1
        split[i] = k
    return split


@parallel_kernel
def remap_pair_springs(n_rows, perm, old_offsets, old_nbr_gid, old_slot, old_spring, gid,
                       offsets, nbr, nbr_gid, slot, spring):
    """:func:`remap_history` into a list that keeps one spring per pair (row slot[k]): each
    pair's computing entry (the higher id's, or the owned side of a pair with a ghost) takes
    the spring of its partner in the old row, which sits in row old_slot[a] of
    ``old_spring`` (old_slot: the old list's slots, or 0, 1, 2, ... for a list of one spring
    per entry). Only computing entries write, so no two threads write one row; every spring
    is the lower-id particle's view in either layout."""
    for i in prange(n_rows):
        gi = gid[i]
        o = perm[i]
        a = old_offsets[o]
        a_end = old_offsets[o + 1]
        for k in range(offsets[i], offsets[i + 1]):
            g = nbr_gid[k]
            if not (gi > g or nbr[k] >= n_rows):
                continue
            while a < a_end and old_nbr_gid[a] < g:
                a += 1
            s = slot[k]
            if a < a_end and old_nbr_gid[a] == g:
                q = old_slot[a]
                spring[s, 0] = old_spring[q, 0]
                spring[s, 1] = old_spring[q, 1]
                spring[s, 2] = old_spring[q, 2]
            else:
                spring[s, 0] = 0.0
                spring[s, 1] = 0.0
                spring[s, 2] = 0.0


@parallel_kernel
def remap_history(n_rows, perm, old_offsets, old_nbr_gid, old_spring, offsets, nbr_gid, spring):
    """Carry each contact's tangential spring to the new list by partner global id. Row i of
    the new list belongs to the particle that was row perm[i] of the old one."""
    for i in prange(n_rows):
        rows.remap_row(np.int64(i), perm, old_offsets, old_nbr_gid, old_spring, offsets,
                       nbr_gid, spring)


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


@jit
def pack_field(rows, src, col, out):
    """out[t, col + c] = src[rows[t], c]: one field's columns of packed rows, in one pass
    (``src`` (rows, width); ``out`` the float64 rows, or their int64 view for an integer
    field: floats widened, integers as their 64 bits, as ``state.pack_columns``)."""
    for t in range(rows.shape[0]):
        i = rows[t]
        for c in range(src.shape[1]):
            out[t, col + c] = src[i, c]


@jit
def flag_set_rows(rows, bits, flags):
    """flags[t] = 1 where row rows[t] of ``bits`` (a field's (rows, width) integer view of
    its bits) has a bit set; other flags are left as they are (one call per field)."""
    for t in range(rows.shape[0]):
        if flags[t]:
            continue
        i = rows[t]
        for c in range(bits.shape[1]):
            if bits[i, c] != 0:
                flags[t] = 1
                break


@jit
def pack_motion(rows, x, v, w, out):
    """out[t] = (x, v, omega) of row rows[t], widened to float64 (exact)."""
    for t in range(rows.shape[0]):
        i = rows[t]
        for d in range(3):
            out[t, d] = x[i, d]
            out[t, 3 + d] = v[i, d]
            out[t, 6 + d] = w[i, d]


@jit
def unpack_motion(buf, start, x, v, w):
    """Rows start, start + 1, ... take x, v, omega from the packed rows of ``buf``."""
    for t in range(buf.shape[0]):
        i = start + t
        for d in range(3):
            x[i, d] = buf[t, d]
            v[i, d] = buf[t, 3 + d]
            w[i, d] = buf[t, 6 + d]


@jit
def copy_images(rows, shift, start, x, v, w):
    """Rows start, start + 1, ... take x (shifted by ``shift``, m), v and omega of the rows
    ``rows``: one rank's periodic images of its own particles, in one pass (the values
    :func:`pack_motion`, the shift and :func:`unpack_motion` would give)."""
    for t in range(rows.shape[0]):
        i = rows[t]
        g = start + t
        for d in range(3):
            x[g, d] = np.float64(x[i, d]) + shift[t, d]
            v[g, d] = v[i, d]
            w[g, d] = w[i, d]


@jit
def halo_mask(x, bounds, rank, halo):
    """mask[i, q] = 1 where point i lies within ``halo`` (m) of box q (q != rank, finite box):
    the Euclidean distance from the point to the box, max(lo - x, x - hi, 0) per axis."""
    n = x.shape[0]
    n_boxes = bounds.shape[0]
    mask = np.zeros((n, n_boxes), dtype=np.int8)
    h2 = halo * halo
    for q in range(n_boxes):
        if q == rank or not np.all(np.isfinite(bounds[q])):
            continue
        for i in range(n):
            d2 = 0.0
            for a in range(3):
                d = max(bounds[q, 0, a] - x[i, a], x[i, a] - bounds[q, 1, a], 0.0)
                d2 += d * d
            if d2 <= h2:
                mask[i, q] = 1
    return mask

