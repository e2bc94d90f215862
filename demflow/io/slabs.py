"""Shared by the HDF5 writers: the choice of back end and the redistribution of rows into
contiguous id ranges, one per rank, for collective (mpio) slab writes.

The ranges split the ids' values, not their count: where outlets have removed particles
the ids have gaps, and rank r receives the rows whose ids lie in [r E/P, (r+1) E/P), E
being one more than the largest id. Each rank's rows, sorted, then go at the exclusive scan
of the ranks' counts, which is the gathered writer's layout (every row in id order)."""

from __future__ import annotations

import os

import h5py
import numpy as np

BACKEND_ENV = "DEMFLOW_CHECKPOINT_BACKEND"   # "gather" forces the gathered writer


def backend(ctx) -> str:
    """``mpio`` when h5py is built with MPI and there are several ranks, else ``gather``."""
    if ctx.size > 1 and h5py.get_config().mpi and os.environ.get(BACKEND_ENV) != "gather":
        return "mpio"
    return "gather"


def every_rank_has_rows(comm, n_local: int) -> bool:
    """Whether no rank's slab is empty (collective: the same answer on every rank)."""
    from mpi4py import MPI

    return bool(comm.allreduce(1 if n_local else 0, op=MPI.MIN))


def write_slab(ds, arr, start: int, collective: bool) -> None:
    """Rows ``arr`` into ``ds`` from row ``start``: with collective I/O where every rank has
    rows (``every_rank_has_rows``), else with independent I/O by the ranks that have some.
    h5py skips a write that selects nothing, so a rank with an empty slab would never join
    a collective write and the others would wait for it forever (a rank left without
    particles by outlets, or without contacts)."""
    if collective:
        with ds.collective:
            ds[start:start + arr.shape[0]] = arr
    elif arr.shape[0]:
        ds[start:start + arr.shape[0]] = arr


def id_end(comm, ids) -> int:
    """One more than the largest id on any rank (0 where there is none); collective."""
    from mpi4py import MPI

    return int(comm.allreduce(int(ids.max()) + 1 if ids.size else 0, op=MPI.MAX))


def by_id_range(comm, columns, key, end):
    """Send rows to the rank that owns their id range (rank r: ids in [r E/P, (r+1) E/P), E =
    ``end``, one more than the largest id) with one Alltoallv; return the received columns
    (bit-exact, unsorted)."""
    from mpi4py import MPI

    from ..parallel.migrate import _displ
    from ..state import pack_columns, unpack_columns

    size = comm.size
    bounds = np.array([r * end // size for r in range(size + 1)])
    dest = np.searchsorted(bounds, key, side="right") - 1
    order = np.argsort(dest, kind="stable")
    counts = np.bincount(dest, minlength=size).astype(np.int64)
    packed = pack_columns([c[order] for c in columns], len(order))
    width = packed.shape[1]
    recv_counts = np.empty_like(counts)
    comm.Alltoall(counts, recv_counts)
    out = np.empty((int(recv_counts.sum()), width))
    s_sizes, r_sizes = counts * width, recv_counts * width
    comm.Alltoallv([packed.ravel(), (s_sizes, _displ(s_sizes)), MPI.DOUBLE],
                   [out.reshape(-1), (r_sizes, _displ(r_sizes)), MPI.DOUBLE])
    return unpack_columns(out, columns)


def id_slab(comm, columns: dict, id_key: str = "id"):
    """This rank's contiguous block of rows in id order: (columns, first row, total rows,
    the ranges' end E for :func:`by_id_range` of rows that go with them); collective."""
    from mpi4py import MPI

    ids = columns[id_key].astype(np.int64)
    end = id_end(comm, ids)
    keys = list(columns)
    got = dict(zip(keys, by_id_range(comm, [columns[k] for k in keys], ids, end)))
    order = np.argsort(got[id_key], kind="stable")
    got = {k: v[order] for k, v in got.items()}
    n_local = got[id_key].shape[0]
    start = comm.exscan(n_local)            # None on rank 0
    start = 0 if comm.rank == 0 else int(start)
    n_total = int(comm.allreduce(n_local))
    # a duplicated id would break the layout: every rank learns it and raises alike (one
    # rank's error here would leave the others in the collective writes)
    dup = n_local > 1 and not bool((np.diff(got[id_key].astype(np.int64)) > 0).all())
    if comm.allreduce(dup, op=MPI.LOR):
        from ..parallel.comm import ParticlesLost

        raise ParticlesLost("particles duplicated: two rows to be written carry the same id")
    return got, start, n_total, end


