"""Ghost particles: exact copies of other ranks' particles near this rank's own, and the
periodic images of any rank's particles (its own included).

At a rebuild every rank publishes the bounding box of its owned particles; each rank sends to
every other rank the owned particles within 2 r_max + skin of that box (a pair closer than
r_i + r_j + skin has both partners within that distance of each other's box). With periodic
axes each shift s of the period (:meth:`PeriodicBox.shifts`) is tried too: a particle whose
image x + s lies within that distance of a box (this rank's own among them) is sent with its
x shifted by s, keeping its global id. The send lists are kept until the next rebuild; on
every other step only x, v and omega travel, with one ``Alltoallv`` of fixed counts. The
boxes are those of the particles themselves, not the RCB boxes: between repartitions
particles may drift out of their RCB box.
"""

from __future__ import annotations

import time

import numpy as np

from ..state import Particles
from .rcb import point_bounds


def _displ(sizes) -> np.ndarray:
    """The displacements of consecutive blocks of these sizes (an Alltoallv layout)."""
    d = np.zeros(len(sizes), dtype=np.int64)
    np.cumsum(sizes[:-1], out=d[1:])
    return d


def owned_bounds(p: Particles) -> np.ndarray:
    return _bounds_of(p.x[:p.n_owned].astype(np.float64))


def _bounds_of(x: np.ndarray) -> np.ndarray:
    return np.stack(point_bounds(x))


def select_ghosts(x: np.ndarray, bounds: np.ndarray, rank: int, halo: float, shifts=None):
    """For every rank q, the indices of the points whose image x + s lies within ``halo``
    of q's box, and each one's shift s: over the zero shift (q != rank only) and then each
    periodic shift in turn (``shifts``: (n_shifts, 3), zero first; None: none)."""
    from ..kernels.cells import halo_mask

    x = np.ascontiguousarray(x, dtype=np.float64)
    bounds = np.ascontiguousarray(bounds, dtype=np.float64)
    shifts = np.zeros((1, 3)) if shifts is None else np.asarray(shifts, dtype=np.float64)
    picked = [[] for _ in range(bounds.shape[0])]
    for t, s in enumerate(shifts):
        # the zero shift skips this rank's box (its own particles); an image may not
        mask = halo_mask(x + s if t else x, bounds, rank if t == 0 else -1, float(halo))
        for q in range(bounds.shape[0]):
            rows = np.flatnonzero(mask[:, q]).astype(np.int64, copy=False)
            if len(rows):
                picked[q].append((rows, np.broadcast_to(s, (len(rows), 3))))
    return joined_selection(picked)


def joined_selection(picked):
    """Each rank's send list and its rows' shifts from its (rows, shifts) pieces, in the
    order picked."""
    send, shift = [], []
    for q in range(len(picked)):
        send.append(np.concatenate([r for r, _ in picked[q]]) if picked[q]
                    else np.zeros(0, dtype=np.int64))
        shift.append(np.concatenate([s for _, s in picked[q]]) if picked[q]
                     else np.zeros((0, 3)))
    return send, shift


class SelfComm:
    """The ghost exchange's communicator on one rank without MPI: what it sends comes back
    to itself (periodic images)."""

    rank, size = 0, 1

    @staticmethod
    def allgather(value):
        return [value]

    @staticmethod
    def Alltoall(send, recv):
        recv[...] = send

    @staticmethod
    def Alltoallv(send, recv):
        recv[0][...] = send[0]


def _double(comm):
    """MPI.DOUBLE for a real communicator (mpi4py is imported only then)."""
    if isinstance(comm, SelfComm):
        return None
    from mpi4py import MPI

    return MPI.DOUBLE


class GhostExchanger:
    """Chooses ghosts at rebuilds and refreshes them every step."""

    def __init__(self, comm, halo: float, periodic=None):
        self.comm = comm if comm is not None else SelfComm()
        comm = self.comm
        self.double = _double(comm)
        self.halo = halo
        self.shifts = periodic.shifts() if periodic is not None else None
        self.send = [np.zeros(0, dtype=np.int64)] * comm.size
        self.send_shift = None    # (rows sent, 3) m: each sent row's image shift, periodic
        self.recv_counts = np.zeros(comm.size, dtype=np.int64)
        self.version = 0          # changes whenever the send lists do
        self.idle = False         # no rank has a ghost to send until the next rebuild
        self.alone = False        # this rank holds every particle and runs steps alone
        self._plan = None         # the step refresh's rows, buffers and layouts, per version
        self.last_selection = 0.0  # s: the last rebuild's selection (the stage books it)
        # where the stage's time goes (s, this rank): the rebuilds, the step refreshes, the
        # refreshes' collective (waits for the other ranks included), the rebuilds'
        # selection of the ghosts (the boxes' gather and its wait included), and a GPU
        # rank's refresh copies: its sent rows down (after the kernels queued before), the
        # received rows up and in place
        self.seconds = {"rebuilds": 0.0, "refreshes": 0.0, "refresh_collective": 0.0,
                        "rebuild_selection": 0.0, "refresh_download": 0.0,
                        "refresh_upload": 0.0}

    def rebuild(self, p) -> None:
        """New ghost sets from the owned positions; full ghost rows exchanged. ``p``: a host
        :class:`Particles` or a GPU rank's :class:`demflow.device.DeviceRows`."""
        comm = self.comm
        n = p.n_owned
        self.last_selection = 0.0
        # (alone: this rank holds every particle, its partners are asleep)
        if self.shifts is None and (self.alone or
                                    sum(c > 0 for c in comm.allgather(n)) <= 1):
            self._none_to_send(p)
            return
        t0 = time.perf_counter()
        if hasattr(p, "select_ghosts"):     # a GPU rank's rows, chosen where they live
            bounds = np.array(comm.allgather(p.owned_bounds()))
            self.send, shift = p.select_ghosts(bounds, comm.rank, self.halo, self.shifts)
        else:
            x = np.asarray(p.owned("x"), dtype=np.float64)     # (a copy only in float32)
            bounds = np.array(comm.allgather(_bounds_of(x)))
            self.send, shift = select_ghosts(x, bounds, comm.rank, self.halo, self.shifts)
        self.last_selection = time.perf_counter() - t0
        # C order, as the warm-up compiled copy_images for (a one-rank concatenation may
        # hand back an F-ordered array, which numba compiles anew inside the time loop)
        self.send_shift = (np.ascontiguousarray(np.concatenate(shift))
                           if self.shifts is not None else None)
        send_counts = np.array([len(s) for s in self.send], dtype=np.int64)
        self.recv_counts = np.empty_like(send_counts)
        comm.Alltoall(send_counts, self.recv_counts)
        n_ghost = int(self.recv_counts.sum())
        # no rank sends a ghost (every particle on one rank and no periodic axis, as after
        # fastest_alone: take): the step refreshes skip their collective, on every rank alike
        self.idle = sum(self.comm.allgather(int(send_counts.sum()))) == 0
        self.version += 1
        p.resize(n, n_ghost)
        self._exchange(p, Particles.GHOST_FULL)

    def _none_to_send(self, p) -> None:
        """Every particle on one rank (or none anywhere) and no periodic axis: no rank has a
        ghost to send, known from the counts alone (every rank decides it from the same
        gathered counts), so neither the positions (a GPU rank's download) nor the selection
        are needed, as after ``fastest_alone: take``."""
        size = self.comm.size
        self.send = [np.zeros(0, dtype=np.int64)] * size
        self.send_shift = None
        self.recv_counts = np.zeros(size, dtype=np.int64)
        self.idle = True
        self.version += 1
        p.resize(p.n_owned, 0)

    def refresh(self, p: Particles) -> None:
        """x, v and omega of the ghosts, through buffers kept from one rebuild to the next
        (no allocation per step)."""
        from ..kernels.cells import copy_images, pack_motion, unpack_motion

        if self.idle:
            return
        if isinstance(self.comm, SelfComm):     # one rank: its images of its own rows
            copy_images(self.send[0], self.send_shift, p.n_owned, p.x, p.v, p.omega)
            return
        plan = self._plan
        if plan is None or plan[0] != self.version:
            rows = self.send_rows()
            send_counts = np.array([len(s) for s in self.send], dtype=np.int64)
            s_sizes, r_sizes = send_counts * 9, self.recv_counts * 9
            plan = self._plan = (self.version, rows, np.empty((len(rows), 9)),
                                 np.empty((int(self.recv_counts.sum()), 9)),
                                 (s_sizes, _displ(s_sizes)), (r_sizes, _displ(r_sizes)))
        _, rows, sendbuf, recvbuf, s_layout, r_layout = plan
        pack_motion(rows, p.x, p.v, p.omega, sendbuf)
        self.shift_positions(sendbuf, 0)
        t0 = time.perf_counter()
        self.comm.Alltoallv([sendbuf.ravel(), s_layout, self.double],
                            [recvbuf.ravel(), r_layout, self.double])
        self.seconds["refresh_collective"] += time.perf_counter() - t0
        unpack_motion(recvbuf, p.n_owned, p.x, p.v, p.omega)

    @staticmethod
    def warm(p: Particles) -> None:
        """Compile the step refresh's kernels (on no rows)."""
        from ..kernels.cells import copy_images, pack_motion, unpack_motion

        none = np.empty((0, 9))
        copy_images(np.zeros(0, dtype=np.int64), np.zeros((0, 3)), p.n_owned, p.x, p.v, p.omega)
        pack_motion(np.zeros(0, dtype=np.int64), p.x, p.v, p.omega, none)
        unpack_motion(none, p.n_owned, p.x, p.v, p.omega)

    def send_rows(self) -> np.ndarray:
        return np.concatenate(self.send) if self.send else np.zeros(0, dtype=np.int64)

    def shift_positions(self, rows: np.ndarray, column: int) -> None:
        """Add each sent row's image shift to its position, columns ``column`` to
        ``column`` + 2 of the packed rows (float64; exact on the periodic quantum)."""
        if self.send_shift is not None and rows.shape[0]:
            rows[:, column:column + 3] += self.send_shift

    def _exchange(self, p, names) -> None:
        width = p.row_width(names)
        sendbuf = p.pack(self.send_rows(), names)
        self.shift_positions(sendbuf, p.row_width(names[:names.index("x")]))
        recv = self.exchange_rows(sendbuf, width)
        p.unpack_into(recv, p.n_owned, names)

    def exchange_rows(self, sendbuf: np.ndarray, width: int, recvbuf=None) -> np.ndarray:
        """Packed float64 rows (in send-list order) out, the ghosts' rows in (into
        ``recvbuf``, a contiguous float64 array of at least that many rows, where given: a
        GPU rank's pinned buffer)."""
        send_counts = np.array([len(s) for s in self.send], dtype=np.int64)
        n_recv = int(self.recv_counts.sum())
        recvbuf = (np.empty(n_recv * width) if recvbuf is None
                   else recvbuf.reshape(-1)[:n_recv * width])
        s_sizes = send_counts * width
        r_sizes = self.recv_counts * width
        self.comm.Alltoallv([np.ascontiguousarray(sendbuf).ravel(), (s_sizes, _displ(s_sizes)),
                             self.double], [recvbuf, (r_sizes, _displ(r_sizes)), self.double])
        return recvbuf.reshape(-1, width)

    def permuted(self, perm: np.ndarray) -> None:
        """The owned rows were re-ordered (new row i = old row perm[i])."""
        inverse = np.empty_like(perm)
        inverse[perm] = np.arange(len(perm))
        self.send = [inverse[s] for s in self.send]
        self.version += 1
