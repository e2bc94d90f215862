"""Is this process's MPI the one that launched it?

A launcher of another MPI starts N copies of demflow that each see a world of one rank (or,
MPICH under Open MPI's PMIx, abort in MPI_Init with "unsupported PMI version PMIx"). Both are
recognised here from the launcher's environment, the first before MPI is initialised, so
that the user reads which MPI demflow uses and the two ways out instead of N silent
single-rank runs or an abort.
"""

from __future__ import annotations

import os

from ..errors import ConfigError

# the world size each family of launchers announces to its processes
WORLD_SIZE_VARIABLES = (("OMPI_COMM_WORLD_SIZE", "Open MPI"), ("PMI_SIZE", "MPICH (Hydra)"),
                        ("MPI_LOCALNRANKS", "MPICH (Hydra)"), ("PMIX_SIZE", "a PMIx launcher"),
                        ("SLURM_NTASKS", "Slurm (srun)"))


def announced_world(env=None) -> tuple[int, str, str] | None:
    """(world size, variable, launcher) that the environment announces, if more than 1."""
    env = os.environ if env is None else env
    for var, who in WORLD_SIZE_VARIABLES:
        value = env.get(var, "")
        if value.isdigit() and int(value) > 1:
            if var == "SLURM_NTASKS" and "SLURM_PROCID" not in env:
                continue        # inside an allocation, not started by srun
            return int(value), var, who
    return None


def library(mpi) -> str:
    """The MPI library of mpi4py, in one line (callable before MPI_Init)."""
    try:
        return " ".join(mpi.Get_library_version().strip().splitlines()[0].split())
    except Exception:       # noqa: BLE001 - an unusual MPI: say what we know
        return "an MPI library"


def mismatch_message(size: int, var: str, who: str, lib: str, seen: int | None) -> str:
    seen_text = (f"this process's MPI ({lib}) sees a world of {seen}" if seen is not None
                 else f"demflow's mpi4py uses {lib}, which cannot join it")
    return (f"this process was started by {who} for {size} ranks ({var}={size}), but "
            f"{seen_text}: every rank would run the whole scene alone. Either launch with the "
            f"mpiexec of demflow's environment (`.venv/bin/mpiexec -n {size} .venv/bin/demflow "
            f"...`), or install mpi4py built against the system's MPI in that environment "
            f"(`pip install --no-binary=mpi4py --force-reinstall mpi4py` with that MPI's "
            f"mpicc on PATH, then `pip uninstall mpich`); see the README, 'Many ranks'")


def check_before_init(mpi, env=None) -> None:
    """Refuse a launch whose MPI family cannot be this library's, before MPI_Init (which
    would abort): an Open MPI launcher with MPICH, or MPICH's Hydra with Open MPI."""
    env = os.environ if env is None else env
    found = announced_world(env)
    if found is None:
        return
    size, var, who = found
    lib = library(mpi)
    if ("Open MPI" in who and "Open MPI" not in lib) or ("MPICH" in who and "MPICH" not in lib
                                                       and "Open MPI" in lib):
        raise ConfigError(mismatch_message(size, var, who, lib, None))


def check_after_init(comm, mpi, env=None) -> None:
    """Refuse a launch that announced more ranks than this process's world holds."""
    found = announced_world(env)
    if found is None or comm.size > 1:
        return
    size, var, who = found
    raise ConfigError(mismatch_message(size, var, who, library(mpi), comm.size))
