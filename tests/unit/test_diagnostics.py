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
