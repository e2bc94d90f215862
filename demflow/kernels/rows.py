"""The work of one row (one particle, or one cell) of every kernel, written once for both
backends.

These are plain functions, like the laws they call: :mod:`demflow.kernels.cpu` and
:mod:`demflow.kernels.cells` loop over them with ``prange`` (registered with numba and inlined
into the loop, :mod:`demflow.kernels.jitable`), and :mod:`demflow.kernels.cuda` launches one
GPU thread per row on the same source compiled as CUDA device functions. A backend adds only
its loop (or thread index) and its reductions.

Contact parameters travel in one float array ``prm`` and one int array ``opt`` (the indices
below), so that no signature changes when a law gains a parameter. Conventions of the pair
(lower global id first, normal from a to b) are those of :mod:`demflow.kernels.laws`.
"""

import math

import numpy as np

from .laws import contact

from .params import (O_CAP_TOTAL, O_CLIP, O_DAMP, O_HISTORY, O_LAW, O_UPDATE,  # noqa: F401
                     P_BETA, P_DAMP_N, P_DAMP_T, P_DT, P_KN, P_KT, P_MU, P_MUR)
from .wall_rows import slot_gap

# status codes written by the contact rows (status[0]); status[1] holds a particle global id
STATUS_OK = 0
STATUS_COINCIDENT = 1


# --- contact search -------------------------------------------------------------------------

def cell_of(i, x, lo, inv_h, dims):
    """Linear cell index (x fastest) of particle i; points outside the grid are clamped."""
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
    return c


def neighbours_of(i, x, radius, mass, skin, cell, start, order, dims, gid, k, nbr, nbr_gid,
                  fill, limit):
    """Visit the particles j != i of the 27 cells around i's with |x_i - x_j| < r_i + r_j +
    skin: count them, or (``fill``) write them from entry k on, below entry ``limit`` (the
    count goes on past it, so that the caller sees the overflow). Returns the count. Two
    fixed particles (negative ``mass``: :meth:`demflow.state.Particles.set_mass_properties`)
    are never neighbours.

    Along x, the three cells of each of the nine (y, z) rows around i's are consecutive in
    cell order, so one range of ``order`` covers them: nine ranges instead of 27."""
    c = cell[i]
    nx = dims[0]
    cx = c % nx
    cy = (c // nx) % dims[1]
    cz = c // (nx * dims[1])
    lo_x = max(cx - 1, 0)
    hi_x = min(cx + 1, nx - 1)
    xi = x[i, 0]
    yi = x[i, 1]
    zi = x[i, 2]
    ri = radius[i]
    fixed_i = mass[i] < 0.0
    count = 0
    for dz in range(-1, 2):
        z = cz + dz
        if z < 0 or z >= dims[2]:
            continue
        for dy in range(-1, 2):
            y = cy + dy
            if y < 0 or y >= dims[1]:
                continue
            row = nx * (y + dims[1] * z)
            for s in range(start[row + lo_x], start[row + hi_x + 1]):
                j = order[s]
                if j == i or (fixed_i and mass[j] < 0.0):
                    continue
                rx = x[j, 0] - xi
                ry = x[j, 1] - yi
                rz = x[j, 2] - zi
                cut = ri + radius[j] + skin
                if rx * rx + ry * ry + rz * rz < cut * cut:
                    if fill and k + count < limit:
                        nbr[k + count] = j
                        nbr_gid[k + count] = gid[j]
                    count += 1
    return count


def sort_row(lo, hi, nbr, nbr_gid):
    """Insertion sort of entries [lo, hi) by partner global id (rows are short)."""
    for a in range(lo + 1, hi):
        g = nbr_gid[a]
        jj = nbr[a]
        b = a - 1
        while b >= lo and nbr_gid[b] > g:
            nbr_gid[b + 1] = nbr_gid[b]
            nbr[b + 1] = nbr[b]
            b -= 1
        nbr_gid[b + 1] = g
        nbr[b + 1] = jj


def computed_pairs(lo, mid, end, nbr, n_rows):
    """How many of the entries [lo, end) of a row whose higher-id partners start at ``mid``
    compute their pair in the CPU two-pass kernel: the lower-id partners, and the higher-id
    ghosts (a ghost's side is its own rank's)."""
    count = mid - lo
    for k in range(mid, end):
        if nbr[k] >= n_rows:
            count += 1
    return count


def mirrors_of(i, n_rows, gid, offsets, nbr, nbr_gid, mirror):
    """mirror[k]: the entry of row j = nbr[k] that points back at i, or -1 for a ghost j."""
    g = gid[i]
    for k in range(offsets[i], offsets[i + 1]):
        j = nbr[k]
        if j >= n_rows:
            mirror[k] = -1
            continue
        mirror[k] = entry_of(j, g, offsets, nbr_gid)


def entry_of(j, g, offsets, nbr_gid):
    """The entry of row j whose partner has global id g (rows are sorted by partner id:
    bisection); where g is not listed, the entry before which it would be."""
    lo = offsets[j]
    hi = offsets[j + 1]
    while lo < hi:
        mid = (lo + hi) // 2
        if nbr_gid[mid] < g:
            lo = mid + 1
        else:
            hi = mid
    return lo


def remap_row(i, perm, old_offsets, old_nbr_gid, old_spring, offsets, nbr_gid, spring):
    """Carry row i's springs from the old list (its old row perm[i]) by partner global id:
    both rows are sorted by partner id, so one merge suffices."""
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


# --- contact forces -------------------------------------------------------------------------

def overlapping(a, b, x, radius):
    """|x_b - x_a| < R_a + R_b: the cheap test that most entries of a list with skin fail."""
    dx = x[b, 0] - x[a, 0]
    dy = x[b, 1] - x[a, 1]
    dz = x[b, 2] - x[a, 2]
    rsum = radius[a] + radius[b]
    return dx * dx + dy * dy + dz * dz < rsum * rsum


def pair(a, b, x, v, w, radius, mass, mat, e_tab, g_tab, prm, opt, sx, sy, sz):
    """Evaluate the pair (a, b), a having the lower global id.

    Returns (touching, fx, fy, fz, tax, tay, taz, tbx, tby, tbz, sx, sy, sz, coincident).
    """
    dx = x[b, 0] - x[a, 0]
    dy = x[b, 1] - x[a, 1]
    dz = x[b, 2] - x[a, 2]
    r2 = dx * dx + dy * dy + dz * dz
    rsum = radius[a] + radius[b]
    if not r2 < rsum * rsum:    # a non-finite distance is no contact
        return (False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False)
    if r2 == 0.0:
        return (False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, True)
    res = overlap_pair(a, b, dx, dy, dz, r2, v, w, radius, mass, mat, e_tab, g_tab, prm, opt,
                       sx, sy, sz)
    return (True, res[0], res[1], res[2], res[3], res[4], res[5], res[6], res[7], res[8],
            res[9], res[10], res[11], False)


def overlap_pair(a, b, dx, dy, dz, r2, v, w, radius, mass, mat, e_tab, g_tab, prm, opt, sx, sy,
                 sz):
    """The law of the pair (a, b), a having the lower global id, at separation (dx, dy, dz) =
    x_b - x_a (m), r2 = |x_b - x_a|^2 with 0 < r2 < (R_a + R_b)^2 (the caller has tested it).
    Returns :func:`laws.contact`'s (fx, fy, fz, tax, tay, taz, tbx, tby, tbz, sx, sy, sz).

    One exit: the CPU pair pass, which tests the overlap itself, calls this rather than
    :func:`pair`, whose three tuple-returning exits numba compiles into slower code."""
    ra = radius[a]
    rb = radius[b]
    rsum = ra + rb
    r = math.sqrt(r2)
    inv_r = 1.0 / r     # one division for the three components
    nx = dx * inv_r
    ny = dy * inv_r
    nz = dz * inv_r
    delta = rsum - r
    r_star = ra * rb / rsum
    m_star = reduced_mass(mass[a], mass[b])
    ia = mat[a]
    ib = mat[b]
    return contact(
        opt[O_LAW], e_tab[ia, ib], g_tab[ia, ib], r_star, m_star, prm[P_KN], prm[P_KT],
        prm[P_BETA], prm[P_DAMP_N], prm[P_DAMP_T], prm[P_MU], prm[P_MUR], opt[O_CLIP] != 0,
        opt[O_DAMP] != 0, opt[O_HISTORY] != 0, opt[O_UPDATE] != 0, opt[O_CAP_TOTAL] != 0, prm[P_DT],
        (nx, ny, nz), delta, ra - 0.5 * delta, rb - 0.5 * delta,
        (v[a, 0] - v[b, 0], v[a, 1] - v[b, 1], v[a, 2] - v[b, 2]),
        (w[a, 0], w[a, 1], w[a, 2]), (w[b, 0], w[b, 1], w[b, 2]), (sx, sy, sz))


def clear_entry(k, history, spring, touching):
    """Entry k is out of contact: no touch, no spring."""
    touching[k] = 0
    if history:
        spring[k, 0] = 0.0
        spring[k, 1] = 0.0
        spring[k, 2] = 0.0


def pair_at_entry(k, a, b, gi, gj, x, v, w, radius, mass, mat, e_tab, g_tab, prm, opt, history,
                  spring, touching, status):
    """Evaluate the pair (a, b) of entry k from its spring, report coincident centres, and
    leave entry k's touch flag and spring updated; returns :func:`pair`'s tuple."""
    sx = 0.0
    sy = 0.0
    sz = 0.0
    if history:
        sx = spring[k, 0]
        sy = spring[k, 1]
        sz = spring[k, 2]
    res = pair(a, b, x, v, w, radius, mass, mat, e_tab, g_tab, prm, opt, sx, sy, sz)
    if res[13]:
        status[0] = STATUS_COINCIDENT
        status[1] = min(gi, gj)
    if not res[0]:
        clear_entry(k, history, spring, touching)
        return res
    touching[k] = 1
    if history:
        spring[k, 0] = res[10]
        spring[k, 1] = res[11]
        spring[k, 2] = res[12]
    return res


def pair_pass_entry(k, i, gid, x, v, w, radius, mass, mat, nbr, nbr_gid, mirror, e_tab, g_tab,
                    prm, opt, spring, pair_f, pair_t, touching, status):
    """Pass 1 of ``two_pass`` for entry k of row i, a pair that row i computes: each side's
    force and torque stored at its own entry (row i's at k, its owned partner's at the
    mirror entry, the force negated), with both entries' touch flags and springs (the
    partner's a copy), so that pass 2 reads only a row's own entries; both entries cleared
    when the spheres do not overlap."""
    history = opt[O_HISTORY] != 0
    j = nbr[k]
    gi = gid[i]
    gj = nbr_gid[k]
    mk = mirror[k]              # -1: the partner is a ghost, whose row is on another rank
    # int64 on both sides: a CPU prange index may be unsigned, and int64/uint64 unify
    # to float
    if gi < gj:
        a = np.int64(i)
        b = np.int64(j)
    else:
        a = np.int64(j)
        b = np.int64(i)
    if not overlapping(a, b, x, radius):
        clear_entry(k, history, spring, touching)
        if mk >= 0:
            clear_entry(mk, history, spring, touching)
        return
    res = pair_at_entry(k, a, b, gi, gj, x, v, w, radius, mass, mat, e_tab, g_tab, prm, opt,
                        history, spring, touching, status)
    if mk >= 0:
        touching[mk] = touching[k]
        if history:
            spring[mk, 0] = spring[k, 0]
            spring[mk, 1] = spring[k, 1]
            spring[mk, 2] = spring[k, 2]
    if not res[0]:
        return
    # res: the force on a (1-3), the torques on a (4-6) and on b (7-9)
    if gi < gj:                 # row i is a
        fx, fy, fz = res[1], res[2], res[3]
        tix, tiy, tiz = res[4], res[5], res[6]
        tjx, tjy, tjz = res[7], res[8], res[9]
    else:
        fx, fy, fz = -res[1], -res[2], -res[3]
        tix, tiy, tiz = res[7], res[8], res[9]
        tjx, tjy, tjz = res[4], res[5], res[6]
    pair_f[k, 0] = fx
    pair_f[k, 1] = fy
    pair_f[k, 2] = fz
    pair_t[k, 0] = tix
    pair_t[k, 1] = tiy
    pair_t[k, 2] = tiz
    if mk >= 0:
        pair_f[mk, 0] = -fx
        pair_f[mk, 1] = -fy
        pair_f[mk, 2] = -fz
        pair_t[mk, 0] = tjx
        pair_t[mk, 1] = tjy
        pair_t[mk, 2] = tjz


def computes_entry(k, i, n_rows, gid, nbr, nbr_gid):
    """Whether row i computes the pair of its entry k in ``two_pass``: its partner has a
    higher id, or is a ghost (whose own row is on another rank)."""
    return gid[i] <= nbr_gid[k] or nbr[k] >= n_rows


def gather_pass_row(i, offsets, touching, pair_f, pair_t, force, torque):
    """Pass 2 of ``two_pass`` for row i: sum the forces and torques that pass 1 left at its
    entries, in ascending partner id, into force[i], torque[i] (overwritten: contacts are the
    first force stage)."""
    fx = 0.0
    fy = 0.0
    fz = 0.0
    tx = 0.0
    ty = 0.0
    tz = 0.0
    for k in range(offsets[i], offsets[i + 1]):
        if touching[k] == 0:
            continue
        fx += pair_f[k, 0]
        fy += pair_f[k, 1]
        fz += pair_f[k, 2]
        tx += pair_t[k, 0]
        ty += pair_t[k, 1]
        tz += pair_t[k, 2]
    force[i, 0] = fx
    force[i, 1] = fy
    force[i, 2] = fz
    torque[i, 0] = tx
    torque[i, 1] = ty
    torque[i, 2] = tz


def gather_contacts_row(i, gid, x, v, w, radius, mass, mat, offsets, nbr, nbr_gid, e_tab,
                        g_tab, prm, opt, spring, touching, force, torque, status):
    """The ``gather`` kernel's row i: it evaluates all of its pairs itself. Both sides
    evaluate the canonical pair from identical inputs, so their forces are exact negatives and
    their springs identical copies."""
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
        if lower:
            a = np.int64(i)
            b = np.int64(j)
        else:
            a = np.int64(j)
            b = np.int64(i)
        res = pair_at_entry(k, a, b, gi, gj, x, v, w, radius, mass, mat, e_tab, g_tab, prm, opt,
                            history, spring, touching, status)
        if not res[0]:
            continue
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
    force[i, 0] = fx
    force[i, 1] = fy
    force[i, 2] = fz
    torque[i, 0] = tx
    torque[i, 1] = ty
    torque[i, 2] = tz


# --- guards ---------------------------------------------------------------------------------

def guard_row(i, x, v, w, radius, gid, lo, hi, geo, offsets, nbr, nbr_gid, touching):
    """Particle i: (code, ratio) with code 1 non-finite state, 2 outside the domain, and ratio
    the largest overlap over the smaller radius (pairs counted at their higher id, and
    analytic walls). ``touching``, where not empty, holds the pair pass's flags at these very
    positions: every kernel leaves the higher-id row's entry of a pair exact, so an entry
    flagged 0 is out of contact and its partner's row is not read (on the chute, 4 of 5
    entries); empty, every entry is measured."""
    c = 0
    for d in range(3):
        s = x[i, d] + v[i, d] + w[i, d]
        if not math.isfinite(s):
            c = 1
        elif c == 0 and (x[i, d] < lo[d] or x[i, d] > hi[d]):
            c = 2
    best = 0.0
    ri = radius[i]
    for q in range(geo.shape[0]):
        dd = slot_gap(i, x, geo, q)[0]
        best = max(best, (ri - dd) / ri)
    gi = gid[i]
    flagged = touching.shape[0] != 0
    for k in range(offsets[i], offsets[i + 1]):
        if gi < nbr_gid[k] or (flagged and touching[k] == 0):
            continue
        j = nbr[k]
        r2, rs = separation_sq(i, j, x, radius)
        if r2 < rs * rs:
            best = max(best, (rs - math.sqrt(r2)) / min(ri, radius[j]))
    return c, best


def kinetic_terms(i, mass, radius, v, w):
    """(1/2 m v^2, 1/2 I omega^2) of row i with I = 2/5 m R^2 (J), in float64; none for a
    fixed particle (negative mass), which does not move."""
    m = np.float64(mass[i])
    if m < 0.0:
        return 0.0, 0.0
    r = np.float64(radius[i])
    vx = np.float64(v[i, 0])
    vy = np.float64(v[i, 1])
    vz = np.float64(v[i, 2])
    wx = np.float64(w[i, 0])
    wy = np.float64(w[i, 1])
    wz = np.float64(w[i, 2])
    return (0.5 * m * (vx * vx + vy * vy + vz * vz),
            0.5 * (0.4 * m * r * r) * (wx * wx + wy * wy + wz * wz))


def overlapping_above(i, gid, x, radius, offsets, nbr, nbr_gid):
    """Row i's overlapping pairs with a higher-id partner (0 < |x_j - x_i|^2 < (R_i +
    R_j)^2, the pair pass's own test): summed over the rows, each pair once."""
    c = 0
    gi = gid[i]
    for k in range(offsets[i], offsets[i + 1]):
        if gi > nbr_gid[k]:
            continue
        r2, rsum = separation_sq(i, nbr[k], x, radius)
        if r2 < rsum * rsum and r2 != 0.0:
            c += 1
    return c


def reduced_mass(ma, mb):
    """m* = m_a m_b / (m_a + m_b) (kg); where one partner is fixed (its mass negative:
    infinite in the law), the other's mass, as for a wall (and as LAMMPS' pair gran styles
    with ``fix freeze``)."""
    if ma < 0.0:
        return mb
    if mb < 0.0:
        return ma
    return ma * mb / (ma + mb)


def on_quantum(value, q):
    """``value`` rounded to the nearest multiple of q where q > 0 (the quantum of a periodic
    axis, a power of two: the multiple is exact), else ``value`` itself. A drift rounded so
    moves a fixed-point coordinate by whole quanta, exactly (demflow.geometry.periodic)."""
    if q > 0.0:
        return math.floor(value / q + 0.5) * q
    return value


def on_quantum_inv(value, q, inv_q):
    """:func:`on_quantum` with inv_q = 1/q given: q a power of two, value * inv_q is value / q
    exactly, without a division per call (three per particle and step cost the first Verlet
    half 40 % of its time on a periodic chute)."""
    if q > 0.0:
        return np.floor(value * inv_q + 0.5) * q
    return value


def leaving(i, x, lo, hi, boxes, cylinders):
    """Whether row i's centre is past an open face (x_a < lo_a or x_a > hi_a; -inf, +inf
    where the face is closed), inside a box region (boxes (B, 2, 3), m) or inside a cylinder
    region (cylinders (C, 9): point, unit axis, radius, length lo, hi; m): an outlet takes
    it (demflow.stages.flows)."""
    gone = False
    for a in range(3):
        if x[i, a] < lo[a] or x[i, a] > hi[a]:
            gone = True
    for b in range(boxes.shape[0]):
        inside = True
        for a in range(3):
            if x[i, a] < boxes[b, 0, a] or x[i, a] > boxes[b, 1, a]:
                inside = False
        if inside:
            gone = True
    for c in range(cylinders.shape[0]):
        rx = x[i, 0] - cylinders[c, 0]
        ry = x[i, 1] - cylinders[c, 1]
        rz = x[i, 2] - cylinders[c, 2]
        t = rx * cylinders[c, 3] + ry * cylinders[c, 4] + rz * cylinders[c, 5]
        px = rx - t * cylinders[c, 3]
        py = ry - t * cylinders[c, 4]
        pz = rz - t * cylinders[c, 5]
        if (cylinders[c, 7] <= t and t <= cylinders[c, 8]
                and px * px + py * py + pz * pz <= cylinders[c, 6] * cylinders[c, 6]):
            gone = True
    return gone


def separation_sq(i, j, x, radius):
    """(|x_j - x_i|^2, R_i + R_j) of rows i and j (m^2, m): the pair overlaps when the first
    is below the square of the second (and not zero: coincident centres have no normal)."""
    dx = x[j, 0] - x[i, 0]
    dy = x[j, 1] - x[i, 1]
    dz = x[j, 2] - x[i, 2]
    return dx * dx + dy * dy + dz * dz, radius[i] + radius[j]


ROW_FUNCTIONS = (cell_of, neighbours_of, sort_row, computed_pairs, entry_of, mirrors_of,
                 remap_row, overlapping, overlap_pair,
                 pair, clear_entry, pair_at_entry, pair_pass_entry, computes_entry,
                 gather_pass_row, gather_contacts_row,
                 separation_sq, kinetic_terms, overlapping_above, guard_row, on_quantum,
                 on_quantum_inv, reduced_mass, leaving)
