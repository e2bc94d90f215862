"""CUDA kernels (numba-cuda, one thread per particle, cell or list entry).

The five kernels of the step on the device: contact search on a device cell grid, contact
history remap, contact forces and moments, walls and body forces, velocity-Verlet
integration; plus the run guards' scan. The work of a row is that of the CPU kernels: the
plain functions of :mod:`demflow.kernels.rows` and :mod:`demflow.kernels.laws`, compiled here
as CUDA device functions from the same source (:func:`device_functions`); a kernel adds its
thread index and, where it reduces, its atomics.

Determinism: each particle sums its contacts in ascending partner global id (rows are sorted
after they are filled), then walls in their listed order, then gravity, as on the CPU.
Particles are binned into cells with atomics, and each cell's members are then sorted, so
the neighbour list and every per-particle sum are the same from run to run. Across devices
results agree to rounding only (the GPU contracts a*b + c into fused multiply-adds).

Kernel arguments follow :mod:`demflow.kernels.cpu`: ``prm``/``opt`` hold the contact
parameters, ``status[0]`` reports a coincident pair with ``status[1]`` its lower id.
"""

from __future__ import annotations

import math
import types

import numpy as np

# numba-cuda 0.30 registers an overload of np.row_stack, which numpy 2.4 removed (it was an
# alias of np.vstack); without the alias its target fails to load on the first compilation
if not hasattr(np, "row_stack"):
    np.row_stack = np.vstack

from numba import config as _numba_config  # noqa: E402
from numba import cuda  # noqa: E402

if _numba_config.ENABLE_CUDASIM:      # the GPU tests' simulator: see cudasim.py
    from . import cudasim

    cudasim.apply()

from . import laws, rows, wall_rows
from .jitable import LAW_FUNCTIONS

THREADS = 128          # threads per block of the particle kernels
SCAN_BLOCK = 512       # elements per block of the prefix sum (two per thread)
if _numba_config.ENABLE_CUDASIM:      # a Python thread for each of a block's threads
    THREADS, SCAN_BLOCK = cudasim.THREADS, cudasim.SCAN_BLOCK


def device_functions() -> dict:
    """The functions of ``laws.py`` and ``rows.py`` as CUDA device functions resolving one
    another.

    Each function is re-created over one shared namespace (the two modules' globals) whose
    function names are then bound to their device compilations; numba resolves the calls when
    it first compiles a kernel that uses them.
    """
    ns = {**vars(laws), **vars(wall_rows), **vars(rows)}
    for fn in LAW_FUNCTIONS + wall_rows.WALL_ROW_FUNCTIONS + rows.ROW_FUNCTIONS:
        g = types.FunctionType(fn.__code__, ns, fn.__name__, fn.__defaults__, fn.__closure__)
        ns[fn.__name__] = cuda.jit(device=True)(g)
    return ns


_DEV = device_functions()
_cell_of = _DEV["cell_of"]
_neighbours_of = _DEV["neighbours_of"]
_sort_row = _DEV["sort_row"]
_mirrors_of = _DEV["mirrors_of"]
_remap_row = _DEV["remap_row"]
_pair_pass_entry = _DEV["pair_pass_entry"]
_computes_entry = _DEV["computes_entry"]
_gather_pass_row = _DEV["gather_pass_row"]
_gather_contacts_row = _DEV["gather_contacts_row"]
_wall_row = _DEV["wall_row"]
_analytic_walls_row = _DEV["analytic_walls_row"]
_guard_row = _DEV["guard_row"]
_on_quantum = _DEV["on_quantum"]
_leaving = _DEV["leaving"]
_kinetic_terms = _DEV["kinetic_terms"]
_overlapping_above = _DEV["overlapping_above"]
_mesh_candidates_row = _DEV["mesh_candidates_row"]


def blocks(n: int, threads: int = THREADS) -> int:
    return max(1, (n + threads - 1) // threads)


@cuda.jit(device=True)
def _block_max(value):
    """The largest of the values of a block of THREADS threads (a NaN wins, so that the
    atomic after it sees the NaN), valid in thread 0; every thread of the block must call it.
    A tree in shared memory, so that a kernel makes one atomic per block, not one per
    thread: a float atomic max is a compare-and-swap loop, and a million threads on one
    address serialise (verlet_first took 0.37 ms a step on an H100 for 1M particles, most of
    the step's integration)."""
    buf = cuda.shared.array(THREADS, np.float64)
    t = cuda.threadIdx.x
    cuda.syncthreads()            # the buffer is shared with the block's last call
    buf[t] = value
    cuda.syncthreads()
    s = THREADS // 2
    while s > 0:
        if t < s:
            u = buf[t + s]
            if u > buf[t] or u != u:
                buf[t] = u
        cuda.syncthreads()
        s //= 2
    return buf[0]


# --- prefix sum -----------------------------------------------------------------------------

@cuda.jit(cache=True)
def _scan_blocks(src, n, dst, sums):
    """Exclusive scan of each SCAN_BLOCK-element tile (Blelloch, in shared memory)."""
    tmp = cuda.shared.array(SCAN_BLOCK, dtype=np.int64)
    t = cuda.threadIdx.x
    base = cuda.blockIdx.x * SCAN_BLOCK
    for h in range(2):
        k = 2 * t + h
        tmp[k] = src[base + k] if base + k < n else 0
    cuda.syncthreads()
    offset = 1
    d = SCAN_BLOCK // 2
    while d > 0:                       # up-sweep
        if t < d:
            a = offset * (2 * t + 1) - 1
            b = offset * (2 * t + 2) - 1
            tmp[b] += tmp[a]
        offset *= 2
        d //= 2
        cuda.syncthreads()
    if t == 0:
        sums[cuda.blockIdx.x] = tmp[SCAN_BLOCK - 1]
        tmp[SCAN_BLOCK - 1] = 0
    cuda.syncthreads()
    d = 1
    while d < SCAN_BLOCK:              # down-sweep
        offset //= 2
        if t < d:
            a = offset * (2 * t + 1) - 1
            b = offset * (2 * t + 2) - 1
            v = tmp[a]
            tmp[a] = tmp[b]
            tmp[b] += v
        d *= 2
        cuda.syncthreads()
    for h in range(2):
        k = 2 * t + h
        if base + k < n:
            dst[base + k] = tmp[k]


@cuda.jit(cache=True)
def _add_block_offsets(dst, n, offs):
    i = cuda.grid(1)
    if i < n:
        dst[i] += offs[i // SCAN_BLOCK]


@cuda.jit(cache=True)
def _set_last(dst, n, src):
    """dst[n] = dst[n - 1] + src[n - 1]: the total after an exclusive scan."""
    if cuda.grid(1) == 0:
        dst[n] = dst[n - 1] + src[n - 1] if n > 0 else 0


@cuda.jit(cache=True)
def _fill_zero(flat):
    i = cuda.grid(1)
    if i < flat.shape[0]:
        flat[i] = 0


def zeros(shape, dtype):
    """A device array of zeros, set on the device: copying a host array of zeros crosses the
    bus (a dense bed's 18M list entries' springs, 0.43 GB in float64, at every list build)."""
    a = cuda.device_array(shape, dtype=dtype)
    if a.size:
        flat = a.reshape(a.size)
        _fill_zero[blocks(a.size), THREADS](flat)
    return a


def exclusive_scan(src, n: int, dst=None):
    """Exclusive prefix sum of the first n int64 of ``src`` into dst[0 .. n] (dst[n] is the
    total), on the device. Returns dst."""
    if dst is None:
        dst = cuda.device_array(n + 1, dtype=np.int64)
    if n == 0:
        dst[0:1].copy_to_device(np.zeros(1, dtype=np.int64))
        return dst
    nb = (n + SCAN_BLOCK - 1) // SCAN_BLOCK
    sums = cuda.device_array(nb, dtype=np.int64)
    _scan_blocks[nb, SCAN_BLOCK // 2](src, n, dst, sums)
    if nb > 1:
        offs = exclusive_scan(sums, nb)
        _add_block_offsets[blocks(n), THREADS](dst, n, offs)
    _set_last[1, 1](dst, n, src)
    return dst


# --- cell grid and neighbour list -----------------------------------------------------------

@cuda.jit(cache=True)
def bounds(n, x, out):
    """out[0:3] = min, out[3:6] = max of the first n positions (out preset to +-inf)."""
    i = cuda.grid(1)
    for d in range(3):
        lo = math.inf
        hi = -math.inf
        if i < n:
            lo = float(x[i, d])        # the bounds are float64 whatever the precision
            hi = lo
        # the block's extremes first: one atomic per block (_block_max)
        lo = -_block_max(-lo)
        hi = _block_max(hi)
        if cuda.threadIdx.x == 0:
            cuda.atomic.min(out, d, lo)
            cuda.atomic.max(out, 3 + d, hi)


@cuda.jit(cache=True)
def cell_index(n, x, lo, inv_h, dims, cell, counts):
    """Linear cell of the first n particles (clamped); counts the members of each cell."""
    i = cuda.grid(1)
    if i < n:
        c = _cell_of(i, x, lo, inv_h, dims)
        cell[i] = c
        cuda.atomic.add(counts, c, 1)


@cuda.jit(cache=True)
def scatter_to_cells(n, cell, start, fill, order):
    i = cuda.grid(1)
    if i < n:
        c = cell[i]
        order[start[c] + cuda.atomic.add(fill, c, 1)] = i


@cuda.jit(cache=True)
def sort_cells(n_cells, start, order):
    """Members of each cell in ascending row (atomics filled them in any order)."""
    c = cuda.grid(1)
    if c < n_cells:
        lo = start[c]
        for a in range(lo + 1, start[c + 1]):
            v = order[a]
            b = a - 1
            while b >= lo and order[b] > v:
                order[b + 1] = order[b]
                b -= 1
            order[b + 1] = v


@cuda.jit(cache=True)
def count_neighbours(n_rows, x, radius, mass, skin, cell, start, order, dims, counts):
    i = cuda.grid(1)
    if i < n_rows:
        counts[i] = _neighbours_of(i, x, radius, mass, skin, cell, start, order, dims, counts,
                                   0, counts, counts, False, 0)


@cuda.jit(cache=True)
def fill_neighbours(n_rows, x, radius, mass, skin, cell, start, order, dims, gid, offsets, nbr,
                    nbr_gid):
    """Fill each row, then sort it by partner global id."""
    i = cuda.grid(1)
    if i < n_rows:
        _neighbours_of(i, x, radius, mass, skin, cell, start, order, dims, gid, offsets[i], nbr,
                       nbr_gid, True, offsets[i + 1])
        _sort_row(offsets[i], offsets[i + 1], nbr, nbr_gid)


@cuda.jit(cache=True)
def find_mirrors(n_rows, gid, offsets, nbr, nbr_gid, mirror):
    i = cuda.grid(1)
    if i < n_rows:
        _mirrors_of(i, n_rows, gid, offsets, nbr, nbr_gid, mirror)


@cuda.jit(cache=True)
def remap_history(n_rows, perm, old_offsets, old_nbr_gid, old_spring, offsets, nbr_gid, spring):
    i = cuda.grid(1)
    if i < n_rows:
        _remap_row(i, perm, old_offsets, old_nbr_gid, old_spring, offsets, nbr_gid, spring)


@cuda.jit(cache=True)
def gather_rows_1d(n, perm, src, dst):
    i = cuda.grid(1)
    if i < n:
        dst[i] = src[perm[i]]


@cuda.jit(cache=True)
def gather_rows_2d(n, perm, src, dst):
    i = cuda.grid(1)
    if i < n:
        for d in range(src.shape[1]):
            dst[i, d] = src[perm[i], d]


@cuda.jit(cache=True)
def pack_column(n, rows, src, col, dst):
    """dst[r, col + c] = src[rows[r], c]: one field's columns of packed rows (``src`` (rows,
    width); ``dst`` the float64 rows, or their int64 view for an integer field, so that its
    bits are those of ``state.pack_columns``)."""
    r = cuda.grid(1)
    if r < n:
        i = rows[r]
        for c in range(src.shape[1]):
            dst[r, col + c] = src[i, c]


@cuda.jit(cache=True)
def unpack_column(n, src, col, start, dst):
    """dst[start + r, c] = src[r, col + c], cast to dst's type as ``state.unpack_columns``
    casts (``src`` the float64 rows, or their int64 view for an integer field)."""
    r = cuda.grid(1)
    if r < n:
        for c in range(dst.shape[1]):
            dst[start + r, c] = src[r, col + c]


@cuda.jit(cache=True)
def unpack_column_at(n, src, col, rows, dst):
    """dst[rows[r], c] = src[r, col + c]: ``unpack_column`` into given rows."""
    r = cuda.grid(1)
    if r < n:
        i = rows[r]
        for c in range(dst.shape[1]):
            dst[i, c] = src[r, col + c]


@cuda.jit(cache=True)
def flag_set_rows(n, rows, bits, flags):
    """flags[t] = 1 where row rows[t] of ``bits`` (a field's integer view of its bits) has a
    bit set (``kernels.cells.flag_set_rows``)."""
    t = cuda.grid(1)
    if t < n:
        i = rows[t]
        for c in range(bits.shape[1]):
            if bits[i, c] != 0:
                flags[t] = 1


@cuda.jit(cache=True)
def zero_flat(n, a):
    i = cuda.grid(1)
    if i < n:
        a[i] = 0


def _stored(spring, j):
    return spring[j, 0] != 0.0 or spring[j, 1] != 0.0 or spring[j, 2] != 0.0


_stored_dev = cuda.jit(device=True)(_stored)


@cuda.jit(cache=True)
def count_stored(n_rows, offsets, spring, counts):
    """counts[i] = the stored (non-zero) springs of row i: the history that migrates."""
    i = cuda.grid(1)
    if i < n_rows:
        c = 0
        for j in range(offsets[i], offsets[i + 1]):
            if _stored_dev(spring, j):
                c += 1
        counts[i] = c


@cuda.jit(cache=True)
def gather_stored(n_rows, offsets, nbr_gid, spring, pos, owner, partner, out):
    """Row i's stored springs, in entry order, at pos[i]..: owner row, partner id, spring."""
    i = cuda.grid(1)
    if i < n_rows:
        k = pos[i]
        for j in range(offsets[i], offsets[i + 1]):
            if _stored_dev(spring, j):
                owner[k] = i
                partner[k] = nbr_gid[j]
                for d in range(3):
                    out[k, d] = spring[j, d]
                k += 1


@cuda.jit(cache=True)
def pack_ghost_rows(n, rows, x, v, w, out):
    """out[r] = (x, v, omega) of row rows[r]: the per-step ghost data to send."""
    r = cuda.grid(1)
    if r < n:
        i = rows[r]
        for d in range(3):
            out[r, d] = x[i, d]
            out[r, 3 + d] = v[i, d]
            out[r, 6 + d] = w[i, d]


@cuda.jit(cache=True)
def copy_images(n, rows, shift, start, x, v, w):
    """Rows start + t take x (shifted by shift[t], m, in float64), v and omega of rows[t]: one
    rank's periodic images of its own particles, on the device (cells.copy_images; the same
    bits as packing, shifting on the host and unpacking)."""
    t = cuda.grid(1)
    if t < n:
        i = rows[t]
        g = start + t
        for d in range(3):
            x[g, d] = float(x[i, d]) + shift[t, d]
            v[g, d] = v[i, d]
            w[g, d] = w[i, d]


@cuda.jit(cache=True)
def halo_flags_pairs(n, x, boxes, shifts, halo, flags):
    """flags[p * n + i] = 1 where the image x[i] + shifts[p] (m, float64) lies within
    ``halo`` (m) of the box boxes[p] = (lo, hi) (m), else 0, for every (shift, box) pair p
    of a ghost selection: the Euclidean distance from the point to the box, max(lo - x,
    x - hi, 0) per axis, as cells.halo_mask computes it on the host. A point within rounding
    of the halo may be chosen differently there (this device contracts a*b + c); such a
    point is a whole cutoff from the box's particles, so it enters no pair either way."""
    i = cuda.grid(1)
    if i < n:
        for p in range(boxes.shape[0]):
            d2 = 0.0
            for a in range(3):
                xa = float(x[i, a]) + shifts[p, a]
                d = max(max(boxes[p, a] - xa, xa - boxes[p, 3 + a]), 0.0)
                d2 += d * d
            flags[p * n + i] = 1 if d2 <= halo * halo else 0


@cuda.jit(cache=True)
def compact_flagged_pairs(m, n, flags, offsets, out):
    """out[offsets[j]] = j mod n for every flagged j < m (offsets: the flags' exclusive
    prefix sum; the flags of several pairs laid end to end, n rows each): each pair's
    flagged rows ascending, the pairs in order."""
    j = cuda.grid(1)
    if j < m and flags[j]:
        out[offsets[j]] = j % n


@cuda.jit(cache=True)
def every_nth(count, n, src, out):
    """out[p] = src[p * n] for p < count: each pair's first place in a compaction."""
    p = cuda.grid(1)
    if p < count:
        out[p] = src[p * n]


@cuda.jit(cache=True)
def unpack_ghost_rows(n, start, buf, x, v, w):
    r = cuda.grid(1)
    if r < n:
        i = start + r
        for d in range(3):
            x[i, d] = buf[r, d]
            v[i, d] = buf[r, 3 + d]
            w[i, d] = buf[r, 6 + d]


# --- contact forces -------------------------------------------------------------------------

@cuda.jit(cache=True)
def gather_contacts(n_rows, gid, x, v, w, radius, mass, mat, offsets, nbr, nbr_gid, e_tab,
                    g_tab, prm, opt, spring, touching, force, torque, status):
    i = cuda.grid(1)
    if i < n_rows:
        _gather_contacts_row(i, gid, x, v, w, radius, mass, mat, offsets, nbr, nbr_gid, e_tab,
                             g_tab, prm, opt, spring, touching, force, torque, status)


@cuda.jit(cache=True)
def count_computed(n_rows, gid, offsets, nbr, nbr_gid, counts):
    """counts[i] = the entries of row i whose pair row i computes (rows.computes_entry)."""
    i = cuda.grid(1)
    if i < n_rows:
        c = 0
        for k in range(offsets[i], offsets[i + 1]):
            if _computes_entry(k, i, n_rows, gid, nbr, nbr_gid):
                c += 1
        counts[i] = c


@cuda.jit(cache=True)
def fill_computed(n_rows, gid, offsets, nbr, nbr_gid, start, pair_k, pair_i):
    """The computed entries of each row i, from start[i] on: entry and row, in entry order."""
    i = cuda.grid(1)
    if i < n_rows:
        c = start[i]
        for k in range(offsets[i], offsets[i + 1]):
            if _computes_entry(k, i, n_rows, gid, nbr, nbr_gid):
                pair_k[c] = k
                pair_i[c] = i
                c += 1


def computed_entries(nl, gid):
    """(entry, row) of each pair that this rank computes in ``two_pass``, in entry order, on
    the device: the pair pass runs one thread per pair over them (a thread per row reads its
    entries at a stride of its row's length, which coalesces no load, and leaves half of a
    warp's threads idle on the pairs that the partner computes)."""
    n = nl.n_rows
    counts = cuda.device_array(max(n, 1), dtype=np.int64)
    count_computed[blocks(n), THREADS](n, gid, nl.offsets, nl.nbr, nl.nbr_gid, counts)
    start = exclusive_scan(counts, n)
    total = int(start[n:n + 1].copy_to_host()[0])
    pair_k = cuda.device_array(max(total, 1), dtype=np.int64)
    pair_i = cuda.device_array(max(total, 1), dtype=np.int64)
    fill_computed[blocks(n), THREADS](n, gid, nl.offsets, nl.nbr, nl.nbr_gid, start,
                                      pair_k, pair_i)
    return total, pair_k, pair_i


@cuda.jit(cache=True)
def pair_pass(n_pairs, pair_k, pair_i, gid, x, v, w, radius, mass, mat, nbr, nbr_gid, mirror,
              e_tab, g_tab, prm, opt, spring, pair_f, pair_t, touching, status):
    """Pass 1 of ``two_pass``, one thread per computed pair (:func:`computed_entries`)."""
    t = cuda.grid(1)
    if t < n_pairs:
        _pair_pass_entry(pair_k[t], pair_i[t], gid, x, v, w, radius, mass, mat, nbr, nbr_gid,
                         mirror, e_tab, g_tab, prm, opt, spring, pair_f, pair_t, touching,
                         status)


@cuda.jit(cache=True)
def gather_pass(n_rows, offsets, touching, pair_f, pair_t, force, torque):
    i = cuda.grid(1)
    if i < n_rows:
        _gather_pass_row(i, offsets, touching, pair_f, pair_t, force, torque)


# --- walls, gravity, integration ------------------------------------------------------------

@cuda.jit(cache=True)
def mesh_candidates(n, x, xc, radius, reach, tri_f, lo, h, dims, start, members, fill, offsets,
                    pos, out):
    """Count or write each row's candidate triangles among one mesh's, at a list build: the
    CPU's row (:func:`~demflow.kernels.wall_rows.mesh_candidates_row`), a thread per row."""
    i = cuda.grid(1)
    if i < n:
        _mesh_candidates_row(i, x, xc, radius, reach, tri_f, lo, h, dims, start, members, fill,
                             offsets, pos, out)


@cuda.jit(cache=True)
def to_reference_frame(n, x, r, moved_origin, origin, xc):
    """xc[i] = (x[i] - (O + shift)) R + O: the first n centres carried back into a moving
    mesh's reference pose (:meth:`demflow.geometry.motion.RigidMotion.back`), in float64."""
    i = cuda.grid(1)
    if i < n:
        px = np.float64(x[i, 0]) - moved_origin[0]
        py = np.float64(x[i, 1]) - moved_origin[1]
        pz = np.float64(x[i, 2]) - moved_origin[2]
        for c in range(3):
            xc[i, c] = (px * r[0, c] + py * r[1, c] + pz * r[2, c]) + origin[c]


@cuda.jit(cache=True)
def wall_forces(n, x, v, w, radius, mass, mat, geo, e_wall, g_wall, prm, opt, wall_spring,
                wall_touch, tri_f, tri_i, verts, vert_off, vert_adj, mesh_motion, tri_off,
                tri_list, mesh_hist, mesh_tag, g, gravity, force, torque, assign, loads):
    """Walls (analytic, then mesh contacts) and gravity, one thread per particle; the sums
    run as on the CPU: the contacts' partial sum, the walls, then m g (or assigned)."""
    i = cuda.grid(1)
    if i < n:
        res = _wall_row(i, x, v, w, radius, mass, mat, geo, e_wall, g_wall, prm, opt,
                        wall_spring, wall_touch, tri_f, tri_i, verts, vert_off, vert_adj,
                        mesh_motion, tri_off, tri_list, mesh_hist, mesh_tag, i, loads)
        for d in range(3):
            if assign:
                force[i, d] = res[d]
                torque[i, d] = res[3 + d]
            else:
                force[i, d] += res[d]
                torque[i, d] += res[3 + d]
            if gravity:
                force[i, d] += max(mass[i], 0.0) * g[d]   # none on a fixed particle


@cuda.jit(cache=True)
def analytic_wall_forces(n, x, v, w, radius, mass, mat, geo, e_wall, g_wall, prm, opt,
                         wall_spring, wall_touch, g, gravity, force, torque, assign, loads):
    """:func:`wall_forces` for scenes without meshes: the mesh code, inlined, would cost every
    thread its registers."""
    i = cuda.grid(1)
    if i < n:
        res = _analytic_walls_row(i, x, v, w, radius, mass, mat, geo, e_wall, g_wall, prm, opt,
                                  wall_spring, wall_touch, i, loads)
        for d in range(3):
            if assign:
                force[i, d] = res[d]
                torque[i, d] = res[3 + d]
            else:
                force[i, d] += res[d]
                torque[i, d] += res[3 + d]
            if gravity:
                force[i, d] += max(mass[i], 0.0) * g[d]   # none on a fixed particle


@cuda.jit(cache=True)
def body_force(n, mass, g, force, assign):
    i = cuda.grid(1)
    if i < n:
        m = max(mass[i], 0.0)      # none on a fixed particle (negative mass)
        for d in range(3):
            if assign:
                force[i, d] = m * g[d]
            else:
                force[i, d] += m * g[d]


@cuda.jit(cache=True)
def verlet_first(n, x, v, w, force, torque, inv_mass, inv_inertia, dt, rotate, x_ref, quantum,
                 block_moved):
    """v += F/m dt/2, x += v dt (rounded to the periodic quantum along a periodic axis),
    omega += T/I dt/2; block_moved[b] = max |x - x_ref|^2 (m^2) over block b's rows (the
    host takes the largest: a few kB a step; CudaRebuildCheck). No atomic: a float64 atomic
    max is a compare-and-swap loop, and the ~10,000 blocks of a million rows retrying on one
    address made the first Verlet half 0.43 ms a step on an H100 (0.24 ms without them)."""
    i = cuda.grid(1)
    d2 = 0.0
    if i < n:
        half = 0.5 * dt
        a = half * inv_mass[i]
        for d in range(3):
            v[i, d] += a * force[i, d]
            x[i, d] += _on_quantum(dt * v[i, d], quantum[d])
            e = x[i, d] - x_ref[i, d]
            d2 += e * e
        if rotate:
            b = half * inv_inertia[i]
            for d in range(3):
                w[i, d] += b * torque[i, d]
    top = _block_max(d2)          # every thread of the block takes part
    if cuda.threadIdx.x == 0:
        block_moved[cuda.blockIdx.x] = top


@cuda.jit(cache=True)
def count_leaving(n, x, lo, hi, boxes, cylinders, count):
    """count[0] += the rows of the first n that an outlet takes (rows.leaving)."""
    i = cuda.grid(1)
    if i < n and _leaving(i, x, lo, hi, boxes, cylinders):
        cuda.atomic.add(count, 0, 1)


@cuda.jit(cache=True)
def wrap_rows(n, x, lo, length):
    """Move each of the first n rows into [lo, lo + L) along the periodic axes (length > 0),
    by whole periods (exact on the quantum): demflow.geometry.periodic.wrap_rows."""
    i = cuda.grid(1)
    if i >= n:
        return
    for a in range(3):
        period = length[a]
        if period > 0.0:
            while x[i, a] < lo[a]:
                x[i, a] += period
            while x[i, a] >= lo[a] + period:
                x[i, a] -= period


@cuda.jit(cache=True)
def verlet_final(n, v, w, force, torque, inv_mass, inv_inertia, dt, rotate):
    i = cuda.grid(1)
    if i >= n:
        return
    half = 0.5 * dt
    a = half * inv_mass[i]
    for d in range(3):
        v[i, d] += a * force[i, d]
    if rotate:
        b = half * inv_inertia[i]
        for d in range(3):
            w[i, d] += b * torque[i, d]


@cuda.jit(cache=True)
def copy_rows(n, src, dst):
    i = cuda.grid(1)
    if i < n:
        for d in range(3):
            dst[i, d] = src[i, d]


# --- thermo ---------------------------------------------------------------------------------

@cuda.jit(cache=True)
def thermo_rows(n, mass, radius, x, v, w, gid, offsets, nbr, nbr_gid, out):
    """Row i's terms of a thermo line, in float64, for the caller to sum: out[0, i], out[1, i]
    its kinetic energies (rows.kinetic_terms, J), out[2, i] its overlapping pairs with a
    higher-id partner (rows.overlapping_above): the terms of cpu.body_energies and
    cpu.count_overlapping."""
    i = cuda.grid(1)
    if i >= n:
        return
    et, er = _kinetic_terms(i, mass, radius, v, w)
    out[0, i] = et
    out[1, i] = er
    out[2, i] = _overlapping_above(i, gid, x, radius, offsets, nbr, nbr_gid)


# --- guards ---------------------------------------------------------------------------------

@cuda.jit(cache=True)
def guard_scan(n, x, v, w, radius, gid, lo, hi, geo, offsets, nbr, nbr_gid, touching,
               out):
    """out[0] = max code (1 non-finite, 2 outside the domain; as floats), out[1] = largest
    overlap over the smaller radius (:func:`demflow.kernels.rows.guard_row`; ``touching``
    empty: every entry measured)."""
    i = cuda.grid(1)
    c = 0.0
    best = 0.0
    if i < n:
        code, best = _guard_row(i, x, v, w, radius, gid, lo, hi, geo, offsets,
                                nbr, nbr_gid, touching)
        c = float(code)
    # one atomic per block (_block_max); every thread of the block takes part
    c = _block_max(c)
    best = _block_max(best)
    if cuda.threadIdx.x == 0:
        if c > 0.0:
            cuda.atomic.max(out, 0, c)
        cuda.atomic.max(out, 1, best)
