"""Run demflow under a real ``mpiexec`` in a subprocess, with a timeout."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import yaml

BIN = Path(sys.executable).parent
MPIEXEC = BIN / "mpiexec"
# variables of an MPI singleton in this process would confuse the child's mpiexec
_LEAKY = ("OMPI_", "PMIX_", "PMI_", "PRTE_", "ORTE_", "HYDRA_", "MPIR_", "MPICH_")


def env(**extra):
    e = {k: v for k, v in os.environ.items() if not k.startswith(_LEAKY)}
    e.update(NUMBA_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    e.update(extra)
    return e


def mpiexec(n, *args, timeout=240, **extra):
    cmd = [str(MPIEXEC), "-n", str(n), sys.executable, "-m", "demflow", *map(str, args)]
    return subprocess.run(cmd, env=env(**extra), capture_output=True, text=True,
                          timeout=timeout)


def mpi_python(n, script: Path, *args, timeout=240):
    cmd = [str(MPIEXEC), "-n", str(n), sys.executable, str(script), *map(str, args)]
    return subprocess.run(cmd, env=env(), capture_output=True, text=True, timeout=timeout)


def write_scene(path: Path, d: dict) -> Path:
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path


def last_snapshot(out: Path):
    with h5py.File(out / "snapshots.h5") as f:
        g = f["snapshots"][sorted(f["snapshots"])[-1]]
        return {k: g[k][:] for k in ("id", "x", "v", "omega")}, dict(g.attrs)
