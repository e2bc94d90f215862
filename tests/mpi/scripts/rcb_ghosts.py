"""Under mpiexec: RCB shares and tiling, ghosts against brute force, migration exactness.
Prints one JSON line from rank 0."""

import json

import numpy as np
from mpi4py import MPI

from demflow.parallel.comm import id_checksum
from demflow.parallel.ghosts import GhostExchanger, owned_bounds
from demflow.parallel.migrate import migrate, stored_springs
from demflow.parallel.rcb import weighted_rcb
from demflow.state import NeighbourList, Particles

comm = MPI.COMM_WORLD
rank, size = comm.rank, comm.size
rng = np.random.default_rng(42)
N = 6000
x_all = rng.uniform(0, 1, size=(N, 3)) * [1.0, 0.6, 0.3]
mine = np.arange(N)[np.arange(N) % size == rank]          # an arbitrary initial split
out = {}

# RCB: shares, tiling, determinism
for name, caps in (("equal", np.full(size, 1 / size)),
                   # (0.5, 0.25, 0.25) at 3 ranks: half to rank 0, the rest shared equally
                   ("given", np.array([0.5] + [0.5 / (size - 1)] * (size - 1)) if size > 1
                    else np.ones(1)),
                   ("random", rng.uniform(0.2, 1.0, size=size))):
    caps = caps / caps.sum()
    part = weighted_rcb(comm, x_all[mine], np.ones(len(mine)), mine, caps, (0, 0, 0), (1, 1, 1))
    again = weighted_rcb(comm, x_all[mine], np.ones(len(mine)), mine, caps, (0, 0, 0), (1, 1, 1))
    counts = np.bincount(part.dest, minlength=size)
    counts = comm.allreduce(counts, op=MPI.SUM)
    out[name] = {"share": (counts / N).tolist(), "caps": caps.tolist(),
                 "volume": float(np.prod(part.boxes[:, 1] - part.boxes[:, 0], axis=1).sum()),
                 "same": bool(np.array_equal(part.dest, again.dest) and part.cuts == again.cuts),
                 "inside": bool(all(np.all((x_all[mine][part.dest == r] >= part.boxes[r, 0])
                                           & (x_all[mine][part.dest == r] <= part.boxes[r, 1]))
                                    for r in range(size)))}

# migration: every particle and its history arrive exactly
p = Particles(len(mine))
p.gid[:] = mine
p.x[:] = x_all[mine]
p.v[:] = rng.normal(size=(len(mine), 3))
p.radius[:] = 0.004 + 0.002 * (mine % 5) / 5
p.mass[:] = mine * 1.5
k = 3   # three history entries per particle, partner ids gid+1..gid+3
offsets = np.arange(len(mine) + 1, dtype=np.int64) * k
partner = (mine[:, None] + np.arange(1, k + 1)).ravel()
spring = np.stack([partner * 1.0, mine.repeat(k) * 2.0, np.full(len(partner), 0.5)], axis=1)
nl = NeighbourList(offsets, np.zeros(len(partner), np.int64), partner, np.zeros(len(partner), np.int64),
                   np.zeros(len(partner), np.int8), spring, len(mine), 0.001)
before = id_checksum(comm, p.gid[:p.n_owned])
part = weighted_rcb(comm, p.x[:p.n_owned], np.ones(p.n_owned), p.gid[:p.n_owned],
                    np.full(size, 1 / size), (0, 0, 0), (1, 1, 1))
hist = migrate(comm, p, stored_springs(nl), part.dest, True, 0, nl.skin)
n = p.n_owned
ok = bool(np.array_equal(p.x[:n], x_all[p.gid[:n]]) and np.array_equal(p.mass[:n], p.gid[:n] * 1.5))
rows = np.repeat(p.gid[:n], np.diff(hist.offsets))
ok_hist = bool(np.array_equal(hist.nbr_gid, (p.gid[:n][:, None] + np.arange(1, k + 1)).ravel())
               and np.array_equal(hist.spring[:, 0], hist.nbr_gid * 1.0)
               and np.array_equal(hist.spring[:, 1], rows * 2.0))
out["migration"] = {"checksum": list(before) == list(id_checksum(comm, p.gid[:n])),
                    "rows_exact": comm.allreduce(ok, op=MPI.LAND),
                    "history_exact": comm.allreduce(ok_hist, op=MPI.LAND),
                    "all_in_box": comm.allreduce(bool(np.all((p.x[:n] >= part.boxes[rank, 0])
                                                              & (p.x[:n] <= part.boxes[rank, 1]))),
                                                 op=MPI.LAND)}

# ghosts: the set each rank receives equals a brute-force selection
halo = 0.05
gx = GhostExchanger(comm, halo)
gx.rebuild(p)
ghost_ids = np.sort(p.gid[n:p.n_total])
bounds = np.array(comm.allgather(owned_bounds(p)))
owner = np.array(comm.allgather(p.gid[:n]), dtype=object)
expect = []
for q in range(size):
    if q == rank:
        continue
    ids = owner[q]
    pts = x_all[ids]
    lo, hi = bounds[rank]
    d = np.maximum(np.maximum(lo - pts, pts - hi), 0.0)
    expect.append(ids[np.einsum("ij,ij->i", d, d) <= halo * halo])
expect = np.sort(np.concatenate(expect)) if expect else np.zeros(0, np.int64)
same = bool(np.array_equal(ghost_ids, expect))
exact = bool(np.array_equal(p.x[n:p.n_total], x_all[p.gid[n:p.n_total]]))
p.x[:n] += 0.001                    # a step: refresh moves the ghosts with their owners
gx.refresh(p)
moved = bool(np.array_equal(p.x[n:p.n_total], x_all[p.gid[n:p.n_total]] + 0.001))
out["ghosts"] = {"same_set": comm.allreduce(same, op=MPI.LAND),
                 "exact_copies": comm.allreduce(exact and moved, op=MPI.LAND),
                 "count": comm.allreduce(int(p.n_ghost), op=MPI.SUM)}

# the next rebuild: the ghosts of the moved positions, the owned rows where they were (the
# arrays' storage kept where it has room: the ghost rows alone are rewritten)
owned_before = {k: getattr(p, k)[:n].copy() for k in ("gid", "x", "v", "mass", "radius")}
x_store = p.x
gx.rebuild(p)
again = np.sort(p.gid[n:p.n_total])
bounds = np.array(comm.allgather(owned_bounds(p)))
expect = []
for q in range(size):
    if q != rank:
        pts = x_all[owner[q]] + 0.001
        d = np.maximum(np.maximum(bounds[rank][0] - pts, pts - bounds[rank][1]), 0.0)
        expect.append(owner[q][np.einsum("ij,ij->i", d, d) <= halo * halo])
expect = np.sort(np.concatenate(expect)) if expect else np.zeros(0, np.int64)
kept = all(np.array_equal(getattr(p, k)[:n], a) for k, a in owned_before.items())
out["ghosts_again"] = {
    "same_set": comm.allreduce(bool(np.array_equal(again, expect)), op=MPI.LAND),
    "exact_copies": comm.allreduce(bool(np.array_equal(p.x[n:p.n_total],
                                                       x_all[p.gid[n:p.n_total]] + 0.001)),
                                   op=MPI.LAND),
    "owned_kept": comm.allreduce(kept, op=MPI.LAND),
    "in_place": comm.allreduce(bool(np.shares_memory(x_store, p.x)), op=MPI.LAND)}


# every particle on rank 0, the others empty (as after fastest_alone: take): no rank has a
# ghost to send, which the counts alone tell, so no rank reads its positions
class Counted:
    """The rows of ``p``, counting the reads of owned columns (a GPU rank's downloads)."""

    def __init__(self, p):
        self.p, self.reads = p, 0

    def owned(self, name):
        self.reads += 1
        return self.p.owned(name)

    def __getattr__(self, name):
        return getattr(self.p, name)


alone = Particles(N if rank == 0 else 0)
if rank == 0:
    alone.gid[:] = np.arange(N)
    alone.x[:] = x_all
counted = Counted(alone)
gx_alone = GhostExchanger(comm, halo)
gx_alone.rebuild(counted)
gx_alone.refresh(alone)
out["alone"] = {"idle": comm.allreduce(bool(gx_alone.idle), op=MPI.LAND),
                "ghosts": comm.allreduce(int(alone.n_ghost), op=MPI.SUM),
                "reads": comm.allreduce(counted.reads, op=MPI.SUM),
                "owned_kept": comm.allreduce(bool(alone.n_owned == (N if rank == 0 else 0)
                                                  and np.array_equal(alone.x[:alone.n_owned],
                                                                     x_all[:alone.n_owned])),
                                             op=MPI.LAND)}
if rank == 0:
    print(json.dumps(out))
