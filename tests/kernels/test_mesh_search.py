"""The candidate triangles of a list build against brute force: every triangle of the present
pose within R + reach of a centre, and no other, in ascending id, for a mesh at rest beside a
mesh that has turned and moved (whose grid was made once, in its reference pose)."""

import math

import numpy as np
import pytest

from demflow.geometry.mesh import MeshSet
from demflow.geometry.motion import RigidMotion
from demflow.kernels import wall_rows


def tube(radius, length, segments, rings):
    """The side of a cylinder about z (triangles (T, 3, 3), m), open at both ends."""
    phi = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
    zs = np.linspace(0.0, length, rings + 1)
    tri = []
    for z0, z1 in zip(zs[:-1], zs[1:]):
        for a in range(segments):
            b = (a + 1) % segments
            p = [(radius * math.cos(phi[k]), radius * math.sin(phi[k]), z) for z, k in
                 ((z0, a), (z0, b), (z1, a), (z1, b))]
            tri += [[p[0], p[1], p[2]], [p[1], p[3], p[2]]]
    return np.asarray(tri)


def brute_force(mesh, x, radius, reach):
    rows = []
    for i in range(x.shape[0]):
        cut = (radius[i] + reach) ** 2
        rows.append([t for t in range(mesh.n_triangles)
                     if wall_rows.triangle_distance_sq(t, *x[i], mesh.tri_f) < cut])
    return rows


def resting_and_moving_meshes() -> MeshSet:
    """A tube at rest beside a tube turning about a tilted axis and drifting."""
    plate = tube(0.05, 0.04, 24, 3)                    # at rest
    drum = tube(0.03, 0.06, 32, 4) + [0.1, 0.0, 0.0]   # turning about a tilted axis, drifting
    motion = RigidMotion(np.array([0.01, -0.02, 0.005]), 3.1,
                         np.array([0.3, 0.4, 0.866]) / np.linalg.norm([0.3, 0.4, 0.866]),
                         np.array([0.1, 0.0, 0.03]))
    return MeshSet([(plate, None), (drum, motion)], ["plate", "drum"])


def centres_around(n: int):
    """(x (n, 3), radius (n,)) m: centres around both meshes and well outside them."""
    rng = np.random.default_rng(4)
    x = rng.uniform([-0.09, -0.09, -0.05], [0.19, 0.09, 0.12], size=(n, 3))
    return x, rng.uniform(0.001, 0.004, size=n)


@pytest.mark.parametrize("t", [0.0, 0.37, 2.9])
def test_candidates_equal_brute_force_for_resting_and_moving_meshes(t):
    mesh = resting_and_moving_meshes()
    mesh.pose(t)
    n = 3000
    x, radius = centres_around(n)
    reach = 0.002
    pad = float(radius.max()) + reach
    offsets, tris = mesh.candidates(n, x, radius, reach, pad)
    expected = brute_force(mesh, x, radius, reach)
    # the test reaches many triangles of both meshes
    first_drum = mesh.counts[0]
    assert sum(t < first_drum for e in expected for t in e) > 100
    assert sum(t >= first_drum for e in expected for t in e) > 100
    for i in range(n):
        assert tris[offsets[i]:offsets[i + 1]].tolist() == expected[i], i
    # the grid is made once: a later pose reuses it and still finds the same as brute force
    mesh.pose(t + 0.5)
    offsets, tris = mesh.candidates(n, x, radius, reach, pad)
    expected = brute_force(mesh, x, radius, reach)
    assert len(mesh._grids) == 1
    for i in range(n):
        assert tris[offsets[i]:offsets[i + 1]].tolist() == expected[i], i


@pytest.mark.parametrize("velocity", [(0.0, 0.0, 0.0), (0.02, -0.01, 0.03)])
def test_mesh_displacement_bound_holds_and_is_exact_for_a_turn(velocity):
    """MeshSet.moved, the rebuild check's bound on how far a moving mesh's vertices went,
    against the vertices' largest displacement between two poses: never below it, and equal
    to it (to rounding) for a turn alone, where the farthest vertex from the axis moves by
    the chord 2 sin(dtheta / 2) rho_max."""
    drum = tube(0.03, 0.06, 32, 4) + [0.1, 0.0, 0.0]
    axis = np.array([0.0, 1.0, 1.0]) / math.sqrt(2.0)
    motion = RigidMotion(np.array(velocity), 2.5, axis, np.array([0.08, 0.01, 0.0]))
    mesh = MeshSet([(drum, motion)], ["drum"])
    for t0, t1 in [(0.0, 1e-4), (0.3, 0.31), (1.0, 2.2)]:
        mesh.pose(t0)
        before = mesh.verts.copy()
        mesh.pose(t1)
        actual = float(np.max(np.linalg.norm(mesh.verts - before, axis=1)))
        bound = mesh.moved(t0, t1)
        assert bound >= actual * (1.0 - 1e-12)
        if not any(velocity):
            assert bound == pytest.approx(actual, rel=1e-9)
        else:       # the shift and the chord add at most twice over
            assert bound <= 2.0 * actual
