"""Parallel weighted recursive coordinate bisection (RCB) over any mpi4py communicator.

Ranks carry capacities c_r (summing to 1); particles carry costs (1 by default). A group of
ranks [a, b) is split at m = (a + b) // 2; the cut is placed across the longest extent of the
group's particles so that the cost below the cut is (c_a + ... + c_{m-1}) / (c_a + ... + c_{b-1})
of the group's cost, found by bisection of the cut coordinate with one ``Allreduce`` per
iteration until the cost below is within ``tol`` (1e-3) of that target (Berger and Bokhari,
IEEE Trans. Comput. 36 (1987) 570). With unit costs each rank counts its coordinates below a
trial cut among those still inside the bracket, split off at each step as quickselect does,
so that a cut reads a group's coordinates about twice, sorts nothing and gathers no row.
Where many particles share the cut coordinate (a lattice plane), the plane is split by global
id with a second bisection, so the target is met on lattices too; the box cut lies on that
plane. Every rank takes part in every cut, so the sequence of collectives is the same
everywhere; the particles stay where they are while the cuts are found. The same input
gives the same cuts; a small change of capacities moves each cut a little, so
repartitioning moves few particles. A repartition keeps each group's cut axis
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
    # unit costs (a repartition's): the cost below a cut is a count, and no cost is gathered
    unit = bool(np.all(cost == 1.0))
    dest = np.zeros(x.shape[0], dtype=np.int64)
    boxes = np.zeros((size, 2, 3))
    cuts = []
    lo0 = np.asarray(domain_lo, dtype=np.float64)
    hi0 = np.asarray(domain_hi, dtype=np.float64)
    # a group's particles by index (ascending; None: every particle), split with
    # np.compress; a cut reads the positions through the indices (no gather of the group's
    # rows: on a rank holding most particles the cuts wait for it)
    stack = [(0, size, None, lo0, hi0)]
    while stack:
        a, b, idx, lo, hi = stack.pop()
        if b - a == 1:
            dest[slice(None) if idx is None else idx] = a
            boxes[a, 0], boxes[a, 1] = lo, hi
            continue
        m = (a + b) // 2
        n_group = x.shape[0] if idx is None else idx.shape[0]
        if capacities[a:m].sum() == 0.0 or capacities[m:b].sum() == 0.0:
            # a half of zero capacity holds nothing: the cut at its face of the box (the
            # same on every rank: no collective)
            axis = int(np.argmax(hi - lo))
            left = bool(capacities[a:m].sum() > 0.0)      # all below the cut
            lower = np.full(n_group, left)
            cut = float(hi[axis] if left else lo[axis])
        else:
            lower, cut, axis = _cut(comm, x, idx, None if unit else cost, gid, lo, hi,
                                    capacities[a:m].sum() / capacities[a:b].sum(), tol,
                                    axes.get((a, b)))
        cuts.append((a, b, axis, cut))
        hi_l = hi.copy()
        hi_l[axis] = cut
        lo_r = lo.copy()
        lo_r[axis] = cut
        every = np.arange(x.shape[0]) if idx is None else idx
        stack.append((m, b, np.compress(~lower, every), lo_r, hi))
        stack.append((a, m, np.compress(lower, every), lo, hi_l))
    return Partition(dest, boxes, cuts)


def _count_bisect(comm, coord, lo, hi, target, tol_cost):
    """:func:`_bisect` of the count of ``coord`` below a threshold (a collective sum): the
    same thresholds, each count made over the coordinates still between the bracket's ends
    (those below its lower end counted once), split between two buffers as quickselect
    does, so that a cut passes over a group's coordinates about twice in all, not once a
    bisection step, and sorts nothing (the coordinates themselves are left as they are)."""
    from ..kernels.cells import split_below

    work, spare = coord, np.empty_like(coord)
    start, stop = 0, work.shape[0]       # work[start:stop]: the coordinates in [left, right)
    left, right = lo, hi
    best = (abs(comm.allreduce(float(stop), op=MPI.SUM) - target), right)
    for _ in range(MAX_ITERATIONS):
        cut = 0.5 * (left + right)
        if not (left < cut < right):
            break
        k = split_below(work, start, stop, cut, spare)       # spare[:k] < cut
        work, spare = spare, (np.empty_like(coord) if work is coord else work)
        below = comm.allreduce(float(k), op=MPI.SUM)
        best = min(best, (abs(below - target), cut))
        if abs(below - target) <= tol_cost:
            break
        if below < target:
            left, start = cut, k
        else:
            right, stop = cut, k
    return best[1]


def _cut(comm, x, idx, cost, gid, lo, hi, fraction, tol, keep=None):
    """(below the cut, the cut, its axis) of one bisection of a group of ranks, whose
    particles are rows ``idx`` of ``x`` (None: every row; ``cost`` None: unit costs): the
    plane across the particles' longest extent (or across axis ``keep`` while its extent is
    at least KEEP_AXIS of that) below which lies ``fraction`` of the group's cost (a plane of
    particles at the cut split by global id)."""
    from ..kernels.cells import column_at, row_bounds

    ext = np.empty(6)
    ext[:3], hi_pts = point_bounds(x) if idx is None else row_bounds(x, idx)
    ext[3:] = -hi_pts
    comm.Allreduce(MPI.IN_PLACE, ext, op=MPI.MIN)
    p_lo, p_hi = ext[:3], -ext[3:]
    if not np.all(np.isfinite(p_lo)):        # the group holds no particle: split the box
        p_lo, p_hi = lo, hi
    extent = p_hi - p_lo
    axis = int(np.argmax(extent))
    if keep is not None and extent[keep] >= KEEP_AXIS * extent[axis]:
        axis = int(keep)
    coord = (np.ascontiguousarray(x[:, axis]) if idx is None
             else column_at(x, idx, axis))
    c = None if cost is None else (cost if idx is None else np.take(cost, idx))
    total = comm.allreduce(float(coord.shape[0] if c is None else c.sum()), op=MPI.SUM)
    target = total * fraction
    tol_cost = tol * total
    top = float(np.nextafter(p_hi[axis], np.inf))
    if c is None:
        cut = _count_bisect(comm, coord, float(p_lo[axis]), top, target, tol_cost)

        def below_coord(t):
            return comm.allreduce(float(np.count_nonzero(coord < t)), op=MPI.SUM)
    else:
        # the local cost below a coordinate from one sort: a binary search per bisection
        # step instead of a pass over the group's particles
        order = np.argsort(coord)
        sorted_coord = coord[order]
        cost_below = np.concatenate(([0.0], np.cumsum(c[order])))

        def below_coord(t):
            k = int(np.searchsorted(sorted_coord, t, side="left"))      # coord < t
            return comm.allreduce(float(cost_below[k]), op=MPI.SUM)

        cut = _bisect(float(p_lo[axis]), top, below_coord, target, tol_cost)
    lower = coord < cut
    base = below_coord(cut)
    if total > 0.0 and abs(base - target) > tol_cost:
        # a plane of particles next to the cut holds the target: split it by global id
        if base < target:
            above = ~lower
            plane = comm.allreduce(float(coord[above].min()) if above.any() else np.inf,
                                   op=MPI.MIN)
        else:
            plane = comm.allreduce(float(coord[lower].max()) if lower.any() else -np.inf,
                                   op=MPI.MAX)
        base = below_coord(plane)
        tie = coord == plane
        g = gid if idx is None else np.take(gid, idx)
        g_lo = comm.allreduce(int(g[tie].min()) if tie.any() else np.iinfo(np.int64).max,
                              op=MPI.MIN)
        g_hi = comm.allreduce(int(g[tie].max()) if tie.any() else np.iinfo(np.int64).min,
                              op=MPI.MAX)
        if g_lo <= g_hi:
            g_tie = g[tie]
            by_gid = np.argsort(g_tie)
            sorted_gid = g_tie[by_gid]
            c_tie = np.ones(g_tie.shape[0]) if c is None else c[tie]
            tie_below = np.concatenate(([0.0], np.cumsum(c_tie[by_gid])))

            def below_gid(t):
                k = int(np.searchsorted(sorted_gid, t, side="left"))     # g < t
                return base + comm.allreduce(float(tie_below[k]), op=MPI.SUM)

            g_cut = _bisect(g_lo, g_hi + 1, below_gid, target, tol_cost, integer=True)
            lower = (coord < plane) | (tie & (g < g_cut))
            cut = plane
    cut = min(max(cut, float(lo[axis])), float(hi[axis]))
    return lower, cut, axis
