"""Each rank of a node on cores of its own (``parallel.pin``).

Ranks that float over a node's cores take each other's cores whenever one of them has more
runnable threads than its share: an MPI rank that waits in a collective polls at full speed,
and a thread pool may outnumber its rank's threads. A GPU rank suffers most: its kernels wait
for its one host thread to launch them, so each time slice that thread loses to another
rank stalls the device (in the paper's heterogeneous run, the GPU rank's device time per
particle was three times its time alone). Pinned, the ranks of a node hold disjoint blocks
of cores, as many as each rank's threads (``parallel.threads``), in local rank order, like
``mpirun --map-by`` with per-rank widths (which Open MPI and MPICH accept only through rank
files or host-specific options).

The pool is the union of the cores the node's ranks may run on when the run starts (the
launcher's binding, a batch system's cgroup). Every thread of the process is pinned (the
numba thread pool already runs when the layout is known), through Linux's per-thread
sched_setaffinity on each entry of /proc/self/task. Where the ranks ask for more threads than
the pool has cores, or the platform has no per-thread affinity, nothing is pinned and the
run says why.
"""

from __future__ import annotations

import os


def core_blocks(threads: list[int], pool: list[int]) -> list[list[int]] | None:
    """Consecutive blocks of ``pool`` (sorted core ids), ``threads[i]`` cores for local rank
    i; None where the pool has fewer cores than the threads asked."""
    pool = sorted(pool)
    if sum(threads) > len(pool):
        return None
    blocks, start = [], 0
    for t in threads:
        blocks.append(pool[start:start + t])
        start += t
    return blocks


def pin_process(cores: list[int]) -> int:
    """Pin every thread of this process to ``cores``; returns the number of threads pinned
    (threads that end meanwhile are skipped)."""
    pinned = 0
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), cores)
            pinned += 1
        except (ProcessLookupError, PermissionError):
            continue
    return pinned


def pin_ranks(comm, threads: int) -> tuple[list[int] | None, str]:
    """Collective over ``comm``: pin this rank to a block of its node's cores as wide as its
    ``threads``. Returns (its cores, or None, and the reason when none)."""
    from mpi4py import MPI

    supported = hasattr(os, "sched_setaffinity") and os.path.isdir("/proc/self/task")
    local = comm.Split_type(MPI.COMM_TYPE_SHARED)
    try:
        mine = sorted(os.sched_getaffinity(0)) if supported else []
        asks = local.allgather((threads, mine, supported))
        local_rank = local.rank
    finally:
        local.Free()
    if not all(s for _, _, s in asks):
        return None, "this platform has no per-thread core affinity"
    pool = sorted(set().union(*(set(m) for _, m, _ in asks)))
    widths = [t for t, _, _ in asks]
    blocks = core_blocks(widths, pool)
    if blocks is None:
        return None, (f"the node's ranks ask for {sum(widths)} threads and may run on "
                      f"{len(pool)} cores")
    cores = blocks[local_rank]
    pin_process(cores)
    return cores, ""


def cores_text(cores: list[int]) -> str:
    """0-3,8 for [0, 1, 2, 3, 8]."""
    out, i = [], 0
    while i < len(cores):
        j = i
        while j + 1 < len(cores) and cores[j + 1] == cores[j] + 1:
            j += 1
        out.append(str(cores[i]) if i == j else f"{cores[i]}-{cores[j]}")
        i = j + 1
    return ",".join(out)
