"""Run demflow under a real ``mpiexec`` in a subprocess, with a timeout."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import yaml

BIN = Path(sys.executable).parent
# the environment's own mpiexec (the MPICH wheel), else the one on PATH (an environment
# whose mpi4py is built against the system's MPI); DEMFLOW_MPIEXEC names another, with
# DEMFLOW_MPIEXEC_ARGS (e.g. Debian's Open MPI for the parallel-HDF5 environment)
MPIEXEC = Path(os.environ.get("DEMFLOW_MPIEXEC") or (BIN / "mpiexec" if (BIN / "mpiexec").exists()
                                                     else shutil.which("mpiexec") or "mpiexec"))
MPIEXEC_ARGS = os.environ.get("DEMFLOW_MPIEXEC_ARGS", "").split()
# variables of an MPI singleton in this process would confuse the child's mpiexec
_LEAKY = ("OMPI_", "PMIX_", "PMI_", "PRTE_", "ORTE_", "HYDRA_", "MPIR_", "MPICH_")
_KEEP = ("OMPI_ALLOW_RUN_AS_ROOT", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM")
# Open MPI settings the user gave (present before this process could start MPI) are kept:
# a launcher may need them (e.g. the rsh agent of a machine without ssh)
_USER_MCA = {k for k in os.environ if k.startswith("OMPI_MCA_")
             and not any(w in k for w in ("_ess_", "orte_", "pmix", "initial_wdir"))}


def env(**extra):
    e = {k: v for k, v in os.environ.items()
         if not k.startswith(_LEAKY) or k in _KEEP or k in _USER_MCA}
    e.update(NUMBA_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    e.update(extra)
    return e


def launcher(n):
    return [str(MPIEXEC), *MPIEXEC_ARGS, "-n", str(n)]


def mpiexec(n, *args, timeout=240, **extra):
    cmd = launcher(n) + [sys.executable, "-m", "demflow", *map(str, args)]
    return subprocess.run(cmd, env=env(**extra), capture_output=True, text=True,
                          timeout=timeout)


def mpi_python(n, script: Path, *args, timeout=240):
    cmd = launcher(n) + [sys.executable, str(script), *map(str, args)]
    return subprocess.run(cmd, env=env(), capture_output=True, text=True, timeout=timeout)


def write_scene(path: Path, d: dict) -> Path:
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path


def last_snapshot(out: Path):
    with h5py.File(out / "snapshots.h5") as f:
        g = f["snapshots"][sorted(f["snapshots"])[-1]]
        return {k: g[k][:] for k in ("id", "x", "v", "omega", "radius")}, dict(g.attrs)
