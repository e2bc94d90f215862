"""Communication helpers: the particle-count and id checksum, and abort on failure.

Every migration and checkpoint verifies that the global particle count and the id checksum
(sum and xor of all global ids) are unchanged (DESIGN 2.2).
"""

from __future__ import annotations

import sys
import time
import traceback

import numpy as np
from mpi4py import MPI

from ..errors import DemflowError


ABORT_GRACE_S = 0.5     # s between printing a rank's error and aborting the job


class ParticlesLost(DemflowError):
    exit_status = 3


def id_checksum(comm, gid: np.ndarray) -> tuple[int, int, int]:
    """(count, sum, xor) of the global ids over all ranks."""
    g = np.asarray(gid, dtype=np.int64)
    count = comm.allreduce(int(g.shape[0]), op=MPI.SUM)
    total = comm.allreduce(int(g.sum(dtype=np.int64)) if g.size else 0, op=MPI.SUM)
    x = int(np.bitwise_xor.reduce(g)) if g.size else 0
    xor = comm.allreduce(x, op=MPI.BXOR)
    return count, total, xor


def verify_checksum(comm, gid, expected, where: str, step: int) -> None:
    got = id_checksum(comm, gid)
    if got != expected:
        raise ParticlesLost(
            f"particles lost or duplicated in {where} at step {step}: count/sum/xor of ids "
            f"{expected} before, {got} after")


def install_abort_hook(comm) -> None:
    """On an unhandled exception in any rank: print it with the rank, then abort every rank.

    A DemflowError prints its message only; its exit status is passed to MPI_Abort. The
    message is flushed and given a moment to travel through the launcher's output forwarding
    before the abort tears the job down (without it, 3 of 17 two-rank runs lost it).
    """
    if comm.size == 1:
        return

    def hook(kind, value, tb):
        if isinstance(value, DemflowError):
            sys.stderr.write(f"demflow: error on rank {comm.rank}: {value}\n")
            status = value.exit_status
        else:
            sys.stderr.write(f"demflow: unhandled exception on rank {comm.rank} of {comm.size}:\n")
            traceback.print_exception(kind, value, tb)
            status = 1
        sys.stderr.flush()
        time.sleep(ABORT_GRACE_S)
        comm.Abort(status)

    sys.excepthook = hook
