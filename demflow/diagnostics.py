"""Global totals of a state: energies (J) and contact counts.

E_kin = sum 1/2 m v^2, E_rot = sum 1/2 I omega^2 (I = 2/5 m R^2), E_pot = -sum m g . x,
E_el = sum over Hertz contacts 8/15 E* sqrt(R*) delta^(5/2) (or 1/2 kn delta^2 for the linear
law), particle-particle and particle-wall; tangential springs are not included.
"""

from __future__ import annotations

import numpy as np

from .kernels import cpu

_NO_GRAVITY = np.zeros(3)   # body_energies' g where only the kinetic energy is wanted


def translational_energy(p, n=None) -> float:
    """This rank's sum 1/2 m v^2 over its first n (default: owned) particles (J)."""
    n = p.n_owned if n is None else n
    return float(cpu.body_energies(n, p.mass, p.radius, p.x, p.v, p.omega, _NO_GRAVITY)[0])


def pair_contacts(state) -> int:
    """This rank's touching pairs, each counted on the rank that owns its lower id."""
    p, nl = state.particles, state.neighbours
    if nl is None or not nl.n_entries:
        return 0
    return int(cpu.count_overlapping(nl.n_rows, p.gid, p.x, p.radius, nl.offsets, nl.nbr,
                                     nl.nbr_gid))


def totals(state, ctx) -> dict:
    p = state.particles
    ke_t, ke_r, pe_g = cpu.body_energies(p.n_owned, p.mass, p.radius, p.x, p.v, p.omega,
                                         np.asarray(ctx.gravity, dtype=np.float64))
    out = {"ke_trans": float(ke_t), "ke_rot": float(ke_r), "pe_grav": float(pe_g)}
    pe_walls, out["wall_contacts"] = _walls(state, ctx)
    out["pe_elastic"] = elastic_energy(state, ctx) + pe_walls
    out["contacts"] = pair_contacts(state)
    if ctx.comm is not None and ctx.size > 1:
        from mpi4py import MPI

        keys = sorted(out)
        sums = ctx.comm.allreduce(np.array([float(out[k]) for k in keys]), op=MPI.SUM)
        out = {k: (int(v) if k in ("contacts", "wall_contacts") else float(v))
               for k, v in zip(keys, sums)}
    return out


def _walls(state, ctx) -> tuple[float, int]:
    """(elastic energy (J), contacts) of this rank's particle-wall contacts."""
    p = state.particles
    if ctx.wall_points.shape[0] == 0:
        return 0.0, 0
    energy, contacts = cpu.wall_energy(p.n_owned, p.x, p.radius, p.material, ctx.wall_points,
                                       ctx.wall_normals, ctx.tables.e_wall,
                                       ctx.scene.contact.law == "linear",
                                       float(ctx.tables.prm[cpu.P_KN]))
    return float(energy), int(contacts)


def elastic_energy(state, ctx) -> float:
    """Elastic energy of this rank's particle-particle contacts (J)."""
    p = state.particles
    t = ctx.tables
    nl = state.neighbours
    if nl is None or not nl.n_entries:
        return 0.0
    if ctx.scene.contact.law == "linear":
        return _linear_pair_energy(p, nl, float(t.prm[cpu.P_KN]))
    return float(cpu.hertz_pair_energy(nl.n_rows, p.gid, p.x, p.radius, p.material,
                                       nl.offsets, nl.nbr, nl.nbr_gid, t.e_star))


def _linear_pair_energy(p, nl, kn):
    row = np.repeat(np.arange(nl.n_rows), np.diff(nl.offsets))
    j = nl.nbr
    keep = p.gid[row] < nl.nbr_gid
    row, j = row[keep], j[keep]
    dist = np.linalg.norm(p.x[row].astype(np.float64) - p.x[j], axis=1)
    delta = np.maximum(p.radius[row] + p.radius[j] - dist, 0.0)
    return float(np.sum(0.5 * kn * delta ** 2))


def warm(state, ctx) -> None:
    """Compile the kernels of :func:`totals` on no rows (a list with no entries yet would
    skip some of them until the first contact, inside the timed loop)."""
    p, nl, t = state.particles, state.neighbours, ctx.tables
    offsets = np.zeros(1, dtype=np.int64)
    nbr = nl.nbr[:0] if nl is not None else np.zeros(0, dtype=np.int32)
    none = np.zeros(0, dtype=np.int64)
    cpu.body_energies(0, p.mass, p.radius, p.x, p.v, p.omega, np.zeros(3))
    cpu.count_overlapping(0, p.gid, p.x, p.radius, offsets, nbr, none)
    if ctx.scene.contact.law != "linear":
        cpu.hertz_pair_energy(0, p.gid, p.x, p.radius, p.material, offsets, nbr, none,
                              t.e_star)
    if ctx.wall_points.shape[0]:
        cpu.wall_energy(0, p.x, p.radius, p.material, ctx.wall_points, ctx.wall_normals,
                        t.e_wall, ctx.scene.contact.law == "linear", float(t.prm[cpu.P_KN]))


def contact_counts(state, ctx) -> np.ndarray:
    """Contacts of each owned particle (partners and walls), in row order."""
    p, nl = state.particles, state.neighbours
    out = np.zeros(p.n_owned, dtype=np.int64)
    offsets = nl.offsets if nl is not None else np.zeros(p.n_owned + 1, dtype=np.int64)
    nbr = nl.nbr if nl is not None else np.zeros(0, dtype=np.int64)
    cpu.contacts_per_row(p.n_owned, p.x, p.radius, offsets, nbr, ctx.wall_points,
                         ctx.wall_normals, out)
    return out


def contact_network(state, ctx):
    """This rank's touching pairs (lower id owned here): (pairs (M, 2) int64, normal force
    (M,) N, tangential force on the lower id (M, 3) N), in the list's order."""
    from .kernels.rows import O_UPDATE

    p, nl, t = state.particles, state.neighbours, ctx.tables
    if nl is None or not nl.n_entries:
        return np.zeros((0, 2), np.int64), np.zeros(0), np.zeros((0, 3))
    opt = t.opt.copy()
    opt[O_UPDATE] = 0
    spring = nl.entry_springs() if ctx.history else np.zeros((0, 3), dtype=p.real)
    args = (p.n_owned, p.gid, p.x, p.v, p.omega, p.radius, p.mass, p.material, nl.offsets,
            nl.nbr, nl.nbr_gid, spring, bool(ctx.history and spring.shape[0]), t.e_star,
            t.g_star, t.prm, opt)
    m = cpu.contact_network(*args, np.zeros((0, 2), np.int64), np.zeros(0), np.zeros((0, 3)))
    pairs, normal, tangential = np.zeros((m, 2), np.int64), np.zeros(m), np.zeros((m, 3))
    cpu.contact_network(*args, pairs, normal, tangential)
    return pairs, normal, tangential
