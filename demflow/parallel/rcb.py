"""Parallel weighted recursive coordinate bisection (RCB) over any mpi4py communicator.

Ranks carry capacities c_r (summing to 1); particles carry costs (1 by default). A group of
ranks [a, b) is split at m = (a + b) // 2; the cut is placed across the longest extent of the
group's particles so that the cost below the cut is (c_a + ... + c_{m-1}) / (c_a + ... + c_{b-1})
of the group's cost, found by bisection of the cut coordinate with one ``Allreduce`` per
iteration until the cost below is within ``tol`` (1e-3) of that target (Berger and Bokhari,
IEEE Trans. Comput. 36 (1987) 570). Where many particles share the cut coordinate (a lattice
plane), the plane is split by global id with a second bisection, so the target is met on
lattices too; the box cut lies on that plane. Every rank takes part in every cut, so the sequence of
collectives is the same everywhere; the particles stay where they are while the cuts are
found. The same input gives the same cuts; a small change of capacities moves each cut a
little, so repartitioning moves few particles. A repartition keeps each group's cut axis
of the partition before it (``axes``) while that axis's extent is at least ``KEEP_AXIS`` of
the longest: where the extents are alike (a column as wide as it is tall) the longest axis
otherwise changes with the flow, and a new axis sends most particles to another rank (as
Zoltan's RCB_LOCK_DIRECTIONS, with a limit on how flat the kept cut may make the boxes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from mpi4py import MPI

MAX_ITERATIONS = 200
# a previous cut axis is kept while its extent is at least this share of the longest: the
# cut plane is then at most 1.5 times the area of a cut across the longest extent
KEEP_AXIS = 2.0 / 3.0


@dataclass
class Partition:
    dest: np.ndarray        # destination rank of each local particle
    boxes: np.ndarray       # (P, 2, 3): lo, hi of each rank's RCB box (they tile the domain)
    cuts: list              # (rank range a, b, axis, coordinate) in the order they were made

    @property
    def axes(self) -> dict:
        """The cut axis of each rank range (a, b): a later partition's ``axes``."""
        return {(a, b): axis for a, b, axis, _ in self.cuts}


def point_bounds(pts: np.ndarray):
    """(lo, hi): the smallest and largest coordinate of points (n, 3) on each axis (+inf and
    -inf for no point), column by column: numpy's reduction over axis 0 of an (n, 3) array
    strides across its rows, 19 ms for 600,000 of them against 1.5 ms for three columns."""
    if pts.shape[0] == 0:
        return np.full(3, np.inf), np.full(3, -np.inf)
    return (np.array([pts[:, k].min() for k in range(3)]),
            np.array([pts[:, k].max() for k in range(3)]))


def _bisect(lo, hi, below_of, target, tol_cost, integer=False):
    """Find a threshold in [lo, hi] whose ``below_of`` (a collective sum) is near target."""
    left, right = lo, hi
    cut = right
    best = (abs(below_of(right) - target), right)
    for _ in range(MAX_ITERATIONS):
        cut = (left + right) // 2 if integer else 0.5 * (left + right)
        if not (left < cut < right):
            break
        below = below_of(cut)
        best = min(best, (abs(below - target), cut))
        if abs(below - target) <= tol_cost:
            break
        if below < target:
            left = cut
        else:
            right = cut
    return best[1]


def weighted_rcb(comm, x, cost, gid, capacities, domain_lo, domain_hi, tol=1e-3,
                 parts=None, axes=None) -> Partition:
    """Partition the particles ``x`` (n, 3) of every rank of ``comm`` into ``parts`` parts
    (default: one per rank). With ``MPI.COMM_SELF`` one process partitions all particles.
    ``axes``: the previous partition's :attr:`Partition.axes` (the same on every rank), whose
    axes are kept where their extent allows."""
    axes = {} if axes is None else axes
    size = comm.size if parts is None else parts
    capacities = np.asarray(capacities, dtype=np.float64)
    if capacities.shape != (size,) or np.any(capacities < 0) or capacities.sum() <= 0:
        raise ValueError(f"need {size} capacities >= 0, not all 0, got {capacities}")
    x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    cost = np.asarray(cost, dtype=np.float64)
    gid = np.asarray(gid, dtype=np.int64)
    dest = np.zeros(x.shape[0], dtype=np.int64)
    boxes = np.zeros((size, 2, 3))
    cuts = []
    lo0 = np.asarray(domain_lo, dtype=np.float64)
    hi0 = np.asarray(domain_hi, dtype=np.float64)
    # a group's particles by index (ascending), gathered with np.take and split with
    # np.compress: numpy's fancy and boolean indexing took 3-8 times as long on the (n, 3)
    # positions of a rank holding most particles, where the cuts wait for that rank
    stack = [(0, size, np.arange(x.shape[0]), lo0, hi0)]
    while stack:
        a, b, idx, lo, hi = stack.pop()
        if b - a == 1:
            dest[idx] = a
            boxes[a, 0], boxes[a, 1] = lo, hi
            continue
        m = (a + b) // 2
        if capacities[a:m].sum() == 0.0 or capacities[m:b].sum() == 0.0:
            # a half of zero capacity holds nothing: the cut at its face of the box (the
            # same on every rank: no collective)
            axis = int(np.argmax(hi - lo))
            left = bool(capacities[a:m].sum() > 0.0)      # all below the cut
            lower = np.full(idx.shape[0], left)
            cut = float(hi[axis] if left else lo[axis])
        else:
            whole = len(idx) == x.shape[0]       # the first cut: every particle, in order
            group = ((x, cost, gid) if whole else
                     (np.take(x, idx, axis=0), np.take(cost, idx), np.take(gid, idx)))
            lower, cut, axis = _cut(comm, *group, lo, hi,
                                    capacities[a:m].sum() / capacities[a:b].sum(), tol,
                                    axes.get((a, b)))
        cuts.append((a, b, axis, cut))
        hi_l = hi.copy()
        hi_l[axis] = cut
        lo_r = lo.copy()
        lo_r[axis] = cut
        stack.append((m, b, np.compress(~lower, idx), lo_r, hi))
        stack.append((a, m, np.compress(lower, idx), lo, hi_l))
    return Partition(dest, boxes, cuts)


def _cut(comm, pts, c, g, lo, hi, fraction, tol, keep=None):
    """(below the cut, the cut, its axis) of one bisection of a group of ranks: the plane
    across the particles' longest extent (or across axis ``keep`` while its extent is at
    least KEEP_AXIS of that) below which lies ``fraction`` of the group's cost (a plane of
    particles at the cut split by global id)."""
    ext = np.empty(6)
    ext[:3], hi_pts = point_bounds(pts)
    ext[3:] = -hi_pts
    comm.Allreduce(MPI.IN_PLACE, ext, op=MPI.MIN)
    p_lo, p_hi = ext[:3], -ext[3:]
    if not np.all(np.isfinite(p_lo)):        # the group holds no particle: split the box
        p_lo, p_hi = lo, hi
    extent = p_hi - p_lo
    axis = int(np.argmax(extent))
    if keep is not None and extent[keep] >= KEEP_AXIS * extent[axis]:
        axis = int(keep)
    total = comm.allreduce(float(c.sum()), op=MPI.SUM)
    target = total * fraction
    coord = pts[:, axis]
    tol_cost = tol * total
    # the local cost below a coordinate from one sort: a binary search per bisection step
    # instead of a pass over the group's particles (a GPU rank holding most particles makes
    # the 50 or so steps of each cut otherwise, while the other ranks wait for it)
    if np.all(c == 1.0):
        # unit costs (a repartition's): the cost below is the count below, from a sort of
        # the coordinates alone (a third of an argsort's time, and no gather of the costs)
        sorted_coord, cost_below = np.sort(coord), None
    else:
        order = np.argsort(coord)
        sorted_coord = coord[order]
        cost_below = np.concatenate(([0.0], np.cumsum(c[order])))

    def below_coord(t):
        k = int(np.searchsorted(sorted_coord, t, side="left"))      # coord < t
        return comm.allreduce(float(k) if cost_below is None else float(cost_below[k]),
                              op=MPI.SUM)

    cut = _bisect(float(p_lo[axis]), float(np.nextafter(p_hi[axis], np.inf)),
                  below_coord, target, tol_cost)
    lower = coord < cut
    base = below_coord(cut)
    if total > 0.0 and abs(base - target) > tol_cost:
        # a plane of particles next to the cut holds the target: split it by global id
        if base < target:
            above = coord >= cut
            plane = comm.allreduce(float(coord[above].min()) if above.any() else np.inf,
                                   op=MPI.MIN)
        else:
            under = coord < cut
            plane = comm.allreduce(float(coord[under].max()) if under.any() else -np.inf,
                                   op=MPI.MAX)
        base = below_coord(plane)
        tie = coord == plane
        g_lo = comm.allreduce(int(g[tie].min()) if tie.any() else np.iinfo(np.int64).max,
                              op=MPI.MIN)
        g_hi = comm.allreduce(int(g[tie].max()) if tie.any() else np.iinfo(np.int64).min,
                              op=MPI.MAX)
        if g_lo <= g_hi:
            g_tie = g[tie]
            by_gid = np.argsort(g_tie)
            sorted_gid = g_tie[by_gid]
            tie_below = np.concatenate(([0.0], np.cumsum(c[tie][by_gid])))

            def below_gid(t):
                k = int(np.searchsorted(sorted_gid, t, side="left"))     # g < t
                return base + comm.allreduce(float(tie_below[k]), op=MPI.SUM)

            g_cut = _bisect(g_lo, g_hi + 1, below_gid, target, tol_cost, integer=True)
            lower = (coord < plane) | (tie & (g < g_cut))
            cut = plane
    cut = min(max(cut, float(lo[axis])), float(hi[axis]))
    return lower, cut, axis
