"""CPU kernels (numba ``prange``, thread per particle, no atomics, no fastmath).

Each kernel is a loop over the row functions of :mod:`demflow.kernels.rows`, which the CUDA
backend runs as well. Determinism: every pair is evaluated once in canonical orientation
(lower global id first) by :func:`demflow.kernels.laws.contact`; each particle sums its
contacts in ascending partner global id, then walls in their listed order, then gravity. No
sum depends on the thread count, the particle order or the rebuild schedule.

Two equivalent contact kernels (identical bits, different cost):

* ``two_pass``: :func:`pair_pass` evaluates each pair once, at the entry of the higher-id
  particle (or at the owned side of a pair with a ghost), which adds its side at once (its
  lower-id partners come first in its sum) and stores the lower-id particle's side in a pair
  buffer; :func:`gather_pass` then adds each particle's higher-id partners from the buffer.
* ``gather``: :func:`gather_contacts` evaluates each pair from both sides (twice the law work,
  no pair buffer).
"""

from __future__ import annotations

import numpy as np
from numba import prange

from .dispatch import STREAMING_MIN, jit, parallel_kernel

from . import jitable  # noqa: F401  (registers the law and row functions)
from . import laws, rows, wall_rows
from .rows import (O_CAP_TOTAL, O_CLIP, O_DAMP, O_HISTORY, O_LAW, O_UPDATE,  # noqa: F401
                   P_BETA, P_DAMP_N, P_DAMP_T, P_DT, P_KN, P_KT, P_MU, P_MUR, STATUS_COINCIDENT,
                   STATUS_OK)


# The contact and wall kernels keep their row bodies in their loops (the CUDA backend runs the
# same bodies from rows.py): on the CPU, numba compiles a call of the law from inside a
# registered row function ~7x slower than the same call written in the loop (measured on the
# wall kernel: 5.6 ms against 0.6 ms for 32,000 particles). tests/gpu holds the two backends
# to the same results (1e-14 relative, float64).

_pair = jit(rows.pair, inline=True)
_overlap_pair = jit(rows.overlap_pair, inline=True)
_clear_entry = jit(rows.clear_entry, inline=True)
_kinetic_terms = jit(rows.kinetic_terms, inline=True)
_overlapping_above = jit(rows.overlapping_above, inline=True)


@jit(inline=True)
def _clear_pair(k, s, history, spring, touching):
    """Entry k, whose pair's spring is row s, is out of contact: no touch, no spring."""
    touching[k] = 0
    if history:
        spring[s, 0] = 0.0
        spring[s, 1] = 0.0
        spring[s, 2] = 0.0


# options of pair_pass that a specialisation binds as constants (-1: read from the arguments)
_HISTORY = -1
_GHOSTS = -1


@parallel_kernel
def pair_pass(n_rows, gid, x, v, w, radius, mass, mat, offsets, split, compute_end, ghosts, nbr,
              slot, buffer_slot, e_tab, g_tab, prm, opt, spring, pair_buf, touching, status,
              force, torque):
    """Pass 1 of ``two_pass``: every pair once, at its computing entry k (the higher-id
    particle's, or the owned side of a pair with a ghost). Row i's entries below split[i]
    (its lower-id partners) come first in its ascending-id sum, so i adds its own side of
    those pairs at once and writes the partial sum to force[i], torque[i] (N, N m; overwritten:
    contacts are the first force stage). The lower-id particle's side (its force and torque)
    goes to buffer row buffer_slot[k], for :func:`gather_pass` to add in its turn (the
    buffer is in the gather's order: this pass writes it scattered, the gather reads it in
    order, which cost less than the other way round on the chute); so does i's own
    side of a pair with a higher-id ghost, which comes after. A pair out of contact stores
    zeros, so that the gather adds it without a test: x + 0.0 is x for every partial sum
    (which starts at +0.0 and so is never -0.0); a skipped term leaves i's sum as x - 0.0
    would. A pair out of contact at this pass and the last (touching[k] == 0) is left as it
    is: its spring and buffer row are zero already. Entries from split[i] on are computed
    here only for ghost partners (``ghosts``: the rank has some), and only up to
    compute_end[i], the row's end where a higher-id partner is a ghost, else split[i]. The
    pair's tangential spring is kept in row slot[k] of ``spring``
    (NeighbourList.pair_springs; the lower-id particle's view)."""
    # a specialisation (kernels/specialize.py) fixes both at compilation
    history = opt[O_HISTORY] != 0 if _HISTORY < 0 else _HISTORY == 1
    with_ghosts = ghosts if _GHOSTS < 0 else _GHOSTS == 1
    for i in prange(n_rows):
        mid = split[i]
        last = compute_end[i] if with_ghosts else mid
        fx = 0.0
        fy = 0.0
        fz = 0.0
        tx = 0.0
        ty = 0.0
        tz = 0.0
        for e in range(offsets[i], last):
            # the arrays are indexed with unsigned integers: numba wraps a signed index that
            # may be negative around the array's end, a test and an add per index (the pass
            # ran 4-7 % faster so on the chute benchmark, same bits); e, i, j stay signed for
            # the comparisons (int64 and uint64 unify to float)
            k = np.uint64(e)
            j = nbr[k]
            higher = with_ghosts and e >= mid       # j has the higher id: i is the pair's a
            if higher and j < n_rows:
                continue  # computed by j
            s = np.uint64(slot[k])
            if higher:
                a = np.uint64(i)
                b = np.uint64(j)
            else:
                a = np.uint64(j)
                b = np.uint64(i)
            dx = x[b, 0] - x[a, 0]
            dy = x[b, 1] - x[a, 1]
            dz = x[b, 2] - x[a, 2]
            r2 = dx * dx + dy * dy + dz * dz
            rsum = radius[a] + radius[b]
            # not (r2 < ...): a non-finite distance is no contact, so that the guards name
            # the particle that went non-finite, not its partners
            if not r2 < rsum * rsum or r2 == 0.0:
                if r2 == 0.0:
                    status[0] = STATUS_COINCIDENT
                    status[1] = min(gid[i], gid[j])
                # a pair that did not touch at the last pass holds a zero spring and a zero
                # buffer row already: most entries of a list with skin, whose 72 bytes of
                # stores are saved (a new list flags every entry, see ContactSearch)
                if touching[k]:
                    _clear_pair(k, s, history, spring, touching)
                    if not (higher or j < n_rows):
                        continue  # a lower-id ghost's side is stored nowhere
                    b_row = np.uint64(buffer_slot[k])
                    for c in range(6):
                        pair_buf[b_row, c] = 0.0
                continue
            sx = 0.0
            sy = 0.0
            sz = 0.0
            if history:
                sx = spring[s, 0]
                sy = spring[s, 1]
                sz = spring[s, 2]
            res = _overlap_pair(a, b, dx, dy, dz, r2, v, w, radius, mass, mat, e_tab, g_tab, prm,
                                opt, sx, sy, sz)
            touching[k] = 1
            if history:
                spring[s, 0] = res[9]
                spring[s, 1] = res[10]
                spring[s, 2] = res[11]
            if not higher:
                # i is b: minus the pair force, b's torque, in i's sum now
                fx -= res[0]
                fy -= res[1]
                fz -= res[2]
                tx += res[6]
                ty += res[7]
                tz += res[8]
                if j >= n_rows:
                    continue  # the ghost's side is its own rank's
            b_row = np.uint64(buffer_slot[k])
            pair_buf[b_row, 0] = res[0]
            pair_buf[b_row, 1] = res[1]
            pair_buf[b_row, 2] = res[2]
            pair_buf[b_row, 3] = res[3]
            pair_buf[b_row, 4] = res[4]
            pair_buf[b_row, 5] = res[5]
        force[i, 0] = fx
        force[i, 1] = fy
        force[i, 2] = fz
        torque[i, 0] = tx
        torque[i, 1] = ty
        torque[i, 2] = tz


@parallel_kernel
def gather_pass(n_rows, offsets, split, buffer_base, pair_buf, force, torque):
    """Pass 2 of ``two_pass``: each particle continues its sum from :func:`pair_pass` with
    its higher-id partners, in ascending id: each adds the pair force on the lower-id
    particle and its torque (zeros out of contact), which row i's higher-id entries find in
    buffer rows buffer_base[i] on, in order (cells.buffer_slots): the pass reads the buffer
    front to back, 48 bytes per entry of the rows' higher-id halves. See
    rows.gather_pass_row (the GPU's form, summing a row's every entry)."""
    for i in prange(n_rows):
        mid = split[i]
        end = offsets[i + 1]
        if mid == end:
            continue
        fx = force[i, 0]
        fy = force[i, 1]
        fz = force[i, 2]
        tx = torque[i, 0]
        ty = torque[i, 1]
        tz = torque[i, 2]
        base = buffer_base[i] - mid
        for k in range(mid, end):
            s = np.uint64(base + k)
            fx += pair_buf[s, 0]
            fy += pair_buf[s, 1]
            fz += pair_buf[s, 2]
            tx += pair_buf[s, 3]
            ty += pair_buf[s, 4]
            tz += pair_buf[s, 5]
        force[i, 0] = fx
        force[i, 1] = fy
        force[i, 2] = fz
        torque[i, 0] = tx
        torque[i, 1] = ty
        torque[i, 2] = tz


@parallel_kernel
def gather_contacts(n_rows, gid, x, v, w, radius, mass, mat, offsets, nbr, nbr_gid, e_tab, g_tab,
                    prm, opt, spring, touching, force, torque, status):
    """The ``gather`` kernel: each particle evaluates all of its pairs itself (both sides
    evaluate the canonical pair from identical inputs; :func:`rows.gather_contacts_row`, the
    CUDA kernel's row too)."""
    for i in prange(n_rows):
        rows.gather_contacts_row(i, gid, x, v, w, radius, mass, mat, offsets, nbr, nbr_gid,
                                 e_tab, g_tab, prm, opt, spring, touching, force, torque, status)


def wall_forces(n_listed, rows_, x, v, w, radius, mass, mat, geo, e_wall, g_wall, prm, opt,
                wall_spring, wall_touch, tri_f, tri_i, verts, vert_off, vert_adj, mesh_motion,
                tri_off, tri_list, mesh_hist, mesh_tag, force, torque, loads):
    """Walls (kernel 4) for the listed rows: force[i] += the sum over the analytic walls in
    their listed order, then the mesh contacts in ascending triangle id
    (:func:`wall_rows.wall_row`), torque likewise. ``rows_`` holds the rows that can reach a
    wall before the next list build (:func:`near_walls`), or every row. Gravity follows in
    :func:`body_force`, so each sum runs as on the GPU: contacts, walls, then m g. With
    ``loads`` (n_listed, walls, 6) not empty, each wall's share of each row's contacts goes
    to it (the walls' loads, :mod:`demflow.diagnostics`).

    Without meshes (``tri_off`` empty) the analytic walls' kernel runs: the mesh code inlined
    into the same loop made the plane walls 3x slower (tools/bench_walls.py)."""
    if tri_off.shape[0] == 0:
        analytic_wall_forces(n_listed, rows_, x, v, w, radius, mass, mat, geo, e_wall, g_wall,
                             prm, opt, wall_spring, wall_touch, force, torque, loads)
    else:
        mesh_wall_forces(n_listed, rows_, x, v, w, radius, mass, mat, geo, e_wall, g_wall, prm,
                         opt, wall_spring, wall_touch, tri_f, tri_i, verts, vert_off, vert_adj,
                         mesh_motion, tri_off, tri_list, mesh_hist, mesh_tag, force, torque,
                         loads)


@parallel_kernel
def analytic_wall_forces(n_listed, rows_, x, v, w, radius, mass, mat, geo, e_wall, g_wall, prm,
                         opt, wall_spring, wall_touch, force, torque, loads):
    """:func:`wall_forces` for scenes without meshes (:func:`wall_rows.analytic_walls_row`)."""
    for t in prange(n_listed):
        i = rows_[t]
        res = wall_rows.analytic_walls_row(i, x, v, w, radius, mass, mat, geo, e_wall, g_wall,
                                           prm, opt, wall_spring, wall_touch, t, loads)
        force[i, 0] += res[0]
        force[i, 1] += res[1]
        force[i, 2] += res[2]
        torque[i, 0] += res[3]
        torque[i, 1] += res[4]
        torque[i, 2] += res[5]


@parallel_kernel
def mesh_wall_forces(n_listed, rows_, x, v, w, radius, mass, mat, geo, e_wall, g_wall, prm, opt,
                     wall_spring, wall_touch, tri_f, tri_i, verts, vert_off, vert_adj,
                     mesh_motion, tri_off, tri_list, mesh_hist, mesh_tag, force, torque, loads):
    """:func:`wall_forces` for scenes with meshes (:func:`wall_rows.wall_row`)."""
    for t in prange(n_listed):
        i = rows_[t]
        res = wall_rows.wall_row(i, x, v, w, radius, mass, mat, geo, e_wall, g_wall, prm, opt,
                                 wall_spring, wall_touch, tri_f, tri_i, verts, vert_off,
                                 vert_adj, mesh_motion, tri_off, tri_list, mesh_hist, mesh_tag,
                                 t, loads)
        force[i, 0] += res[0]
        force[i, 1] += res[1]
        force[i, 2] += res[2]
        torque[i, 0] += res[3]
        torque[i, 1] += res[4]
        torque[i, 2] += res[5]


@jit
def near_walls(n, x, radius, reach, geo, wall_touch, tri_off, mesh_tag):
    """The rows (int32, ascending) that touch a wall, have mesh candidates or mesh history,
    or lie closer to an analytic wall than r_i + ``reach`` (m).

    With ``reach`` the list's skin, a row not flagged cannot touch a wall before the next
    build: the build comes before any particle or wall moves skin/2 (Verlet 1967), and the
    distance to a wall changes by at most the two displacements. Flagging costs the wall tests
    of one step, once per build instead of every step.
    """
    near = np.empty(n, dtype=np.int32)
    count = 0
    meshes = tri_off.shape[0] > 0
    for i in range(n):
        r = radius[i] + reach
        flag = wall_touch[i] != 0
        for q in range(geo.shape[0]):
            if r > wall_rows.slot_gap(i, x, geo, q)[0]:
                flag = True
        if meshes:
            if tri_off[i + 1] > tri_off[i]:
                flag = True
            for s in range(mesh_tag.shape[1]):
                if mesh_tag[i, s] != 0:
                    flag = True
        if flag:
            near[count] = i
            count += 1
    return near[:count].copy()


# The streaming kernels keep their few lines here (and in cuda.py): called per row, even
# inlined, a row function costs numba ~30 ns in argument handling, more than their work.

@parallel_kernel(min_rows=STREAMING_MIN)
def body_force(n, mass, g, force, assign):
    """Gravity: F += m g (N); none on a fixed particle (negative mass), which it could not
    move."""
    for i in prange(n):
        m = max(mass[i], 0.0)
        for d in range(3):
            if assign:
                force[i, d] = m * g[d]
            else:
                force[i, d] += m * g[d]


@parallel_kernel(min_rows=STREAMING_MIN)
def verlet_first(n, x, v, w, force, torque, inv_mass, inv_inertia, dt, rotate, x_ref, quantum):
    """First half of velocity Verlet: v += F/m dt/2, x += v dt, omega += T/I dt/2; along a
    periodic axis (quantum[d] > 0, m) the drift is rounded to the axis's quantum, so that
    the fixed-point coordinate moves exactly (:func:`rows.on_quantum`).

    Returns the largest squared displacement since the last list build (m^2), for the
    rebuild decision, in the same pass over x (max is exact in any order).
    """
    half = 0.5 * dt
    moved = 0.0
    # the quanta and their inverses in locals: loaded from the array in the loop, they could
    # alias x or v for the compiler, which would divide anew for every particle
    q = (quantum[0], quantum[1], quantum[2])
    inv_q = (1.0 / q[0] if q[0] > 0.0 else 0.0, 1.0 / q[1] if q[1] > 0.0 else 0.0,
             1.0 / q[2] if q[2] > 0.0 else 0.0)
    for i in prange(n):
        a = half * inv_mass[i]
        d2 = 0.0
        for d in range(3):
            v[i, d] += a * force[i, d]
            x[i, d] += rows.on_quantum_inv(dt * v[i, d], q[d], inv_q[d])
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


@parallel_kernel(min_rows=STREAMING_MIN)
def verlet_final_gravity(n, v, w, force, torque, inv_mass, inv_inertia, mass, g, assign, dt,
                         rotate):
    """:func:`body_force` then :func:`verlet_final` in one pass over the rows: F += m g (or
    F = m g with ``assign``) stored, then v += F/m dt/2 from the stored F (so F and v have
    the bits of the two passes), omega += T/I dt/2."""
    half = 0.5 * dt
    for i in prange(n):
        m = max(mass[i], 0.0)
        a = half * inv_mass[i]
        for d in range(3):
            if assign:
                force[i, d] = m * g[d]
            else:
                force[i, d] += m * g[d]
            v[i, d] += a * force[i, d]
        if rotate:
            b = half * inv_inertia[i]
            for d in range(3):
                w[i, d] += b * torque[i, d]


@jit
def count_overlapping(n_rows, gid, x, radius, offsets, nbr, nbr_gid):
    """Number of overlapping pairs (0 < |x_j - x_i|^2 < (R_i + R_j)^2, the pair pass's own
    test), each counted on the rank that owns its lower id. From the positions alone, so it
    holds before any force pass (a resumed run's first snapshot) as after one."""
    c = 0
    for i in range(n_rows):
        c += _overlapping_above(i, gid, x, radius, offsets, nbr, nbr_gid)
    return c


@jit
def contacts_per_row(n_rows, x, radius, offsets, nbr, geo, out):
    """Each of the first n_rows particles' contacts: overlapping partners (the list holds
    every pair in both rows) and walls closer than its radius."""
    for i in range(n_rows):
        c = 0
        for k in range(offsets[i], offsets[i + 1]):
            r2, rs = rows.separation_sq(i, nbr[k], x, radius)
            if r2 < rs * rs and r2 != 0.0:
                c += 1
        for q in range(geo.shape[0]):
            if wall_rows.slot_gap(i, x, geo, q)[0] < radius[i]:
                c += 1
        out[i] = c


@jit
def contact_network(n_rows, gid, x, v, w, radius, mass, mat, offsets, nbr, nbr_gid, spring,
                    history, e_tab, g_tab, prm, opt, pairs, normal, tangential):
    """The touching pairs whose lower id is an owned row, evaluated by the contact law at the
    current state without advancing the springs (opt's update flag off): ids (lower first),
    the normal force's magnitude (N, > 0 pushing apart) and the tangential force on the lower
    id (N). Returns the pairs written; with empty outputs, only counts them."""
    m = 0
    room = pairs.shape[0]
    for i in range(n_rows):
        gi = gid[i]
        for k in range(offsets[i], offsets[i + 1]):
            if gi > nbr_gid[k]:
                continue
            j = nbr[k]
            r2, rs = rows.separation_sq(i, j, x, radius)
            if not (r2 < rs * rs and r2 != 0.0):
                continue
            if m < room:
                sx = spring[k, 0] if history else 0.0
                sy = spring[k, 1] if history else 0.0
                sz = spring[k, 2] if history else 0.0
                res = rows.pair(np.int64(i), np.int64(j), x, v, w, radius, mass, mat, e_tab,
                                g_tab, prm, opt, sx, sy, sz)
                inv_r = 1.0 / np.sqrt(r2)
                nx = (x[j, 0] - x[i, 0]) * inv_r
                ny = (x[j, 1] - x[i, 1]) * inv_r
                nz = (x[j, 2] - x[i, 2]) * inv_r
                fn = res[1] * nx + res[2] * ny + res[3] * nz
                pairs[m, 0] = gi
                pairs[m, 1] = nbr_gid[k]
                normal[m] = -fn
                tangential[m, 0] = res[1] - fn * nx
                tangential[m, 1] = res[2] - fn * ny
                tangential[m, 2] = res[3] - fn * nz
            m += 1
    return m


@jit
def pair_energy(n_rows, gid, x, radius, mat, offsets, nbr, nbr_gid, e_tab, linear, kn):
    """Elastic energy of the particle-particle contacts (J): 8/15 E* sqrt(R*) delta^2.5
    (Hertz, :func:`laws.hertz_elastic_energy`) or 1/2 kn delta^2 (``linear``), each pair
    once, by its lower id. One pass, no temporary arrays."""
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
                if linear:
                    total += 0.5 * kn * delta * delta
                else:
                    r_star = radius[i] * radius[j] / (radius[i] + radius[j])
                    total += laws.hertz_elastic_energy(e_tab[mat[i], mat[j]], r_star, delta)
    return total


@jit
def wall_energy(n, x, radius, mat, geo, e_wall, linear, kn):
    """(elastic energy (J), contacts) of the particle-wall contacts (analytic walls) of the
    first n rows: overlap delta = r - d with a wall at distance d; 8/15 E*_wall sqrt(r) delta^(5/2) for
    Hertz (:func:`laws.hertz_elastic_energy`, R* = r), 1/2 kn delta^2 for the linear law.
    One pass, no temporary arrays."""
    total = 0.0
    contacts = 0
    for i in range(n):
        r = np.float64(radius[i])
        for q in range(geo.shape[0]):
            delta = r - wall_rows.slot_gap(i, x, geo, q)[0]
            if delta > 0.0:
                contacts += 1
                if linear:
                    total += 0.5 * kn * delta * delta
                else:
                    total += laws.hertz_elastic_energy(e_wall[mat[i]], r, delta)
    return total, contacts


@jit
def mesh_energy(n, x, radius, mat, e_wall, linear, kn, tri_f, tri_i, verts, vert_off, vert_adj,
                tri_off, tri_list, per_row):
    """(elastic energy (J), contacts) of the mesh contacts of the first n rows, as the wall
    row finds them (:func:`wall_rows.triangle_contact`), with the energies of
    :func:`wall_energy`; with ``per_row`` of length n, adds each row's count to it."""
    total = 0.0
    contacts = 0
    for i in range(n):
        r = np.float64(radius[i])
        for e in range(tri_off[i], tri_off[i + 1]):
            c = wall_rows.triangle_contact(tri_list[e], x[i, 0], x[i, 1], x[i, 2], r, tri_f,
                                           tri_i, verts, vert_off, vert_adj)
            if not c[0]:
                continue
            contacts += 1
            if per_row.shape[0] == n:
                per_row[i] += 1
            delta = c[1]
            if linear:
                total += 0.5 * kn * delta * delta
            else:
                total += laws.hertz_elastic_energy(e_wall[mat[i]], r, delta)
    return total, contacts


@jit
def body_energies(n, mass, radius, x, v, w, g):
    """(1/2 m v^2, 1/2 I omega^2 with I = 2/5 m R^2, -m g . x) summed over the first n rows
    (J), in float64, in one pass without temporary arrays; fixed particles (negative mass)
    neither move nor change height, and count for none."""
    ke_t = 0.0
    ke_r = 0.0
    pe = 0.0
    for i in range(n):
        m = np.float64(mass[i])
        if m < 0.0:
            continue
        et, er = _kinetic_terms(i, mass, radius, v, w)
        ke_t += et
        ke_r += er
        pe -= m * (np.float64(x[i, 0]) * g[0] + np.float64(x[i, 1]) * g[1]
                   + np.float64(x[i, 2]) * g[2])
    return ke_t, ke_r, pe
