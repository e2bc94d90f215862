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


def potential_gravity(ctx) -> np.ndarray:
    """The gravity (m/s^2) of the potential energy m g.x: along a periodic axis a height has
    no meaning (a particle wraps), so the potential counts only the other axes' components;
    the work of gravity along a periodic axis shows in the kinetic energy alone."""
    g = np.array(ctx.gravity, dtype=np.float64)
    if ctx.periodic is not None:
        g[list(ctx.periodic.axes)] = 0.0
    return g


def totals(state, ctx) -> dict:
    p = state.particles
    ke_t, ke_r, pe_g = cpu.body_energies(p.n_owned, p.mass, p.radius, p.x, p.v, p.omega,
                                         potential_gravity(ctx))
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
    if ctx.flows is not None:       # the same on every rank: not summed
        out.update(ctx.flows.totals(ctx.scene))
    return out


def _walls(state, ctx) -> tuple[float, int]:
    """(elastic energy (J), contacts) of this rank's particle-wall contacts."""
    p = state.particles
    if not ctx.walls.any:
        return 0.0, 0
    linear = ctx.scene.contact.law == "linear"
    kn = float(ctx.tables.prm[cpu.P_KN])
    energy, contacts = cpu.wall_energy(p.n_owned, p.x, p.radius, p.material, ctx.walls.geo,
                                       ctx.tables.e_wall, linear, kn)
    if ctx.walls.mesh is not None:
        e, c = cpu.mesh_energy(p.n_owned, p.x, p.radius, p.material, ctx.tables.e_wall, linear,
                               kn, *_mesh(state, ctx), np.zeros(0, dtype=np.int64))
        energy, contacts = energy + e, contacts + c
    return float(energy), int(contacts)


def _mesh(state, ctx):
    """The mesh arrays and each owned row's candidate triangles: the list's, or where the
    host list holds none for these rows (before a list build, or on a GPU rank, whose
    candidates live on the device) the triangles within R of each centre, found by the
    meshes' search grids (testing every triangle against every row instead took 24 s for
    169,680 spheres in the hopper's 1,920 triangles, against 0.07 s: tools/bench_totals.py)."""
    from .stages.walls import mesh_arrays

    m = mesh_arrays(ctx, state.neighbours)
    p = state.particles
    n = p.n_owned
    if m[6].shape[0] != n + 1:
        # a reach of a millionth of a radius: a contact (distance < R, as the wall row
        # rounds it) is then a candidate whatever the search's own rounding
        reach = 1e-6 * ctx.r_max
        tri_off, tri_list = ctx.walls.mesh.candidates(n, p.x, p.radius, reach,
                                                      ctx.r_max + reach)
        m = m[:6] + (tri_off, tri_list)
    return m[:5] + m[6:]


def elastic_energy(state, ctx) -> float:
    """Elastic energy of this rank's particle-particle contacts (J)."""
    p = state.particles
    t = ctx.tables
    nl = state.neighbours
    if nl is None or not nl.n_entries:
        return 0.0
    return float(cpu.pair_energy(nl.n_rows, p.gid, p.x, p.radius, p.material, nl.offsets,
                                 nl.nbr, nl.nbr_gid, t.e_star, ctx.scene.contact.law == "linear",
                                 float(t.prm[cpu.P_KN])))


def warm(state, ctx) -> None:
    """Compile the kernels of :func:`totals` on no rows (a list with no entries yet would
    skip some of them until the first contact, inside the timed loop)."""
    p, nl, t = state.particles, state.neighbours, ctx.tables
    offsets = np.zeros(1, dtype=np.int64)
    nbr = nl.nbr[:0] if nl is not None else np.zeros(0, dtype=np.int32)
    none = np.zeros(0, dtype=np.int64)
    cpu.body_energies(0, p.mass, p.radius, p.x, p.v, p.omega, np.zeros(3))
    cpu.count_overlapping(0, p.gid, p.x, p.radius, offsets, nbr, none)
    cpu.pair_energy(0, p.gid, p.x, p.radius, p.material, offsets, nbr, none, t.e_star,
                    ctx.scene.contact.law == "linear", float(t.prm[cpu.P_KN]))
    if ctx.walls.any:
        cpu.wall_energy(0, p.x, p.radius, p.material, ctx.walls.geo, t.e_wall,
                        ctx.scene.contact.law == "linear", float(t.prm[cpu.P_KN]))


def contact_counts(state, ctx) -> np.ndarray:
    """Contacts of each owned particle (partners and walls), in row order."""
    p, nl = state.particles, state.neighbours
    out = np.zeros(p.n_owned, dtype=np.int64)
    offsets = nl.offsets if nl is not None else np.zeros(p.n_owned + 1, dtype=np.int64)
    nbr = nl.nbr if nl is not None else np.zeros(0, dtype=np.int64)
    cpu.contacts_per_row(p.n_owned, p.x, p.radius, offsets, nbr, ctx.walls.geo, out)
    if ctx.walls.mesh is not None:
        cpu.mesh_energy(p.n_owned, p.x, p.radius, p.material, ctx.tables.e_wall, False, 0.0,
                        *_mesh(state, ctx), out)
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


def wall_loads(state, ctx) -> np.ndarray:
    """The force (N) and torque (N m) on every wall, (walls, 6): the analytic walls in their
    order, then one row per mesh. Each is the sum over its contacts of -F (the force on the
    particle) and of its moment about the wall's reference point (its rotation origin if it
    moves; a plane's point, a cylinder's axis point, or the origin for a mesh at rest), at the
    current state, the springs not advanced. Collective: the contributions are summed in
    ascending particle id on rank 0 (the same bits for any decomposition) and broadcast."""
    from .stages.walls import mesh_arrays

    walls = ctx.walls
    p = state.particles
    n = p.n_owned
    mesh = mesh_arrays(ctx, None)
    if walls.mesh is not None:
        tri_off, tri_list = walls.mesh.candidates(n, p.x, p.radius, 0.0, ctx.r_max)
        mesh = mesh[:6] + (tri_off, tri_list)
    rows = cpu.near_walls(n, p.x, p.radius, 0.0, walls.geo, p.wall_touch, mesh[6], p.mesh_tag)
    loads = np.zeros((rows.shape[0], walls.n_walls, 6))
    opt = ctx.tables.opt.copy()
    opt[cpu.O_UPDATE] = 0
    scratch = np.zeros((p.x.shape[0], 3), dtype=p.real)
    # the kernel updates touch flags and mesh slots as it goes: it works on copies
    cpu.wall_forces(rows.shape[0], rows, p.x, p.v, p.omega, p.radius, p.mass, p.material,
                    walls.geo, ctx.tables.e_wall, ctx.tables.g_wall, ctx.tables.prm, opt,
                    p.wall_spring.copy(), p.wall_touch.copy(), *mesh, p.mesh_hist.copy(),
                    p.mesh_tag.copy(), scratch, scratch.copy(), loads)
    gids = p.gid[rows]
    if ctx.comm is not None and ctx.size > 1:
        parts = ctx.comm.gather((gids, loads), root=0)
        if ctx.rank == 0:
            gids = np.concatenate([g for g, _ in parts])
            loads = np.concatenate([x for _, x in parts])
    total = np.zeros((walls.n_walls, 6))
    if ctx.rank == 0 and gids.shape[0]:
        order = np.argsort(gids, kind="stable")
        for row in loads[order]:        # one sum, in ascending id
            total += row
    if ctx.comm is not None and ctx.size > 1:
        total = ctx.comm.bcast(total, root=0)
    return total
