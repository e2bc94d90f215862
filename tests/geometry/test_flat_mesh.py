"""A flat mesh in place of a plane: the same trajectories (1e-12 relative).

The plane and the two-triangle mesh describe the same surface; the mesh's contact lies on a
face or, where the centre is over the shared diagonal, on that flat edge, which takes the
face's normal and distance. The tangential spring follows the contact across the edge. So the
only differences are the rounding of the mesh's normal (from a cross product of vertex
differences) against the plane's given normal: 1e-12 relative over the run leaves room for
that, and none for a doubled or missing contact (a factor of 2 in the force). STL stores
float32 vertices, so the meshes here have vertices that float32 holds exactly (an incline of
slope 3/4 over a square of side 2^-6 m): otherwise the mesh would be a plane tilted by the
float32 rounding, ~1e-9 rad.
"""

import numpy as np
import pytest

from demflow import physics
from helpers import make_sim, particle, scene_dict, steps
from meshes import square, write_stl

E, NU, RHO, R, G = 1.0e7, 0.3, 2500.0, 0.005, 9.81
DT = 0.01 * physics.rayleigh_time(R, RHO, E, NU)


def run(tmp_path, walls, x0, v0, normal=(0, 0, 1), n_steps=4000, mu=0.3, e=0.5):
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    g = (0.0, 0.0, -G)
    sim = make_sim(scene_dict(
        domain={"lo": [-1, -1, -1], "hi": [1, 1, 1]},
        contact={"restitution": e, "friction": mu},
        walls=walls, gravity=list(g), time={"dt": DT, "steps": 1},
        checks={"max_initial_overlap": 0.01},
        particles=[{"list": [particle(x0, R, v0)]}]))
    out = steps(sim, n_steps, lambda s: np.concatenate([s.state.particles.x[0],
                                                        s.state.particles.v[0],
                                                        s.state.particles.omega[0]]))
    return np.array(out)


HALF = 2.0 ** -7        # m: float32 holds it exactly


def both(tmp_path, x0, v0, normal=(0, 0, 1), **kw):
    if normal == (0, 0, 1):
        tri = square(HALF)
    else:       # the slope 3/4 incline: z = 0.75 x, exact in float32
        a, b, c, d = ([-HALF, -HALF, -0.75 * HALF], [HALF, -HALF, 0.75 * HALF],
                      [HALF, HALF, 0.75 * HALF], [-HALF, HALF, -0.75 * HALF])
        tri = np.array([[a, b, c], [a, c, d]])
    stl = write_stl(tmp_path / "floor.stl", tri)
    plane = run(tmp_path, {"planes": [{"point": [0, 0, 0], "normal": list(normal)}]}, x0, v0,
                normal, **kw)
    mesh = run(tmp_path, {"meshes": [{"file": stl}]}, x0, v0, normal, **kw)
    return plane, mesh


def assert_same(plane, mesh):
    scale = np.abs(plane).max(axis=0)
    scale[scale == 0.0] = 1.0
    err = np.abs(mesh - plane).max(axis=0) / scale
    assert err.max() < 1e-12, err


def test_impact(tmp_path):
    """Dropped onto the face from 1 mm at 0.1 m/s: bounces (e = 0.5) alike."""
    plane, mesh = both(tmp_path, (0.002, -0.003, R + 1e-3), (0.0, 0.0, -0.1), mu=0.0)
    assert plane[:, 5].max() > 0.0          # it bounced
    assert_same(plane, mesh)


def test_slide_to_roll_across_the_shared_edge(tmp_path):
    """Sliding at 0.1 m/s across the diagonal edge (y = x) while friction spins it up: the
    spring is carried over the edge."""
    x0 = (-0.001, 0.0, R - 5.4e-6)
    plane, mesh = both(tmp_path, x0, (0.1, 0.0, 0.0))
    assert plane[0, 0] < 0.0 < plane[-1, 0]     # it crossed the edge at x = 0
    assert plane[-1, 7] > 0.0                   # spinning
    assert_same(plane, mesh)


def test_incline(tmp_path):
    """Rolling down an incline of slope 3/4 (36.9 degrees; tan < 7/2 mu: it rolls) from the
    shared edge."""
    n = (-0.6, 0.0, 0.8)
    x0 = tuple(float(c) for c in (R - 5.4e-6) * np.asarray(n))
    plane, mesh = both(tmp_path, x0, (0.0, 0.0, 0.0), normal=n)
    assert plane[-1, 0] < x0[0] - 1e-4          # it rolled down
    assert_same(plane, mesh)
