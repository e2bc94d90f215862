"""Ghost particles: exact copies of other ranks' particles near this rank's own.

At a rebuild every rank publishes the bounding box of its owned particles; each rank sends to
every other rank the owned particles within 2 r_max + skin of that box (a pair closer than
r_i + r_j + skin has both partners within that distance of each other's box). The send
lists are kept until the next rebuild; on every other step only x, v and omega travel, with
one ``Alltoallv`` of fixed counts. The boxes are those of the particles themselves, not the
RCB boxes: between repartitions particles may drift out of their RCB box.
"""

from __future__ import annotations

import numpy as np
from mpi4py import MPI

from ..state import Particles
from .migrate import _displ


def owned_bounds(p: Particles) -> np.ndarray:
    return _bounds_of(p.x[:p.n_owned].astype(np.float64))


def _bounds_of(x: np.ndarray) -> np.ndarray:
    if x.shape[0] == 0:
        return np.array([[np.inf] * 3, [-np.inf] * 3])
    return np.stack([x.min(axis=0), x.max(axis=0)])


def select_ghosts(x: np.ndarray, bounds: np.ndarray, rank: int, halo: float):
    """For every rank q != rank, the indices of points within ``halo`` of q's box."""
    from ..kernels.cells import halo_mask

    mask = halo_mask(np.ascontiguousarray(x, dtype=np.float64),
                     np.ascontiguousarray(bounds, dtype=np.float64), rank, float(halo))
    return [np.flatnonzero(mask[:, q]).astype(np.int64, copy=False)
            for q in range(bounds.shape[0])]


class GhostExchanger:
    """Chooses ghosts at rebuilds and refreshes them every step."""

    def __init__(self, comm, halo: float):
        self.comm = comm
        self.halo = halo
        self.send = [np.zeros(0, dtype=np.int64)] * comm.size
        self.recv_counts = np.zeros(comm.size, dtype=np.int64)
        self.version = 0          # changes whenever the send lists do
        self._plan = None         # the step refresh's rows, buffers and layouts, per version

    def rebuild(self, p) -> None:
        """New ghost sets from the owned positions; full ghost rows exchanged. ``p``: a host
        :class:`Particles` or a GPU rank's :class:`demflow.device.DeviceRows`."""
        comm = self.comm
        n = p.n_owned
        x = p.owned("x").astype(np.float64)
        bounds = np.array(comm.allgather(_bounds_of(x)))
        self.send = select_ghosts(x, bounds, comm.rank, self.halo)
        send_counts = np.array([len(s) for s in self.send], dtype=np.int64)
        self.recv_counts = np.empty_like(send_counts)
        comm.Alltoall(send_counts, self.recv_counts)
        n_ghost = int(self.recv_counts.sum())
        self.version += 1
        p.resize(n, n_ghost)
        self._exchange(p, Particles.GHOST_FULL)

    def refresh(self, p: Particles) -> None:
        """x, v and omega of the ghosts, through buffers kept from one rebuild to the next
        (no allocation per step)."""
        from ..kernels.cells import pack_motion, unpack_motion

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
        self.comm.Alltoallv([sendbuf.ravel(), s_layout, MPI.DOUBLE],
                            [recvbuf.ravel(), r_layout, MPI.DOUBLE])
        unpack_motion(recvbuf, p.n_owned, p.x, p.v, p.omega)

    @staticmethod
    def warm(p: Particles) -> None:
        """Compile the step refresh's kernels (on no rows)."""
        from ..kernels.cells import pack_motion, unpack_motion

        none = np.empty((0, 9))
        pack_motion(np.zeros(0, dtype=np.int64), p.x, p.v, p.omega, none)
        unpack_motion(none, p.n_owned, p.x, p.v, p.omega)

    def send_rows(self) -> np.ndarray:
        return np.concatenate(self.send) if self.send else np.zeros(0, dtype=np.int64)

    def _exchange(self, p, names) -> None:
        width = p.row_width(names)
        recv = self.exchange_rows(p.pack(self.send_rows(), names), width)
        p.unpack_into(recv, p.n_owned, names)

    def exchange_rows(self, sendbuf: np.ndarray, width: int) -> np.ndarray:
        """Packed float64 rows (in send-list order) out, the ghosts' rows in."""
        send_counts = np.array([len(s) for s in self.send], dtype=np.int64)
        recvbuf = np.empty(int(self.recv_counts.sum()) * width)
        s_sizes = send_counts * width
        r_sizes = self.recv_counts * width
        self.comm.Alltoallv([np.ascontiguousarray(sendbuf).ravel(), (s_sizes, _displ(s_sizes)),
                             MPI.DOUBLE], [recvbuf, (r_sizes, _displ(r_sizes)), MPI.DOUBLE])
        return recvbuf.reshape(-1, width)

    def permuted(self, perm: np.ndarray) -> None:
        """The owned rows were re-ordered (new row i = old row perm[i])."""
        inverse = np.empty_like(perm)
        inverse[perm] = np.arange(len(perm))
        self.send = [inverse[s] for s in self.send]
        self.version += 1
