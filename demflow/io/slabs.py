"""Shared by the HDF5 writers: the choice of back end and the redistribution of rows into
contiguous id ranges, one per rank, for collective (mpio) slab writes."""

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


def by_id_range(comm, columns, key, n_total):
    """Send rows to the rank that owns their id range (rank r: [r N/P, (r+1) N/P)) with one
    Alltoallv; return the received columns (bit-exact, unsorted)."""
    from mpi4py import MPI

    from ..parallel.migrate import _displ
    from ..state import pack_columns, unpack_columns

    size = comm.size
    bounds = np.array([r * n_total // size for r in range(size + 1)])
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
    """This rank's contiguous block of rows in id order: (columns, first row, total rows)."""
    from ..parallel.comm import id_checksum

    ids = columns[id_key].astype(np.int64)
    n_total = id_checksum(comm, ids)[0]
    keys = list(columns)
    got = dict(zip(keys, by_id_range(comm, [columns[k] for k in keys], ids, n_total)))
    order = np.argsort(got[id_key], kind="stable")
    got = {k: v[order] for k, v in got.items()}
    start = comm.rank * n_total // comm.size
    if not np.array_equal(got[id_key], np.arange(start, start + got[id_key].shape[0])):
        raise RuntimeError("rows are not the contiguous id range of this rank")
    return got, start, n_total


