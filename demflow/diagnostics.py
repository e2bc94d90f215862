"""Global totals of a state: energies (J) and contact counts.

E_kin = sum 1/2 m v^2, E_rot = sum 1/2 I omega^2 (I = 2/5 m R^2), E_pot = -sum m g . x,
E_el = sum over Hertz contacts 8/15 E* sqrt(R*) delta^(5/2) (or 1/2 kn delta^2 for the linear
law), particle-particle and particle-wall; tangential springs are not included.
"""

from __future__ import annotations

import numpy as np

from .kernels import cpu


def translational_energy(p, n=None) -> float:
    """This rank's sum 1/2 m v^2 over its first n (default: owned) particles (J)."""
    n = p.n_owned if n is None else n
    v = p.v[:n].astype(np.float64)
    return float(0.5 * np.sum(p.mass[:n].astype(np.float64) * np.einsum("ij,ij->i", v, v)))


def pair_contacts(state) -> int:
    """This rank's touching pairs, each counted on the rank that owns its lower id."""
    p, nl = state.particles, state.neighbours
    if nl is None or not nl.n_entries:
        return 0
    return int(cpu.count_touching(nl.n_rows, p.gid, nl.offsets, nl.nbr, nl.nbr_gid,
                                  nl.touching, nl.pair_springs))


def totals(state, ctx) -> dict:
    p = state.particles
    n = p.n_owned
    m = p.mass[:n].astype(np.float64)
    w = p.omega[:n].astype(np.float64)
    inertia = 0.4 * m * p.radius[:n].astype(np.float64) ** 2
    out = {
        "ke_trans": translational_energy(p),
        "ke_rot": float(0.5 * np.sum(inertia * np.einsum("ij,ij->i", w, w))),
        "pe_grav": float(-np.sum(m * (p.x[:n].astype(np.float64) @ np.asarray(ctx.gravity)))),
    }
    wall_delta = _wall_overlaps(state, ctx)
    out["pe_elastic"] = elastic_energy(state, ctx, wall_delta)
    out["contacts"] = pair_contacts(state)
    out["wall_contacts"] = int(np.sum(wall_delta > 0.0))
    if ctx.comm is not None and ctx.size > 1:
        from mpi4py import MPI

        keys = sorted(out)
        sums = ctx.comm.allreduce(np.array([float(out[k]) for k in keys]), op=MPI.SUM)
        out = {k: (int(v) if k in ("contacts", "wall_contacts") else float(v))
               for k, v in zip(keys, sums)}
    return out


def _wall_overlaps(state, ctx):
    p = state.particles
    n = p.n_owned
    if ctx.wall_points.shape[0] == 0:
        return np.zeros((n, 0))
    d = np.einsum("iqk,qk->iq", p.x[:n, None, :] - ctx.wall_points[None], ctx.wall_normals)
    return p.radius[:n, None] - d


def elastic_energy(state, ctx, wall_delta=None) -> float:
    p = state.particles
    n = p.n_owned
    t = ctx.tables
    nl = state.neighbours
    linear = ctx.scene.contact.law == "linear"
    total = 0.0
    if nl is not None and nl.n_entries:
        if linear:
            total += _linear_pair_energy(p, nl, float(t.prm[cpu.P_KN]))
        else:
            total += float(cpu.hertz_pair_energy(nl.n_rows, p.gid, p.x, p.radius, p.material,
                                                 nl.offsets, nl.nbr, nl.nbr_gid, t.e_star))
    delta = _wall_overlaps(state, ctx) if wall_delta is None else wall_delta
    if delta.size:
        dpos = np.where(delta > 0.0, delta, 0.0)
        r = p.radius[:n, None].astype(np.float64)
        if linear:
            total += float(np.sum(0.5 * t.prm[cpu.P_KN] * dpos ** 2))
        else:
            es = t.e_wall[p.material[:n]][:, None]
            total += float(np.sum(8.0 / 15.0 * es * np.sqrt(r) * dpos ** 2.5))
    return total


def _linear_pair_energy(p, nl, kn):
    row = np.repeat(np.arange(nl.n_rows), np.diff(nl.offsets))
    j = nl.nbr
    keep = p.gid[row] < nl.nbr_gid
    row, j = row[keep], j[keep]
    dist = np.linalg.norm(p.x[row].astype(np.float64) - p.x[j], axis=1)
    delta = np.maximum(p.radius[row] + p.radius[j] - dist, 0.0)
    return float(np.sum(0.5 * kn * delta ** 2))
