"""Bit-identical trajectories whatever the thread count, the skin and the contact kernel.

Each particle sums its contacts in ascending partner id and each pair is evaluated once in
canonical orientation, so no result may differ in any bit (DESIGN 2.1).
"""

import numba
import numpy as np
import pytest

from helpers import by_gid, make_sim, scene_dict, steps

FIELDS = ("x", "v", "omega", "force", "torque")


def dense_scene(**over):
    d = scene_dict(
        domain={"lo": [0, 0, 0], "hi": [0.06, 0.06, 0.06]},
        materials={"m": {"density": 2500.0, "youngs_modulus": 5e6, "poisson_ratio": 0.25}},
        contact={"restitution": 0.4, "friction": 0.5, "rolling_friction": 0.05},
        walls={"box": True}, gravity=[0, 0, -9.81],
        time={"dt": 2e-5, "steps": 1},
        particles=[{"lattice": {"region": {"lo": [0, 0, 0], "hi": [0.06, 0.06, 0.045]},
                                "cells": [16, 16, 12], "diameter_fraction": 0.97,
                                "speed": [0.2, 0.6], "seed": 11, "material": "m"}}])
    from helpers import merge
    return merge(d, over)


def trajectory(n_steps=250, threads=None, **over):
    old = numba.get_num_threads()
    if threads:
        numba.set_num_threads(threads)
    try:
        sim = make_sim(dense_scene(**over))
        steps(sim, n_steps)
        assert sim.state.particles.n_owned >= 2048, "large enough to run the parallel kernels"
        return {k: by_gid(sim, k) for k in FIELDS}, sim
    finally:
        numba.set_num_threads(old)


def assert_identical(a, b):
    for k in FIELDS:
        assert np.array_equal(a[k], b[k]), f"{k} differs"
        assert a[k].tobytes() == b[k].tobytes(), f"{k} differs in some bit"


@pytest.fixture(scope="module")
def reference():
    return trajectory(threads=1)


def test_contacts_and_friction_are_active(reference):
    traj, sim = reference
    assert sim.state.neighbours.touching.sum() > 1000
    assert np.abs(traj["omega"]).max() > 0.0


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 numba threads")
def test_one_and_two_threads_identical(reference):
    two, _ = trajectory(threads=2)
    assert_identical(reference[0], two)


def test_skin_does_not_change_the_trajectory(reference):
    small, sim_small = trajectory(threads=1, neighbour={"skin": 0.0001})
    large, sim_large = trajectory(threads=1, neighbour={"skin": 0.002})
    assert sim_small.state.n_builds > 2 * sim_large.state.n_builds, "rebuild schedules differ"
    assert_identical(small, large)
    assert_identical(reference[0], small)


def test_gather_and_two_pass_kernels_identical(reference):
    gather, _ = trajectory(threads=1, neighbour={"kernel": "gather"})
    assert_identical(reference[0], gather)
