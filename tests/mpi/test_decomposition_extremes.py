"""Decomposition extremes under real mpiexec: particles exactly on an RCB cut, and more ranks
than particles. Both must give the one-rank bits (DESIGN 2.1) and keep every particle."""

import re

import numpy as np
import pytest

from mpirun import last_snapshot, mpiexec, write_scene

MATERIAL = {"m": {"density": 2500.0, "youngs_modulus": 5e6, "poisson_ratio": 0.25}}

# 5 x 2 x 2 lattice planes along x (the longest extent): an equal split of 20 particles
# between 2 ranks puts the cut on the middle plane x = 0.025 m, whose 4 particles are split
# between the ranks by their ids.
ON_CUT = {
    "name": "on-cut",
    "domain": {"lo": [0, 0, 0], "hi": [0.05, 0.02, 0.02]},
    "materials": MATERIAL,
    "contact": {"restitution": 0.5, "friction": 0.5},
    "walls": {"box": True},
    "gravity": [0.0, 0.0, -9.81],
    "time": {"dt": 2e-5, "steps": 300},
    "particles": [{"lattice": {"region": {"lo": [0, 0, 0], "hi": [0.05, 0.02, 0.02]},
                               "cells": [5, 2, 2], "diameter_fraction": 0.99,
                               "speed": [0.0, 0.2], "seed": 2, "material": "m"}}],
    "output": {"snapshots": {"every": 300}},
    "parallel": {"repartition": {"period": 50, "weighted": False}},
}

PAIR = {
    "name": "pair",
    "domain": {"lo": [-0.02, -0.02, -0.02], "hi": [0.02, 0.02, 0.02]},
    "materials": MATERIAL,
    "contact": {"restitution": 0.5, "friction": 0.5},
    "gravity": [0.0, 0.0, 0.0],
    "time": {"dt": 2e-5, "steps": 150},
    "particles": [{"list": [
        {"position": [-0.0051, 0.0, 0.0], "radius": 0.005, "velocity": [0.5, 0.0, 0.0],
         "angular_velocity": [0.0, 0.0, 0.0], "material": "m"},
        {"position": [0.0051, 0.002, 0.0], "radius": 0.005, "velocity": [-0.5, 0.0, 0.0],
         "angular_velocity": [0.0, 0.0, 0.0], "material": "m"}]}],
    "output": {"snapshots": {"every": 150}},
    "parallel": {"repartition": {"period": 20}},
}


def runs_of(tmp, scene, ranks):
    path = write_scene(tmp / f"{scene['name']}.yaml", scene)
    out = {}
    for n in ranks:
        res = mpiexec(n, "run", path, "--out", tmp / f"{scene['name']}{n}", "--quiet")
        assert res.returncode == 0, res.stderr[-3000:]
        out[n] = (last_snapshot(tmp / f"{scene['name']}{n}"), res.stderr)
    return out


def assert_same_bits(ref, got, n):
    assert np.array_equal(ref["id"], got["id"])
    for k in ("x", "v", "omega"):
        assert ref[k].tobytes() == got[k].tobytes(), f"{k} differs at {n} ranks"


@pytest.fixture(scope="module")
def on_cut(tmp_path_factory):
    return runs_of(tmp_path_factory.mktemp("cut"), ON_CUT, (1, 2, 4))


def test_a_lattice_plane_on_the_cut_is_split_by_id(on_cut):
    (_, attrs), log = on_cut[2]
    counts = [int(c) for c in
              re.search(r"owned particles \[([\d, ]+)\]", log).group(1).split(",")]
    # 10 + 10 is possible only if the middle plane's 4 particles were split 2 + 2
    assert counts == [10, 10]
    assert attrs["contacts"] > 0


@pytest.mark.parametrize("n", [2, 4])
def test_particles_on_the_cut_give_the_one_rank_bits(on_cut, n):
    assert_same_bits(on_cut[1][0][0], on_cut[n][0][0], n)


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    return runs_of(tmp_path_factory.mktemp("pair"), PAIR, (1, 3, 4))


@pytest.mark.parametrize("n", [3, 4])
def test_more_ranks_than_particles(pair, n):
    (snap, attrs), log = pair[n]
    assert len(snap["id"]) == 2 and attrs["step"] == 150
    counts = [int(c) for c in
              re.search(r"owned particles \[([\d, ]+)\]", log).group(1).split(",")]
    # at least n - 2 ranks own nothing; the measured-load weights may put both on one rank
    assert sum(counts) == 2 and counts.count(0) >= n - 2
    assert_same_bits(pair[1][0][0], snap, n)
    # the oblique impact happened: the spheres spin after it
    assert np.abs(snap["omega"]).max() > 0
