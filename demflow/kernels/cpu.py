"""CPU kernels (numba ``prange``, thread per particle, no atomics, no fastmath).

Each kernel is a loop over the row functions of :mod:`demflow.kernels.rows`, which the CUDA
backend runs as well. Determinism: every pair is evaluated once in canonical orientation
(lower global id first) by :func:`demflow.kernels.laws.contact`; each particle sums its
contacts in ascending partner global id, then walls in their listed order, then gravity. No
sum depends on the thread count, the particle order or the rebuild schedule.

Two equivalent contact kernels (identical bits, different cost):

* ``two_pass``: :func:`pair_pass` evaluates each pair once, at the entry of the lower-id
  particle (or at the owned side of a pair with a ghost), into a pair buffer;
  :func:`gather_pass` then sums each particle's contributions in row order.
* ``gather``: :func:`gather_contacts` evaluates each pair from both sides (twice the law work,
  no pair buffer).
"""

from __future__ import annotations

import numpy as np
from numba import prange

from .dispatch import STREAMING_MIN, jit, parallel_kernel

from . import jitable  # noqa: F401  (registers the law and row functions)
from . import laws, rows
from .rows import (O_CAP_TOTAL, O_CLIP, O_DAMP, O_HISTORY, O_LAW, O_UPDATE,  # noqa: F401
                   P_BETA, P_DT, P_KN, P_KT, P_MU, P_MUR, STATUS_COINCIDENT, STATUS_OK)


@parallel_kernel
def pair_pass(n_rows, gid, x, v, w, radius, mass, mat, offsets, nbr, nbr_gid, e_tab, g_tab,
              prm, opt, spring, pair_f, pair_ta, pair_tb, touching, status):
    """Pass 1 of ``two_pass``: every pair once, stored at its computing entry."""
    for i in prange(n_rows):
        rows.pair_pass_row(np.int64(i), n_rows, gid, x, v, w, radius, mass, mat, offsets, nbr,
                           nbr_gid, e_tab, g_tab, prm, opt, spring, pair_f, pair_ta, pair_tb,
                           touching, status)


@parallel_kernel
def gather_pass(n_rows, gid, offsets, nbr, nbr_gid, mirror, touching, pair_f, pair_ta, pair_tb,
                history, spring, force, torque):
    """Pass 2 of ``two_pass``: each particle sums its contacts in ascending partner id."""
    for i in prange(n_rows):
        rows.gather_pass_row(np.int64(i), n_rows, gid, offsets, nbr, nbr_gid, mirror, touching,
                             pair_f, pair_ta, pair_tb, history, spring, force, torque)


@parallel_kernel
def gather_contacts(n_rows, gid, x, v, w, radius, mass, mat, offsets, nbr, nbr_gid, e_tab, g_tab,
                    prm, opt, spring, touching, force, torque, status):
    """The ``gather`` kernel: each particle evaluates all of its pairs itself."""
    for i in prange(n_rows):
        rows.gather_contacts_row(np.int64(i), gid, x, v, w, radius, mass, mat, offsets, nbr,
                                 nbr_gid, e_tab, g_tab, prm, opt, spring, touching, force,
                                 torque, status)


@parallel_kernel
def wall_forces(n, x, v, w, radius, mass, mat, wall_point, wall_normal, e_wall, g_wall, prm, opt,
                wall_spring, wall_touch, g, gravity, force, torque, assign):
    """Planar walls and (with ``gravity``) m g: kernel 4 in one pass over the forces."""
    for i in prange(n):
        rows.wall_row(np.int64(i), x, v, w, radius, mass, mat, wall_point, wall_normal, e_wall,
                      g_wall, prm, opt, wall_spring, wall_touch, g, gravity, force, torque,
                      assign)


# The streaming kernels keep their few lines here (and in cuda.py): called per row, even
# inlined, a row function costs numba ~30 ns in argument handling, more than their work.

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
