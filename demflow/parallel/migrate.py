"""Migration of particles and their contact history at repartitioning.

One ``Alltoallv`` carries, for each destination, the packed rows of the leaving particles,
their history entries (the owner's place among the rows sent there, partner id, tangential
spring), then the walls' and meshes' contact state of those of them that have any (their
place, the state's columns: ``Particles.CONTACT_STATE``, most of a row in a scene with
meshes and zero for a particle that touches no wall); the particles that stay are only
compacted where they live (host or device). Afterwards the history is laid out as the "previous" neighbour list of the new
owned set, so that the rebuild that follows remaps it by partner id exactly as on a single
rank. Each entry's new row follows from where its owner lands (a staying row keeps its
order, an arrival follows its source's block), with no search by id: a GPU rank that takes
most particles holds millions of entries. The global count and the id checksum are
verified; a mismatch stops the run.
"""

from __future__ import annotations

import time

import numpy as np
from mpi4py import MPI

from ..state import NeighbourList, Particles
from .comm import id_checksum, verify_checksum
from .ghosts import _displ

# history rows: owner (its id in a checkpoint; in a migration its place among the rows sent),
# partner id, spring (3)
HISTORY_WIDTH = 5


def stored_springs(nl: NeighbourList | None):
    """(owner row, partner id, spring) of every stored (non-zero) spring of a host list."""
    if nl is None or nl.spring.shape[0] == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3))
    spring = nl.entry_springs()
    entries = np.nonzero(np.any(spring != 0.0, axis=1))[0]
    owner = np.searchsorted(nl.offsets, entries, side="right") - 1
    return owner, nl.nbr_gid[entries], spring[entries]


def migrate(comm, rows, springs, dest: np.ndarray, history: bool, step: int,
            skin: float, phases: dict | None = None, sent: dict | None = None) -> NeighbourList:
    """Send every owned particle i with ``dest[i]`` != this rank there; the others stay where
    they are. ``rows`` holds the particle rows (a host :class:`Particles`, or a GPU rank's
    :class:`demflow.device.DeviceRows`); ``springs`` is the stored history as
    (owner row, partner id, spring). Return the history of the new owned rows (the staying
    rows, in their order, then the arrivals by source rank) as a NeighbourList whose nbr and
    mirror are not used. ``phases``, where given, takes each phase's seconds on this rank:
    ``pack`` (the ids' checksum before, the leaving rows and history), ``exchange`` (the
    two collectives, waits included), ``place`` (the compaction and the arrivals' rows put
    in place), ``check`` (the id checksum after) and ``history`` (the new rows' history
    laid out). ``sent``, where given, takes the bytes this rank sent (``bytes``) and how
    many of the rows it sent carried a contact state (``contact_rows``)."""
    clock = _PhaseClock(phases)
    size, rank = comm.size, comm.rank
    dest = np.asarray(dest, dtype=np.int64)
    gid = rows.owned("gid")
    before = id_checksum(comm, gid)
    names, sparse = Particles.MIGRATING_DENSE, Particles.CONTACT_STATE
    width = rows.row_width(names)
    c_width = rows.row_width(sparse)
    stays = dest == rank
    leave = np.nonzero(~stays)[0]
    order = leave[np.argsort(dest[leave], kind="stable")]
    counts = np.bincount(dest[leave], minlength=size)
    owner, partner, spring = springs if history else (np.zeros(0, np.int64),) * 3
    h_dest = dest[owner]
    h_stays = h_dest == rank
    h_leave = np.nonzero(~h_stays)[0]
    h_order = h_leave[np.argsort(h_dest[h_leave], kind="stable")]
    h_counts = np.bincount(h_dest[h_leave], minlength=size)
    # each leaving row's place in its destination's block, which the receiver adds to the
    # block's first row (blocks in dest order, rows in row order within each)
    slot = np.zeros(len(dest), dtype=np.int64)
    slot[order] = np.arange(len(order)) - np.repeat(_displ(counts), counts)
    hist = np.empty((len(h_order), HISTORY_WIDTH))
    hist[:, 0] = slot[owner[h_order]]
    hist[:, 1] = partner[h_order]
    hist[:, 2:] = spring[h_order]
    packed = rows.pack(order, names)
    # the leaving rows with a contact state (in send order, so by destination): their place
    # in their destination's block, then the state
    touched = (order[rows.rows_with_bits(order, sparse)] if c_width
               else np.zeros(0, dtype=np.int64))
    c_counts = np.bincount(dest[touched], minlength=size)
    contact = np.empty((len(touched), 1 + c_width))
    contact[:, 0] = slot[touched]
    contact[:, 1:] = rows.pack(touched, sparse)
    c_entry = 1 + c_width
    # one buffer: per destination its rows, its history entries, its contact states
    send_sizes = counts * width + h_counts * HISTORY_WIDTH + c_counts * c_entry
    chunks = []
    r0 = h0 = c0 = 0
    for q in range(size):
        chunks.append(packed[r0:r0 + counts[q]].ravel())
        chunks.append(hist[h0:h0 + h_counts[q]].ravel())
        chunks.append(contact[c0:c0 + c_counts[q]].ravel())
        r0 += counts[q]
        h0 += h_counts[q]
        c0 += c_counts[q]
    sendbuf = np.concatenate(chunks) if chunks else np.zeros(0)
    if sent is not None:
        sent.update(bytes=int(sendbuf.nbytes), contact_rows=len(touched))
    clock("pack")
    meta = np.stack([counts, h_counts, c_counts], axis=1).astype(np.int64)
    recv_meta = np.empty_like(meta)
    comm.Alltoall(meta, recv_meta)
    recv_sizes = (recv_meta[:, 0] * width + recv_meta[:, 1] * HISTORY_WIDTH
                  + recv_meta[:, 2] * c_entry)
    recvbuf = np.empty(int(recv_sizes.sum()))
    comm.Alltoallv([sendbuf, (send_sizes, _displ(send_sizes)), MPI.DOUBLE],
                   [recvbuf, (recv_sizes, _displ(recv_sizes)), MPI.DOUBLE])
    clock("exchange")
    keep = np.nonzero(stays)[0]
    # the staying rows keep their order: old row -> new row
    if len(keep) == len(dest):
        h_row, h_partner, h_spring = [owner], [partner], [spring]
    else:
        new_row = np.cumsum(stays) - 1
        h_row, h_partner, h_spring = [new_row[owner[h_stays]]], [partner[h_stays]], \
            [spring[h_stays]]
    n_new = len(keep) + int(recv_meta[:, 0].sum())
    rows.compact(keep, n_new)
    # each source's rows go into place from the receive buffer (no joined copy of them)
    pos, first = 0, len(keep)
    # (the arrivals' contact state is zero after the compaction: only the sent ones land)
    c_rows, c_blocks = [], []
    for q in range(size):
        k, h, c = recv_meta[q]
        rows.unpack_into(recvbuf[pos:pos + k * width].reshape(k, width), first, names)
        pos += k * width
        if h:       # (a rank that receives no history keeps its own entries uncopied)
            block = recvbuf[pos:pos + h * HISTORY_WIDTH].reshape(h, HISTORY_WIDTH)
            h_row.append(first + block[:, 0].astype(np.int64))
            h_partner.append(block[:, 1].astype(np.int64))
            h_spring.append(block[:, 2:])
        pos += h * HISTORY_WIDTH
        if c:
            block = recvbuf[pos:pos + c * c_entry].reshape(c, c_entry)
            c_rows.append(first + block[:, 0].astype(np.int64))
            c_blocks.append(block[:, 1:])
        pos += c * c_entry
        first += k
    if c_rows:      # every source's contact states in one scatter
        rows.unpack_at(_joined(c_blocks), _joined(c_rows), sparse)
    clock("place")
    gid = rows.owned("gid")
    verify_checksum(comm, gid, before, "migration", step)
    clock("check")
    if not history:
        return NeighbourList.empty(n_new, rows.real, history, skin)
    nl = history_of_rows(n_new, rows.real, _joined(h_row), _joined(h_partner),
                         _joined(h_spring), history, skin)
    clock("history")
    return nl


class _PhaseClock:
    """Books the seconds since its last call under a phase's name (nothing without a dict)."""

    def __init__(self, phases: dict | None):
        self.phases = phases
        self.t = time.perf_counter()

    def __call__(self, name: str) -> None:
        if self.phases is not None:
            now = time.perf_counter()
            self.phases[name] = self.phases.get(name, 0.0) + now - self.t
            self.t = now


def _joined(parts: list) -> np.ndarray:
    """One array of the parts (the only part itself, uncopied)."""
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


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
    """History rows (owner id, partner id, spring), as a checkpoint stores them, as the list
    of the owned rows whose ids are ``gid``."""
    if not history or hist.shape[0] == 0:
        return NeighbourList.empty(len(gid), real, history, skin)
    by_gid = np.argsort(gid)
    row = by_gid[np.searchsorted(gid, hist[:, 0].astype(np.int64), sorter=by_gid)]
    return history_of_rows(len(gid), real, row, hist[:, 1].astype(np.int64), hist[:, 2:],
                           history, skin)


def history_of_rows(n: int, real, row: np.ndarray, partner: np.ndarray, spring: np.ndarray,
                    history: bool, skin: float) -> NeighbourList:
    """History entries (owner row, partner id, spring) as the list of ``n`` owned rows:
    each row's entries sorted by partner id, as a rebuild's remap expects."""
    if not history or len(row) == 0:
        return NeighbourList.empty(n, real, history, skin)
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
                         np.zeros(m, np.int8), np.ascontiguousarray(spring, dtype=real), n,
                         skin)
