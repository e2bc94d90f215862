"""The run totals (energies and contact counts) against their formulas written in numpy."""

import numpy as np
import pytest

from demflow import memory
from demflow.diagnostics import totals
from helpers import make_sim, particle, scene_dict


@pytest.mark.parametrize("law", ["hertz_mindlin", "linear"])
def test_totals_match_numpy_formulas(law):
    """Random spheres in a box, some overlapping its walls, with random velocities and spins,
    under gravity: E_kin = sum 1/2 m v^2, E_rot = sum 1/5 m R^2 omega^2, E_pot = -sum m g.x,
    the wall elastic energy (8/15 E* sqrt(R) delta^5/2, or 1/2 kn delta^2) and the wall
    contacts. Relative tolerance 1e-12: the kernels sum in another order than numpy's
    pairwise sums, an error bounded by a few hundred ulps for 60 terms."""
    rng = np.random.default_rng(3)
    radius = rng.uniform(0.02, 0.05, 60)
    x = rng.uniform(-0.8, 0.8, (60, 3))
    for i in range(12):          # twelve pressed into a wall by 0.3 R, four of them in a corner
        x[i, i % 3] = (1.0 - 0.7 * radius[i]) * (1 if i % 2 else -1)
        if i < 4:
            x[i, (i + 1) % 3] = (1.0 - 0.7 * radius[i])
    parts = [particle(x[i], radius[i], rng.normal(size=3), rng.normal(size=3) * 10)
             for i in range(60)]
    contact = {"law": law, "restitution": 0.5, "friction": 0.0}
    if law == "linear":
        contact["stiffness"] = {"normal": 1.0e4, "tangential": 1.0e4}
    g = [0.5, -1.0, -9.81]
    sim = make_sim(scene_dict(particles=[{"list": parts}], walls={"box": True}, gravity=g, contact=contact,
                              checks={"max_initial_overlap": 0.6}))
    sim.start(1)
    p, ctx = sim.state.particles, sim.ctx
    n = p.n_owned
    m, r, v, w, xs = p.mass[:n], p.radius[:n], p.v[:n], p.omega[:n], p.x[:n]
    got = totals(sim.state, ctx)
    assert got["ke_trans"] == pytest.approx(0.5 * np.sum(m * np.sum(v * v, axis=1)), rel=1e-12)
    assert got["ke_rot"] == pytest.approx(np.sum(0.2 * m * r * r * np.sum(w * w, axis=1)),
                                          rel=1e-12)
    assert got["pe_grav"] == pytest.approx(-np.sum(m * (xs @ np.array(g))), rel=1e-12)
    points, normals = ctx.walls.geo[:, 1:4], ctx.walls.geo[:, 4:7]     # the box's planes
    d = np.einsum("iqk,qk->iq", xs[:, None, :] - points[None], normals)
    delta = np.where(r[:, None] - d > 0.0, r[:, None] - d, 0.0)
    assert got["wall_contacts"] == int(np.sum(delta > 0.0)) == 16
    if law == "linear":
        walls = np.sum(0.5 * ctx.tables.prm[0] * delta ** 2)
    else:
        walls = np.sum(8.0 / 15.0 * ctx.tables.e_wall[p.material[:n]][:, None]
                       * np.sqrt(r)[:, None] * delta ** 2.5)
    assert got["contacts"] == 0          # the spheres touch walls only
    assert got["pe_elastic"] == pytest.approx(walls, rel=1e-12) and walls > 0.0


def test_large_blocks_go_back_to_the_system():
    """On Linux with glibc the mmap threshold is set (mallopt reports success)."""
    assert memory.return_large_blocks()


@pytest.mark.parametrize("moving", [False, True])
def test_mesh_totals_without_the_lists_candidates(tmp_path, moving):
    """A GPU rank's host list holds no mesh candidates (they live on the device), nor does a
    list before its first build: the totals and per-particle contact counts then come from
    the meshes' search grids. They must equal, bit for bit, those from the list's
    candidates and those from testing every triangle against every sphere (the same
    triangle contacts, summed in the same ascending triangle order). Spheres pressed into a
    12-triangle cone, some of them on its shared edges and apex; the mesh at rest, and
    moving (its present pose away from its reference one). The spheres touch the mesh only."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "geometry"))
    from meshes import fan, write_stl

    from demflow.diagnostics import contact_counts
    from demflow.kernels import cpu

    write_stl(tmp_path / "cone.stl", fan(12, 0.2, apex=-0.05))
    rng = np.random.default_rng(5)
    radius = rng.uniform(0.008, 0.012, 400)
    rho = np.sqrt(rng.uniform(0.0, 0.17 ** 2, 400))
    phi = rng.uniform(0.0, 2.0 * np.pi, 400)
    phi[:12] = 2.0 * np.pi * np.arange(12) / 12           # on the cone's edges
    rho[:12] = rng.uniform(0.03, 0.17, 12)
    rho[12] = 0.0                                         # on its apex
    # the cone z = -0.05 (1 - rho/0.2) between its edges is lower than on them, so a sphere
    # 0.75 R above the edges' surface overlaps by at least 0.25 R
    z = -0.05 * (1.0 - rho / 0.2) + 0.75 * radius
    x = np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)
    kept = []              # in order, those that overlap no sphere kept before them
    for i in range(400):
        if all(np.linalg.norm(x[i] - x[j]) > radius[i] + radius[j] for j in kept):
            kept.append(i)
    x, radius = x[kept], radius[kept]
    k = len(kept)
    mesh = {"file": str(tmp_path / "cone.stl")}
    if moving:
        mesh["motion"] = {"velocity": [0.5, 0.0, 0.0]}
    sim = make_sim(scene_dict(
        domain={"lo": [-0.3, -0.3, -0.2], "hi": [0.3, 0.3, 0.2]},
        particles=[{"list": [particle(x[i], radius[i]) for i in range(k)]}],
        walls={"box": False, "meshes": [mesh]}, gravity=[0.0, 0.0, 0.0],
        contact={"restitution": 0.5, "friction": 0.3}, time={"dt": 1e-6, "steps": 10},
        checks={"max_initial_overlap": 0.5}))
    sim.start(10)
    for _ in range(10):       # a moving mesh leaves its reference pose
        sim.pipeline.step(sim.state, sim.ctx)
    state, ctx = sim.state, sim.ctx
    nl = state.neighbours
    assert nl.tri_off.shape[0] == k + 1
    with_list, counts_list = totals(state, ctx), contact_counts(state, ctx)
    nl.tri_off = np.zeros(0, dtype=np.int64)
    nl.tri_list = np.zeros(0, dtype=np.int64)
    searched, counts_searched = totals(state, ctx), contact_counts(state, ctx)
    # every triangle for every sphere
    p, m = state.particles, ctx.walls.mesh
    n, t = p.n_owned, m.n_triangles
    every = (np.arange(n + 1, dtype=np.int64) * t, np.tile(np.arange(t, dtype=np.int64), n))
    none = np.zeros(0, dtype=np.int64)
    law = ctx.scene.contact.law == "linear"
    kn = float(ctx.tables.prm[cpu.P_KN])
    e_all, c_all = cpu.mesh_energy(n, p.x, p.radius, p.material, ctx.tables.e_wall, law, kn,
                                   m.tri_f, m.tri_i, m.verts, m.vert_off, m.vert_adj, *every,
                                   none)
    assert k >= 60 and with_list["wall_contacts"] >= k and with_list == searched
    assert searched["wall_contacts"] == c_all
    assert np.array_equal(counts_list, counts_searched) and counts_searched.sum() >= k
    e_searched, _ = cpu.mesh_energy(n, p.x, p.radius, p.material, ctx.tables.e_wall, law, kn,
                                    m.tri_f, m.tri_i, m.verts, m.vert_off, m.vert_adj,
                                    *ctx.walls.mesh.candidates(n, p.x, p.radius, 1e-6 * ctx.r_max,
                                                               1.000001 * ctx.r_max), none)
    assert e_searched == e_all > 0.0
