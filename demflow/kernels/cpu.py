"""CPU kernels (numba ``prange``, thread per particle, no atomics, no fastmath).

Determinism: every pair is evaluated once in canonical orientation (lower global id first)
by :func:`demflow.kernels.laws.contact`; each particle sums its contacts in ascending partner
global id, then walls in their listed order, then gravity. No sum depends on the thread count,
the particle order or the rebuild schedule.

Two equivalent contact kernels (identical bits, different cost):

* ``two_pass``: :func:`pair_pass` evaluates each pair once, at the entry of the lower-id
  particle (or at the owned side of a pair with a ghost), into a pair buffer;
  :func:`gather_pass` then sums each particle's contributions in row order.
* ``gather``: :func:`gather_contacts` evaluates each pair from both sides (twice the law work,
  no pair buffer).

Contact parameters travel in one float64 array ``prm`` and one int64 array ``opt`` (indices
below), so that a kernel's signature does not change when a law gains a parameter.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from .dispatch import STREAMING_MIN, jit, parallel_kernel

from . import jitable  # noqa: F401  (registers the law functions)
from . import laws

# prm: float parameters
P_KN, P_KT, P_BETA, P_MU, P_MUR, P_DT = range(6)
# opt: integer options
O_LAW, O_CLIP, O_DAMP, O_HISTORY, O_UPDATE, O_CAP_TOTAL = range(6)

# status codes written by kernels (status[0]); status[1] holds a particle global id
STATUS_OK = 0
STATUS_COINCIDENT = 1


@jit(inline=True)
def _overlapping(a, b, x, radius):
    """|x_b - x_a| < R_a + R_b: the cheap test that most entries of a list with skin fail."""
    dx = x[b, 0] - x[a, 0]
    dy = x[b, 1] - x[a, 1]
    dz = x[b, 2] - x[a, 2]
    rsum = radius[a] + radius[b]
    return dx * dx + dy * dy + dz * dz < rsum * rsum


@jit(inline=True)
def _pair(a, b, x, v, w, radius, mass, mat, e_tab, g_tab, prm, opt, sx, sy, sz):
    """Evaluate the pair (a, b), a having the lower global id.

    Returns (touching, fx, fy, fz, tax, tay, taz, tbx, tby, tbz, sx, sy, sz, coincident).
    """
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
    r = np.sqrt(r2)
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
    res = laws.contact(
        opt[O_LAW], e_tab[ia, ib], g_tab[ia, ib], r_star, m_star, prm[P_KN], prm[P_KT],
        prm[P_BETA], prm[P_MU], prm[P_MUR], opt[O_CLIP] != 0, opt[O_DAMP] != 0,
        opt[O_HISTORY] != 0, opt[O_UPDATE] != 0, opt[O_CAP_TOTAL] != 0, prm[P_DT],
        nx, ny, nz, delta, ra - 0.5 * delta, rb - 0.5 * delta,
        v[a, 0] - v[b, 0], v[a, 1] - v[b, 1], v[a, 2] - v[b, 2],
        w[a, 0], w[a, 1], w[a, 2], w[b, 0], w[b, 1], w[b, 2], sx, sy, sz)
    return (True, res[0], res[1], res[2], res[3], res[4], res[5], res[6], res[7], res[8],
            res[9], res[10], res[11], False)


@parallel_kernel
def pair_pass(n_rows, gid, x, v, w, radius, mass, mat, offsets, nbr, nbr_gid, e_tab, g_tab,
              prm, opt, spring, pair_f, pair_ta, pair_tb, touching, status):
    """Pass 1 of ``two_pass``: every pair once, stored at its computing entry."""
    history = opt[O_HISTORY] != 0
    for i in prange(n_rows):
        gi = gid[i]
        for k in range(offsets[i], offsets[i + 1]):
            j = nbr[k]
            gj = nbr_gid[k]
            if gi > gj and j < n_rows:
                continue  # computed by j
            # int64 casts: the prange index may be unsigned, and int64/uint64 unify to float
            if gi < gj:
                a = np.int64(i)
                b = np.int64(j)
            else:
                a = np.int64(j)
                b = np.int64(i)
            if not _overlapping(a, b, x, radius):
                touching[k] = 0
                if history:
                    spring[k, 0] = 0.0
                    spring[k, 1] = 0.0
                    spring[k, 2] = 0.0
                continue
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
                continue
            touching[k] = 1
            pair_f[k, 0] = res[1]
            pair_f[k, 1] = res[2]
            pair_f[k, 2] = res[3]
            pair_ta[k, 0] = res[4]
            pair_ta[k, 1] = res[5]
            pair_ta[k, 2] = res[6]
            pair_tb[k, 0] = res[7]
            pair_tb[k, 1] = res[8]
            pair_tb[k, 2] = res[9]
            if history:
                spring[k, 0] = res[10]
                spring[k, 1] = res[11]
                spring[k, 2] = res[12]


@parallel_kernel
def gather_pass(n_rows, gid, offsets, nbr, nbr_gid, mirror, touching, pair_f, pair_ta, pair_tb,
                history, spring, force, torque):
    """Pass 2 of ``two_pass``: each particle sums its contacts in ascending partner id.

    Overwrites force and torque (contacts are the first force stage); copies the canonical
    spring into the non-computing entry so that each particle carries its whole history.
    """
    for i in prange(n_rows):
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


@parallel_kernel
def gather_contacts(n_rows, gid, x, v, w, radius, mass, mat, offsets, nbr, nbr_gid, e_tab, g_tab,
                    prm, opt, spring, touching, force, torque, status):
    """The ``gather`` kernel: each particle evaluates all of its pairs itself.

    Both sides evaluate the canonical pair from identical inputs, so their forces are exact
    negatives and their springs identical copies.
    """
    history = opt[O_HISTORY] != 0
    for i in prange(n_rows):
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


@parallel_kernel
def wall_forces(n, x, v, w, radius, mass, mat, wall_point, wall_normal, e_wall, g_wall, prm, opt,
                wall_spring, wall_touch, g, gravity, force, torque, assign):
    """Planar walls: each wall is the partner b (infinite radius and mass, at rest).

    The normal from the particle to the wall is -wall_normal; overlap delta = R - d with d the
    signed distance from the plane. Adds to force and torque unless ``assign``; then, with
    ``gravity``, adds m g (kernel 4: walls and body forces in one pass over the forces).
    ``wall_touch`` holds one bit per wall in contact, so that the springs of walls out of
    contact are cleared once instead of being rewritten every step.
    """
    n_walls = wall_point.shape[0]
    history = opt[O_HISTORY] != 0
    for i in prange(n):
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
            res = laws.contact(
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


@parallel_kernel(min_rows=STREAMING_MIN)
def body_force(n, mass, g, force, assign):
    """Gravity: F += m g (N)."""
    for i in prange(n):
        for d in range(3):
            if assign:
                force[i, d] = mass[i] * g[d]
            else:
                force[i, d] += mass[i] * g[d]


@parallel_kernel(min_rows=STREAMING_MIN)
def verlet_first(n, x, v, w, force, torque, inv_mass, inv_inertia, dt, rotate, x_ref):
    """First half of velocity Verlet: v += F/m dt/2, x += v dt, omega += T/I dt/2.

    Returns the largest squared displacement since the last list build (m^2), for the
    rebuild decision, in the same pass over x (max is exact in any order).
    """
    half = 0.5 * dt
    moved = 0.0
    for i in prange(n):
        a = half * inv_mass[i]
        d2 = 0.0
        for d in range(3):
            v[i, d] += a * force[i, d]
            x[i, d] += dt * v[i, d]
            e = x[i, d] - x_ref[i, d]
            d2 += e * e
        moved = max(moved, d2)
        if rotate:
            b = half * inv_inertia[i]
            for d in range(3):
                w[i, d] += b * torque[i, d]
    return moved


@parallel_kernel(min_rows=STREAMING_MIN)
def verlet_final(n, v, w, force, torque, inv_mass, inv_inertia, dt, rotate):
    """Second half of velocity Verlet: v += F/m dt/2, omega += T/I dt/2."""
    half = 0.5 * dt
    for i in prange(n):
        a = half * inv_mass[i]
        for d in range(3):
            v[i, d] += a * force[i, d]
        if rotate:
            b = half * inv_inertia[i]
            for d in range(3):
                w[i, d] += b * torque[i, d]


@jit
def count_touching(n_rows, gid, offsets, nbr, nbr_gid, touching):
    """Number of touching pairs, each counted on the rank that owns its lower id."""
    c = 0
    for i in range(n_rows):
        gi = gid[i]
        for k in range(offsets[i], offsets[i + 1]):
            if gi < nbr_gid[k]:     # each pair once over all ranks: by its lower id
                c += touching[k]
    return c


@jit
def hertz_pair_energy(n_rows, gid, x, radius, mat, offsets, nbr, nbr_gid, e_tab):
    """Elastic energy of all Hertz particle-particle contacts, 8/15 E* sqrt(R*) delta^2.5 (J)."""
    total = 0.0
    for i in range(n_rows):
        gi = gid[i]
        for k in range(offsets[i], offsets[i + 1]):
            j = nbr[k]
            if gi > nbr_gid[k]:     # each pair once over all ranks: by its lower id
                continue
            r = np.sqrt((x[j, 0] - x[i, 0]) ** 2 + (x[j, 1] - x[i, 1]) ** 2
                        + (x[j, 2] - x[i, 2]) ** 2)
            delta = radius[i] + radius[j] - r
            if delta > 0.0:
                r_star = radius[i] * radius[j] / (radius[i] + radius[j])
                total += laws.hertz_elastic_energy(e_tab[mat[i], mat[j]], r_star, delta)
    return total
