"""A launcher of another MPI is recognised: demflow stops with status 2 and says which MPI it
uses and the two ways out, instead of N single-rank runs of the whole scene (or an abort in
MPI_Init). With an mpi4py built against the launcher's MPI (CI's second environment, Debian's
Open MPI), the same launch runs on all its ranks."""

import shutil
import subprocess
import sys

import pytest

from demflow.parallel.launcher import announced_world, check_after_init
from demflow.errors import ConfigError
from mpirun import env, write_scene

SCENE = {
    "name": "launch",
    "domain": {"lo": [0, 0, 0], "hi": [0.02, 0.02, 0.02]},
    "materials": {"m": {"density": 2500.0, "youngs_modulus": 5e6, "poisson_ratio": 0.25}},
    "walls": {"box": True},
    "time": {"dt": 2e-5, "steps": 5},
    "particles": [{"lattice": {"region": {"lo": [0, 0, 0], "hi": [0.02, 0.02, 0.01]},
                               "cells": [4, 4, 2], "diameter_fraction": 0.9,
                               "material": "m"}}],
}
OPENMPI = shutil.which("mpiexec.openmpi")


def _library():
    from mpi4py import MPI

    return MPI.Get_library_version()


def test_the_launchers_world_is_read_from_its_environment():
    assert announced_world({"OMPI_COMM_WORLD_SIZE": "4"}) == (4, "OMPI_COMM_WORLD_SIZE",
                                                              "Open MPI")
    assert announced_world({"PMI_SIZE": "3"})[0] == 3
    assert announced_world({"PMI_SIZE": "1"}) is None
    assert announced_world({"SLURM_NTASKS": "8"}) is None          # an allocation, no srun
    assert announced_world({"SLURM_NTASKS": "8", "SLURM_PROCID": "0"})[0] == 8


def test_a_world_of_one_under_a_launcher_of_several_is_refused():
    class One:
        size = 1

    from mpi4py import MPI

    with pytest.raises(ConfigError, match="sees a world of 1.*mpiexec of demflow's environment"):
        check_after_init(One(), MPI, {"PMI_SIZE": "3"})
    check_after_init(One(), MPI, {})          # a plain single-process run


def test_a_launch_announcing_ranks_that_this_mpi_does_not_see(tmp_path):
    scene = write_scene(tmp_path / "s.yaml", SCENE)
    res = subprocess.run([sys.executable, "-m", "demflow", "run", str(scene), "--out",
                          str(tmp_path / "o")], env=env(PMI_SIZE="3", PMI_RANK="0"),
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr[-2000:]
    assert "for 3 ranks (PMI_SIZE=3)" in res.stderr
    # MPICH sees a world of one; an Open MPI build is refused before MPI_Init (Hydra's
    # environment is not Open MPI's)
    assert "sees a world of 1" in res.stderr or "cannot join it" in res.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.skipif(OPENMPI is None, reason="Debian's Open MPI (openmpi-bin) is not installed")
def test_a_launch_by_debians_open_mpi(tmp_path):
    scene = write_scene(tmp_path / "s.yaml", SCENE)
    cmd = [OPENMPI, "--oversubscribe", "-n", "2", sys.executable, "-m", "demflow", "run",
           str(scene), "--out", str(tmp_path / "o"), "--quiet"]
    res = subprocess.run(cmd, env=env(OMPI_ALLOW_RUN_AS_ROOT="1",
                                      OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1"),
                         capture_output=True, text=True, timeout=180)
    if "Open MPI" in _library():      # mpi4py built against it: a real 2-rank run
        assert res.returncode == 0, res.stderr[-2000:]
        assert "MPI: 2 ranks" in res.stderr
    else:                             # the MPICH wheel: refused before MPI_Init
        assert res.returncode == 2, res.stderr[-2000:]
        assert "started by Open MPI for 2 ranks" in res.stderr
        assert ".venv/bin/mpiexec -n 2" in res.stderr and "--no-binary=mpi4py" in res.stderr
        assert res.stderr.count("demflow: error") == 1
        assert not (tmp_path / "o").exists()
