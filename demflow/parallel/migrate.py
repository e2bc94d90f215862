"""Migration of particles and their contact history at repartitioning.

One ``Alltoallv`` carries, for each destination, the packed rows of the leaving particles
followed by their history entries (owner id, partner id, tangential spring); the particles
that stay are only compacted where they live (host or device). Afterwards the received
history is laid out as the "previous" neighbour list of the new owned set, so that the
rebuild that follows remaps it by partner id exactly as on a single rank. The global
count and the id checksum are verified; a mismatch stops the run.
"""

from __future__ import annotations

import numpy as np
from mpi4py import MPI

from ..state import NeighbourList, Particles
from .comm import id_checksum, verify_checksum
from .ghosts import _displ

HISTORY_WIDTH = 5   # owner gid, partner gid, spring (3)


def stored_springs(nl: NeighbourList | None):
    """(owner row, partner id, spring) of every stored (non-zero) spring of a host list."""
    if nl is None or nl.spring.shape[0] == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3))
    spring = nl.entry_springs()
    entries = np.nonzero(np.any(spring != 0.0, axis=1))[0]
    owner = np.searchsorted(nl.offsets, entries, side="right") - 1
    return owner, nl.nbr_gid[entries], spring[entries]


def migrate(comm, rows, springs, dest: np.ndarray, history: bool, step: int,
            skin: float) -> NeighbourList:
    """Send every owned particle i with ``dest[i]`` != this rank there; the others stay where
    they are. ``rows`` holds the particle rows (a host :class:`Particles`, or a GPU rank's
    :class:`demflow.device.DeviceRows`); ``springs`` is the stored history as
    (owner row, partner id, spring). Return the history of the new owned rows (the staying
    rows, in their order, then the arrivals by source rank) as a NeighbourList whose nbr and
    mirror are not used."""
    size, rank = comm.size, comm.rank
    dest = np.asarray(dest, dtype=np.int64)
    gid = rows.owned("gid")
    before = id_checksum(comm, gid)
    names = Particles.MIGRATING
    width = rows.row_width(names)
    stays = dest == rank
    leave = np.nonzero(~stays)[0]
    order = leave[np.argsort(dest[leave], kind="stable")]
    counts = np.bincount(dest[leave], minlength=size)
    owner, partner, spring = springs if history else (np.zeros(0, np.int64),) * 3
    hist = np.zeros((len(owner), HISTORY_WIDTH))
    if len(owner):
        hist[:, 0] = gid[owner]
        hist[:, 1] = partner
        hist[:, 2:] = spring
    h_dest = dest[owner]
    h_leave = np.nonzero(h_dest != rank)[0]
    h_order = h_leave[np.argsort(h_dest[h_leave], kind="stable")]
    h_counts = np.bincount(h_dest[h_leave], minlength=size)
    hist_stay = hist[h_dest == rank]
    packed = rows.pack(order, names)
    hist = hist[h_order]
    # one buffer: per destination its rows, then its history entries
    send_sizes = counts * width + h_counts * HISTORY_WIDTH
    chunks = []
    r0 = h0 = 0
    for q in range(size):
        chunks.append(packed[r0:r0 + counts[q]].ravel())
        chunks.append(hist[h0:h0 + h_counts[q]].ravel())
        r0 += counts[q]
        h0 += h_counts[q]
    sendbuf = np.concatenate(chunks) if chunks else np.zeros(0)
    meta = np.stack([counts, h_counts], axis=1).astype(np.int64)
    recv_meta = np.empty_like(meta)
    comm.Alltoall(meta, recv_meta)
    recv_sizes = recv_meta[:, 0] * width + recv_meta[:, 1] * HISTORY_WIDTH
    recvbuf = np.empty(int(recv_sizes.sum()))
    comm.Alltoallv([sendbuf, (send_sizes, _displ(send_sizes)), MPI.DOUBLE],
                   [recvbuf, (recv_sizes, _displ(recv_sizes)), MPI.DOUBLE])
    new_rows, new_hist = [], [hist_stay]
    pos = 0
    for q in range(size):
        k, h = recv_meta[q]
        new_rows.append(recvbuf[pos:pos + k * width].reshape(k, width))
        pos += k * width
        new_hist.append(recvbuf[pos:pos + h * HISTORY_WIDTH].reshape(h, HISTORY_WIDTH))
        pos += h * HISTORY_WIDTH
    rows_in = np.concatenate(new_rows) if new_rows else np.zeros((0, width))
    hist_in = np.concatenate(new_hist)
    keep = np.nonzero(stays)[0]
    n_new = len(keep) + rows_in.shape[0]
    rows.compact(keep, n_new)
    rows.unpack_into(rows_in, len(keep), names)
    gid = rows.owned("gid")
    verify_checksum(comm, gid, before, "migration", step)
    return history_as_list(gid, rows.real, hist_in, history, skin)


def migration_costs(migrations) -> list:
    """Per migration, from every rank's ``RunContext.migration_log`` (rank order; the same
    steps on every rank): its step, the share of the particles that changed rank, rank 0's
    time and the slowest rank's (cuts and exchange, waits included; s)."""
    if not migrations or not migrations[0]:
        return []
    out = []
    for i, first in enumerate(migrations[0]):
        owned = sum(r[i]["owned"] for r in migrations)
        out.append({"step": first["step"],
                    "moved": sum(r[i]["sent"] for r in migrations) / max(owned, 1),
                    "rank0_s": first["cuts_s"] + first["migrate_s"],
                    "slowest_s": max(r[i]["cuts_s"] + r[i]["migrate_s"] for r in migrations)})
    return out


def history_as_list(gid: np.ndarray, real, hist: np.ndarray, history: bool,
                    skin: float) -> NeighbourList:
    """History rows (owner id, partner id, spring) as the list of the owned rows whose ids
    are ``gid``: each row's entries sorted by partner id, as a rebuild's remap expects."""
    n = len(gid)
    if not history or hist.shape[0] == 0:
        return NeighbourList.empty(n, real, history, skin)
    owner_gid = hist[:, 0].astype(np.int64)
    partner = hist[:, 1].astype(np.int64)
    by_gid = np.argsort(gid)
    row = by_gid[np.searchsorted(gid, owner_gid, sorter=by_gid)]
    spring = hist[:, 2:]
    # the staying rows keep their order and their history comes first, then each source's
    # arrivals in its row order: the entries are usually in (row, partner) order already,
    # which one pass checks; the sort is the fallback
    if not np.all((row[1:] > row[:-1]) | ((row[1:] == row[:-1]) & (partner[1:] > partner[:-1]))):
        order = np.lexsort((partner, row))
        row, partner, spring = row[order], partner[order], spring[order]
    offsets = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(row, minlength=n), out=offsets[1:])
    m = len(row)
    return NeighbourList(offsets, np.zeros(m, np.int64), partner, np.zeros(m, np.int64),
                         np.zeros(m, np.int8), spring.astype(real), n, skin)
