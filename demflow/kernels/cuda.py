"""CUDA kernels (numba-cuda, one thread per particle, cell or list entry).

The five kernels of the step on the device: contact search on a device cell grid, contact
history remap, contact forces and moments, walls and body forces, velocity-Verlet
integration; plus the run guards' scan. The contact laws are the plain functions of
:mod:`demflow.kernels.laws`, compiled here as CUDA device functions from the same source
(:func:`device_laws`), so both backends evaluate the same formulas.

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
from numba import cuda

from . import laws
from .cpu import (O_CAP_TOTAL, O_CLIP, O_DAMP, O_HISTORY, O_LAW, O_UPDATE, P_BETA, P_DT, P_KN,
                  P_KT, P_MU, P_MUR, STATUS_COINCIDENT)
from .jitable import LAW_FUNCTIONS

THREADS = 128          # threads per block of the particle kernels
SCAN_BLOCK = 512       # elements per block of the prefix sum (two per thread)


def device_laws() -> dict:
    """The law functions of ``laws.py`` as CUDA device functions, resolving one another.

    Each function is re-created over one shared namespace (a copy of the module's globals)
    whose law names are then bound to their device compilations; numba resolves the calls
    when it first compiles a kernel that uses them.
    """
    ns = dict(vars(laws))
    for fn in LAW_FUNCTIONS:
        g = types.FunctionType(fn.__code__, ns, fn.__name__, fn.__defaults__, fn.__closure__)
        ns[fn.__name__] = cuda.jit(device=True)(g)
    return ns


_LAWS = device_laws()
_contact = _LAWS["contact"]


def blocks(n: int, threads: int = THREADS) -> int:
    return max(1, (n + threads - 1) // threads)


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
    if i < n:
        for d in range(3):
            v = float(x[i, d])        # the bounds are float64 whatever the precision
            cuda.atomic.min(out, d, v)
            cuda.atomic.max(out, 3 + d, v)


@cuda.jit(cache=True)
def cell_index(n, x, lo, inv_h, dims, cell, counts):
    """Linear cell (x fastest) of the first n particles, clamped; counts members per cell."""
    i = cuda.grid(1)
    if i < n:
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


@cuda.jit(device=True)
def _cell_coords(c, dims):
    return c % dims[0], (c // dims[0]) % dims[1], c // (dims[0] * dims[1])


@cuda.jit(cache=True)
def count_neighbours(n_rows, x, radius, skin, cell, start, order, dims, counts):
    i = cuda.grid(1)
    if i < n_rows:
        cx, cy, cz = _cell_coords(cell[i], dims)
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
        counts[i] = count


@cuda.jit(cache=True)
def fill_neighbours(n_rows, x, radius, skin, cell, start, order, dims, gid, offsets, nbr,
                    nbr_gid):
    """Fill each row, then insertion-sort it by partner global id."""
    i = cuda.grid(1)
    if i < n_rows:
        cx, cy, cz = _cell_coords(cell[i], dims)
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


@cuda.jit(cache=True)
def find_mirrors(n_rows, gid, offsets, nbr, nbr_gid, mirror):
    """mirror[k]: the entry of row j = nbr[k] pointing back at i, or -1 for a ghost j."""
    i = cuda.grid(1)
    if i < n_rows:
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


@cuda.jit(cache=True)
def remap_history(n_rows, perm, old_offsets, old_nbr_gid, old_spring, offsets, nbr_gid, spring):
    """Springs of the old list -> the new one, merged by partner id (both rows sorted)."""
    i = cuda.grid(1)
    if i < n_rows:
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
def unpack_ghost_rows(n, start, buf, x, v, w):
    r = cuda.grid(1)
    if r < n:
        i = start + r
        for d in range(3):
            x[i, d] = buf[r, d]
            v[i, d] = buf[r, 3 + d]
            w[i, d] = buf[r, 6 + d]


# --- contact forces -------------------------------------------------------------------------

@cuda.jit(device=True)
def _pair(a, b, x, v, w, radius, mass, mat, e_tab, g_tab, prm, opt, sx, sy, sz):
    """The pair (a, b), a having the lower global id: (touching, f, ta, tb, spring,
    coincident) as in the CPU kernel."""
    dx = x[b, 0] - x[a, 0]
    dy = x[b, 1] - x[a, 1]
    dz = x[b, 2] - x[a, 2]
    r2 = dx * dx + dy * dy + dz * dz
    ra = radius[a]
    rb = radius[b]
    rsum = ra + rb
    if r2 >= rsum * rsum:
        return (False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False)
    if r2 == 0.0:
        return (False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, True)
    r = math.sqrt(r2)
    nx = dx / r
    ny = dy / r
    nz = dz / r
    delta = rsum - r
    r_star = ra * rb / rsum
    ma = mass[a]
    mb = mass[b]
    m_star = ma * mb / (ma + mb)
    ia = mat[a]
    ib = mat[b]
    res = _contact(
        opt[O_LAW], e_tab[ia, ib], g_tab[ia, ib], r_star, m_star, prm[P_KN], prm[P_KT],
        prm[P_BETA], prm[P_MU], prm[P_MUR], opt[O_CLIP] != 0, opt[O_DAMP] != 0,
        opt[O_HISTORY] != 0, opt[O_UPDATE] != 0, opt[O_CAP_TOTAL] != 0, prm[P_DT],
        nx, ny, nz, delta, ra - 0.5 * delta, rb - 0.5 * delta,
        v[a, 0] - v[b, 0], v[a, 1] - v[b, 1], v[a, 2] - v[b, 2],
        w[a, 0], w[a, 1], w[a, 2], w[b, 0], w[b, 1], w[b, 2], sx, sy, sz)
    return (True, res[0], res[1], res[2], res[3], res[4], res[5], res[6], res[7], res[8],
            res[9], res[10], res[11], False)


@cuda.jit(cache=True)
def gather_contacts(n_rows, gid, x, v, w, radius, mass, mat, offsets, nbr, nbr_gid, e_tab,
                    g_tab, prm, opt, spring, touching, force, torque, status):
    """Each particle evaluates all of its pairs itself (the canonical pair from identical
    inputs on both sides: exact negatives, identical springs); no pair buffer."""
    i = cuda.grid(1)
    if i >= n_rows:
        return
    history = opt[O_HISTORY] != 0
    gi = gid[i]
    fx = 0.0
    fy = 0.0
    fz = 0.0
    tx = 0.0
    ty = 0.0
    tz = 0.0
    for k in range(offsets[i], offsets[i + 1]):
        j = nbr[k]
        gj = nbr_gid[k]
        lower = gi < gj
        a = i if lower else j
        b = j if lower else i
        sx = 0.0
        sy = 0.0
        sz = 0.0
        if history:
            sx = spring[k, 0]
            sy = spring[k, 1]
            sz = spring[k, 2]
        res = _pair(a, b, x, v, w, radius, mass, mat, e_tab, g_tab, prm, opt, sx, sy, sz)
        if res[13]:
            status[0] = STATUS_COINCIDENT
            status[1] = min(gi, gj)
        if not res[0]:
            touching[k] = 0
            if history:
                spring[k, 0] = 0.0
                spring[k, 1] = 0.0
                spring[k, 2] = 0.0
            continue
        touching[k] = 1
        if lower:
            fx += res[1]
            fy += res[2]
            fz += res[3]
            tx += res[4]
            ty += res[5]
            tz += res[6]
        else:
            fx -= res[1]
            fy -= res[2]
            fz -= res[3]
            tx += res[7]
            ty += res[8]
            tz += res[9]
        if history:
            spring[k, 0] = res[10]
            spring[k, 1] = res[11]
            spring[k, 2] = res[12]
    force[i, 0] = fx
    force[i, 1] = fy
    force[i, 2] = fz
    torque[i, 0] = tx
    torque[i, 1] = ty
    torque[i, 2] = tz


@cuda.jit(cache=True)
def pair_pass(n_rows, gid, x, v, w, radius, mass, mat, offsets, nbr, nbr_gid, e_tab, g_tab,
              prm, opt, spring, pair_f, pair_ta, pair_tb, touching, status):
    """Pass 1 of ``two_pass``: every pair once, at the entry of its lower-id particle (or at
    the owned side of a pair with a ghost)."""
    i = cuda.grid(1)
    if i >= n_rows:
        return
    history = opt[O_HISTORY] != 0
    gi = gid[i]
    for k in range(offsets[i], offsets[i + 1]):
        j = nbr[k]
        gj = nbr_gid[k]
        if gi > gj and j < n_rows:
            continue
        a = i if gi < gj else j
        b = j if gi < gj else i
        sx = 0.0
        sy = 0.0
        sz = 0.0
        if history:
            sx = spring[k, 0]
            sy = spring[k, 1]
            sz = spring[k, 2]
        res = _pair(a, b, x, v, w, radius, mass, mat, e_tab, g_tab, prm, opt, sx, sy, sz)
        if res[13]:
            status[0] = STATUS_COINCIDENT
            status[1] = min(gi, gj)
        if not res[0]:
            touching[k] = 0
            if history:
                spring[k, 0] = 0.0
                spring[k, 1] = 0.0
                spring[k, 2] = 0.0
            continue
        touching[k] = 1
        for d in range(3):
            pair_f[k, d] = res[1 + d]
            pair_ta[k, d] = res[4 + d]
            pair_tb[k, d] = res[7 + d]
        if history:
            spring[k, 0] = res[10]
            spring[k, 1] = res[11]
            spring[k, 2] = res[12]


@cuda.jit(cache=True)
def gather_pass(n_rows, gid, offsets, nbr, nbr_gid, mirror, touching, pair_f, pair_ta, pair_tb,
                history, spring, force, torque):
    """Pass 2 of ``two_pass``: each particle sums its contacts in ascending partner id and
    copies the canonical spring into its own entry."""
    i = cuda.grid(1)
    if i >= n_rows:
        return
    gi = gid[i]
    fx = 0.0
    fy = 0.0
    fz = 0.0
    tx = 0.0
    ty = 0.0
    tz = 0.0
    for k in range(offsets[i], offsets[i + 1]):
        j = nbr[k]
        gj = nbr_gid[k]
        own = gi < gj or j >= n_rows
        p = k if own else mirror[k]
        if touching[p] == 0:
            if history and not own:
                spring[k, 0] = 0.0
                spring[k, 1] = 0.0
                spring[k, 2] = 0.0
            continue
        if gi < gj:
            fx += pair_f[p, 0]
            fy += pair_f[p, 1]
            fz += pair_f[p, 2]
            tx += pair_ta[p, 0]
            ty += pair_ta[p, 1]
            tz += pair_ta[p, 2]
        else:
            fx -= pair_f[p, 0]
            fy -= pair_f[p, 1]
            fz -= pair_f[p, 2]
            tx += pair_tb[p, 0]
            ty += pair_tb[p, 1]
            tz += pair_tb[p, 2]
        if history and not own:
            spring[k, 0] = spring[p, 0]
            spring[k, 1] = spring[p, 1]
            spring[k, 2] = spring[p, 2]
    force[i, 0] = fx
    force[i, 1] = fy
    force[i, 2] = fz
    torque[i, 0] = tx
    torque[i, 1] = ty
    torque[i, 2] = tz


# --- walls, gravity, integration ------------------------------------------------------------

@cuda.jit(cache=True)
def wall_forces(n, x, v, w, radius, mass, mat, wall_point, wall_normal, e_wall, g_wall, prm, opt,
                wall_spring, wall_touch, g, gravity, force, torque, assign):
    """Planar walls (the partner b of infinite radius and mass, at rest), then m g; as
    :func:`demflow.kernels.cpu.wall_forces`."""
    i = cuda.grid(1)
    if i >= n:
        return
    n_walls = wall_point.shape[0]
    history = opt[O_HISTORY] != 0
    fx = 0.0
    fy = 0.0
    fz = 0.0
    tx = 0.0
    ty = 0.0
    tz = 0.0
    ri = radius[i]
    mi = mat[i]
    touched = wall_touch[i]
    for q in range(n_walls):
        px = wall_normal[q, 0]
        py = wall_normal[q, 1]
        pz = wall_normal[q, 2]
        d = ((x[i, 0] - wall_point[q, 0]) * px + (x[i, 1] - wall_point[q, 1]) * py
             + (x[i, 2] - wall_point[q, 2]) * pz)
        delta = ri - d
        bit = np.int64(1) << q
        if delta <= 0.0:
            if touched & bit:
                touched &= ~bit
                if history:
                    wall_spring[i, q, 0] = 0.0
                    wall_spring[i, q, 1] = 0.0
                    wall_spring[i, q, 2] = 0.0
            continue
        touched |= bit
        sx = 0.0
        sy = 0.0
        sz = 0.0
        if history:
            sx = wall_spring[i, q, 0]
            sy = wall_spring[i, q, 1]
            sz = wall_spring[i, q, 2]
        res = _contact(
            opt[O_LAW], e_wall[mi], g_wall[mi], ri, mass[i], prm[P_KN], prm[P_KT],
            prm[P_BETA], prm[P_MU], prm[P_MUR], opt[O_CLIP] != 0, opt[O_DAMP] != 0,
            history, opt[O_UPDATE] != 0, opt[O_CAP_TOTAL] != 0, prm[P_DT],
            -px, -py, -pz, delta, ri - 0.5 * delta, 0.0,
            v[i, 0], v[i, 1], v[i, 2], w[i, 0], w[i, 1], w[i, 2], 0.0, 0.0, 0.0, sx, sy, sz)
        fx += res[0]
        fy += res[1]
        fz += res[2]
        tx += res[3]
        ty += res[4]
        tz += res[5]
        if history:
            wall_spring[i, q, 0] = res[9]
            wall_spring[i, q, 1] = res[10]
            wall_spring[i, q, 2] = res[11]
    wall_touch[i] = touched
    if assign:
        force[i, 0] = fx
        force[i, 1] = fy
        force[i, 2] = fz
        torque[i, 0] = tx
        torque[i, 1] = ty
        torque[i, 2] = tz
    else:
        force[i, 0] += fx
        force[i, 1] += fy
        force[i, 2] += fz
        torque[i, 0] += tx
        torque[i, 1] += ty
        torque[i, 2] += tz
    if gravity:
        m = mass[i]
        force[i, 0] += m * g[0]
        force[i, 1] += m * g[1]
        force[i, 2] += m * g[2]


@cuda.jit(cache=True)
def body_force(n, mass, g, force, assign):
    i = cuda.grid(1)
    if i < n:
        for d in range(3):
            if assign:
                force[i, d] = mass[i] * g[d]
            else:
                force[i, d] += mass[i] * g[d]


@cuda.jit(cache=True)
def verlet_first(n, x, v, w, force, torque, inv_mass, inv_inertia, dt, rotate, x_ref, moved):
    """v += F/m dt/2, x += v dt, omega += T/I dt/2; moved[0] = max |x - x_ref|^2 (m^2)."""
    i = cuda.grid(1)
    if i >= n:
        return
    half = 0.5 * dt
    a = half * inv_mass[i]
    d2 = 0.0
    for d in range(3):
        v[i, d] += a * force[i, d]
        x[i, d] += dt * v[i, d]
        e = x[i, d] - x_ref[i, d]
        d2 += e * e
    cuda.atomic.max(moved, 0, d2)
    if rotate:
        b = half * inv_inertia[i]
        for d in range(3):
            w[i, d] += b * torque[i, d]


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


# --- guards ---------------------------------------------------------------------------------

@cuda.jit(cache=True)
def guard_scan(n, x, v, w, radius, gid, lo, hi, wall_point, wall_normal, offsets, nbr, nbr_gid,
               out):
    """out[0] = max code (1 non-finite, 2 outside the domain; as floats), out[1] = largest
    overlap over the smaller radius, as :func:`demflow.stages.guards._scan`."""
    i = cuda.grid(1)
    if i >= n:
        return
    c = 0.0
    for d in range(3):
        s = x[i, d] + v[i, d] + w[i, d]
        if not math.isfinite(s):
            c = 1.0
        elif c == 0.0 and (x[i, d] < lo[d] or x[i, d] > hi[d]):
            c = 2.0
    best = 0.0
    ri = radius[i]
    for q in range(wall_point.shape[0]):
        dd = ((x[i, 0] - wall_point[q, 0]) * wall_normal[q, 0]
              + (x[i, 1] - wall_point[q, 1]) * wall_normal[q, 1]
              + (x[i, 2] - wall_point[q, 2]) * wall_normal[q, 2])
        best = max(best, (ri - dd) / ri)
    gi = gid[i]
    for k in range(offsets[i], offsets[i + 1]):
        if gi > nbr_gid[k]:
            continue
        j = nbr[k]
        dx = x[j, 0] - x[i, 0]
        dy = x[j, 1] - x[i, 1]
        dz = x[j, 2] - x[i, 2]
        rs = ri + radius[j]
        r2 = dx * dx + dy * dy + dz * dz
        if r2 < rs * rs:
            best = max(best, (rs - math.sqrt(r2)) / min(ri, radius[j]))
    if c > 0.0:
        cuda.atomic.max(out, 0, c)
    cuda.atomic.max(out, 1, best)
