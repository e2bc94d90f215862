"""Failures under real mpiexec end every rank within seconds, with the failing rank's message
on the terminal and the right status: a config error seen by one rank alone (status 2), a
physics error (status 3, decided by all ranks: the message is never lost), and a full disk
on the rank that writes (status 4)."""

import time

import pytest

from mpirun import mpiexec, write_scene

SCENE = {
    "name": "fail",
    "domain": {"lo": [0, 0, 0], "hi": [0.04, 0.04, 0.04]},
    "materials": {"m": {"density": 2500.0, "youngs_modulus": 5e6, "poisson_ratio": 0.25}},
    "contact": {"restitution": 0.5, "friction": 0.3},
    "walls": {"box": True},
    "time": {"dt": 2e-5, "steps": 50},
    "particles": [{"lattice": {"region": {"lo": [0, 0, 0], "hi": [0.04, 0.04, 0.02]},
                               "cells": [8, 8, 4], "diameter_fraction": 0.9,
                               "speed": [0.1, 0.3], "seed": 2, "material": "m"}}],
}


def test_a_config_error_on_one_rank_ends_every_rank(tmp_path):
    d = dict(SCENE, parallel={"threads": [1, 999]})
    scene = write_scene(tmp_path / "s.yaml", d)
    t0 = time.time()
    res = mpiexec(2, "run", scene, "--out", tmp_path / "o", "--quiet", timeout=120)
    assert res.returncode == 2, res.stderr[-2000:]
    assert "on rank 1" in res.stderr and "parallel.threads[1]" in res.stderr
    assert time.time() - t0 < 60
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("ranks,trial", [(2, 0), (2, 1), (2, 2), (3, 0), (4, 0)])
def test_a_physics_error_always_reaches_the_terminal(tmp_path, ranks, trial):
    # no walls and gravity: the lowest layer leaves the domain in a few steps, on the lower
    # ranks only
    d = dict(SCENE, walls={"box": False}, gravity=[0, 0, -400.0], time={"dt": 2e-5, "steps": 2000},
             output={"checkpoints": {"every": 0}}, guards={"every": 5})
    d["particles"] = [{"lattice": dict(SCENE["particles"][0]["lattice"],
                                       region={"lo": [0, 0, 0], "hi": [0.04, 0.04, 0.04]})}]
    scene = write_scene(tmp_path / "s.yaml", d)
    res = mpiexec(ranks, "run", scene, "--out", tmp_path / "o", "--quiet", timeout=120)
    assert res.returncode == 3, res.stderr[-2000:]
    assert res.stderr.count("a particle left the domain") == 1, res.stderr[-2000:]
    assert "particle id" in res.stderr and "at step" in res.stderr
    assert list((tmp_path / "o" / "ckpt").glob("failure_step_*.h5")), "failure checkpoint"


def test_a_full_disk_on_the_writing_rank_ends_every_rank(tmp_path, small_disk):
    d = dict(SCENE, time={"dt": 2e-5, "steps": 2000}, output={"snapshots": {"every": 2}})
    scene = write_scene(tmp_path / "s.yaml", d)
    res = mpiexec(2, "run", scene, "--out", small_disk / "o", "--quiet", timeout=120)
    assert res.returncode == 4, res.stderr[-2000:]
    assert "the disk is full" in res.stderr and "Traceback" not in res.stderr
