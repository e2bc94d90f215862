"""Mesh contacts at shared edges and vertices: one contact, the force of a single contact.

A sphere pressed onto a point of a mesh that several triangles share must feel one Hertz
contact, F = 4/3 E* sqrt(R) delta^(3/2) with delta = R - |c - q| (Johnson, Contact Mechanics,
1985, eq. 4.23; R* = R against a rigid wall), not one per triangle. Checked to 1e-12
relative (the force is a closed-form expression of the overlap; only rounding separates
them). The sphere is at rest, so no damping enters.
"""

import math

import numpy as np
import pytest

from demflow.diagnostics import totals, wall_loads
from demflow.kernels import laws
from helpers import make_sim, particle, scene_dict
from meshes import fan, square, write_stl

E, NU, R = 1.0e7, 0.3, 0.005
E_WALL = laws.effective_modulus(E, NU, math.inf, 0.0)


def hertz(delta):
    return 4.0 / 3.0 * E_WALL * math.sqrt(R) * delta ** 1.5


def pressed(tmp_path, triangles, centre):
    stl = write_stl(tmp_path / "m.stl", triangles)
    sim = make_sim(scene_dict(
        domain={"lo": [-1, -1, -1], "hi": [1, 1, 1]},
        contact={"restitution": 0.5, "friction": 0.3}, walls={"meshes": [{"file": stl}]},
        checks={"max_initial_overlap": 0.5},
        particles=[{"list": [particle(centre, R)]}]))
    sim.start(1)
    return sim


@pytest.mark.parametrize("where", ["face", "edge", "vertex"])
def test_flat_mesh_point_shared_by_triangles(tmp_path, where):
    """On a flat fan of 6 triangles: inside a face, on a shared edge, and on the vertex that
    all 6 share; the force is that of one contact, along the normal."""
    delta = 1e-5
    xy = {"face": (0.3, 0.1), "edge": (0.4, 0.0), "vertex": (0.0, 0.0)}[where]
    sim = pressed(tmp_path, fan(6), (*xy, R - delta))
    f = sim.state.particles.force[0]
    assert totals(sim.state, sim.ctx)["wall_contacts"] == 1
    assert f[2] == pytest.approx(hertz(delta), rel=1e-12)
    assert abs(f[0]) + abs(f[1]) < 1e-12 * f[2]


def test_convex_vertex(tmp_path):
    """Above the apex of a raised fan (a convex vertex, none of whose faces lies under the
    centre): one contact, at the vertex, along the line from the vertex to the centre."""
    apex = 0.125         # float32 (STL) holds it exactly
    delta = 2e-5
    sim = pressed(tmp_path, fan(6, apex=apex), (0.0, 0.0, apex + R - delta))
    f = sim.state.particles.force[0]
    assert totals(sim.state, sim.ctx)["wall_contacts"] == 1
    assert f[2] == pytest.approx(hertz(delta), rel=1e-12)
    assert np.linalg.norm(f[:2]) < 1e-12 * f[2]


def test_concave_edge_two_contacts(tmp_path):
    """In a V-shaped valley (two faces meeting at 90 degrees) a sphere touches both faces:
    two contacts, each of the single-contact force, their sum along the valley's bisector."""
    a = np.array([[-1.0, -1.0, 1.0], [-1.0, 1.0, 1.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    b = a * np.array([-1.0, 1.0, 1.0])
    tri = [[a[3], a[2], a[1]], [a[3], a[1], a[0]], [b[3], b[1], b[2]], [b[3], b[0], b[1]]]
    delta = 1e-5
    h = (R - delta) * math.sqrt(2.0)        # each face at distance R - delta
    sim = pressed(tmp_path, tri, (0.0, 0.2, h))
    f = sim.state.particles.force[0]
    assert totals(sim.state, sim.ctx)["wall_contacts"] == 2
    assert f[2] == pytest.approx(2.0 * hertz(delta) / math.sqrt(2.0), rel=1e-9)
    assert abs(f[0]) < 1e-9 * f[2]


def test_load_on_the_mesh_is_the_reaction(tmp_path):
    """The mesh's load is minus the wall force on the particle; its torque about the origin
    is x_q x F_wall."""
    delta = 1e-5
    sim = pressed(tmp_path, square(0.5), (0.2, -0.1, R - delta))
    load = wall_loads(sim.state, sim.ctx)
    f = sim.state.particles.force[0]
    assert load.shape == (1, 6)
    assert np.allclose(load[0, :3], -f, rtol=0, atol=1e-15)
    q = np.array([0.2, -0.1, 0.0])
    assert np.allclose(load[0, 3:], np.cross(q, -f), rtol=0, atol=1e-15)
