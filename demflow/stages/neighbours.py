"""Kernels 1 and 2: the rebuild decision, contact search and contact-history remap.

The neighbour list holds every pair closer than r_i + r_j + skin; it stays valid while no
particle has moved more than skin/2 since the build (Verlet 1967), because then no pair can
have approached by more than the skin. At each rebuild the owned particles are re-ordered by
cell for memory locality; the order never changes a result (sums run in partner-id order).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ..kernels import cells, dispatch
from ..pipeline import OnRebuild, Stage
from ..state import NeighbourList, PairBuffer


def list_walls(state, ctx, skin: float) -> None:
    """At a list build: each row's candidate triangles (within R + skin), then the rows that
    can reach any wall before the next build; the walls' poses become the build's."""
    from ..kernels.cpu import near_walls

    p = state.particles
    n = p.n_owned
    nl = state.neighbours
    walls = ctx.walls
    if walls.moving:
        walls.pose(state.time)
    if walls.mesh is not None:
        nl.tri_off, nl.tri_list = walls.mesh.candidates(n, p.x, p.radius, skin, ctx.r_max + skin)
    nl.wall_rows = near_walls(n, p.x, p.radius, skin, walls.geo, p.wall_touch, nl.tri_off,
                              p.mesh_tag)
    walls.mark_built()


class RebuildCheck(Stage):
    key = "rebuild_check"
    reads = ("moved",)
    writes = ("rebuild",)
    doc = "rebuild when max |x - x_ref| > skin/2 (measured by integrate_first)"

    def run(self, state, ctx):
        half = 0.5 * state.neighbours.skin
        moved = float(state.moved_sq)
        if state.rebuild_due:      # particles inserted or removed: the rows changed
            moved = np.inf
            state.rebuild_due = False
        if not math.isfinite(moved):
            moved = math.inf       # NaN would compare false everywhere, also in MPI_MAX
        if ctx.walls.moving:       # a wall that moved skin/2 also ends the list's validity
            walls = ctx.walls
            walls.pose(state.time)
            moved = max(moved, walls.moved() ** 2)
        if ctx.reduces:      # a collective decision: every rank rebuilds together
            from mpi4py import MPI

            # the same reduction agrees on a stop (a signal to any rank stops every rank;
            # Pipeline.step leaves it pending here)
            agreed = np.array([moved, 1.0 if ctx.stop_pending else 0.0])
            ctx.comm.Allreduce(MPI.IN_PLACE, agreed, op=MPI.MAX)
            moved = float(agreed[0])
            ctx.stop_requested = bool(agreed[1])
        state.rebuild = moved > half * half
        if state.rebuild:
            self._check_inside(state, ctx)

    def _check_inside(self, state, ctx):
        """A rebuild sorts particles into a grid over their bounding box and may migrate
        them: a position that is not finite, or far outside the domain after an unstable
        step, would make a degenerate grid there, not a guard's report. So the guards' scan
        runs now when any rank holds a particle outside the domain (collective; one
        reduction)."""
        from .guards import StateScan, raise_agreed

        bad = not self._positions_inside(state, ctx)
        if ctx.reduces:
            from mpi4py import MPI

            bad = ctx.comm.allreduce(bad, op=MPI.LOR)
        if bad:
            self._host_state(state)
            raise_agreed(ctx, StateScan(ctx).failure(state, ctx))

    @staticmethod
    def _positions_inside(state, ctx) -> bool:
        """Every owned position finite and inside the domain (NaN compares false)."""
        from .flows import domain_bounds

        p = state.particles
        x = p.x[:p.n_owned]
        # periodic axes wrap and open faces remove at this rebuild: only finite is asked
        lo, hi = domain_bounds(ctx.scene)
        return bool(((x >= lo.astype(x.dtype)) & (x <= hi.astype(x.dtype))).all())

    @staticmethod
    def _host_state(state) -> None:
        """Make the host arrays current for the scan (a device rank downloads)."""


class ContactSearch(Stage):
    # steps between spatial sorts of the owned rows (at the next build): LAMMPS' and
    # LIGGGHTS' default (atom_modify sort 1000). A sort moves every particle's data (about
    # 1 kB a row with walls and meshes); sorting at every build of a fast flow cost more than
    # the locality gave (tools/bench_hopper.py's scene, 15,000 steps, 885 builds: the search
    # 4.3 -> 2.6 s, the contact pass the same)
    SORT_EVERY = 1000

    key = "contact_search"
    reads = ("x", "radius", "gid")
    writes = ("neighbours", "x_ref", "order")
    trigger = OnRebuild()
    doc = "uniform cell grid (edge >= 2 r_max + skin) over the particles' bounding box -> CSR list sorted by partner id"

    def setup(self, state, ctx):
        p = state.particles
        self.skin = ctx.skin
        self.cell_size = 2.0 * ctx.r_max + self.skin
        state.pairs = PairBuffer.sized(0, p.real)
        self.one_pass_builds = 0      # builds filled without a count (see _fill_once)
        # this stage's last list (rows, offsets): the room of the next one-pass fill; not the
        # state's list, which after a migration or a resume holds only the stored springs
        self.last_built = None
        self.sorted_at = None         # the step of the last spatial sort of the rows

    def run(self, state, ctx):
        p = state.particles
        n = p.n_owned
        old = state.neighbours
        if old is not None:
            # the remap reads only the old rows' partner ids and springs (and their slots):
            # the rest of the old list is freed before the new one is allocated, which lowers
            # the peak memory of a rebuild
            none = np.zeros(0, dtype=np.int64)
            old = NeighbourList(old.offsets, none, old.nbr_gid if ctx.history else none, none,
                                np.zeros(0, dtype=np.int8), old.spring, old.n_rows, old.skin,
                                slot=old.slot if old.pair_springs else None,
                                pair_springs=old.pair_springs)
            state.neighbours = None
            # the pair buffer holds nothing from one step to the next: freed while the new
            # list and the old springs are both held (the peak of a run's memory), it is
            # allocated again for the new pairs (page faults of ~15 ms per build at 256k
            # particles, against ~200 B per particle less at the peak)
            state.pairs = PairBuffer.sized(0, p.real)
        lo, inv_h, dims = cells.grid_for(p.x, p.n_total, self.cell_size)
        n_cells = int(np.prod(dims))
        cell = cells.cell_index(n, p.x, lo, inv_h, dims)
        perm = np.arange(n, dtype=np.int64)
        if self._sort_due(state):
            # spatial order of the owned rows, for locality
            _, order = cells.bin_by_cell(cell, n_cells)
            if not cells.nearly_in_order(order):
                perm = order
                # (nearly in order: moving every particle's data would cost more than the
                # few out-of-place rows lose in locality)
                p.permute(perm)
                for hook in state.permute_hooks:
                    hook(perm)
                cell = cell[perm]
            self.sorted_at = state.step
        if p.n_ghost:
            gcell = cells.cell_index(p.n_ghost, p.x[n:], lo, inv_h, dims)
            cell = np.concatenate([cell, gcell])
        start, order = cells.bin_by_cell(cell, n_cells)
        # row indices in 32 bits where they fit: less memory and traffic per entry; global
        # ids keep 64
        index = np.int32 if p.n_total < 2 ** 31 else np.int64
        grid = (p.x, p.radius, p.mass, self.skin, cell, start, order, dims)
        filled = self._fill_once(n, p.gid, grid, index)
        if filled is None:
            # no earlier list to size the rows from, or a range outgrew its estimate: count
            # the rows, then fill them
            counts = cells.count_neighbours(n, *grid)
            offsets = np.zeros(n + 1, dtype=np.int64)
            np.cumsum(counts, out=offsets[1:])
            m = int(offsets[-1])
            nbr = np.empty(m, dtype=index)
            nbr_gid = np.empty(m, dtype=np.int64)
            cells.fill_neighbours(n, *grid, p.gid, offsets, nbr, nbr_gid)
            split = n_comp = None
        else:
            offsets, nbr, nbr_gid, split, n_comp = filled
            m = int(offsets[-1])
            self.one_pass_builds += 1
        # no CPU kernel reads an entry's mirror (the GPU's list keeps them)
        mirror = np.zeros(0, dtype=index)
        if ctx.scene.neighbour.kernel == "two_pass":
            # the pair pass clears the spring and buffer row of an entry out of contact only
            # where it was touching: on a new list (remapped springs, a new buffer) every
            # entry counts as touching until the first pass
            touching = np.ones(m, dtype=np.int8)
            # one buffer row and one spring per pair, not per entry: half the entries compute
            # no pair
            slot = np.empty(m, dtype=np.int32)
            if n_comp is None:
                split = cells.row_splits(n, p.gid, offsets, nbr_gid)
                n_comp = cells.pair_counts(n, offsets, split, nbr)
            n_pairs = cells.slots_from_counts(n, p.gid, offsets, nbr, nbr_gid, n_comp, slot)
            spring = np.zeros((n_pairs if ctx.history else 0, 3), dtype=p.real)
            # a row computes its lower-id partners' pairs and those of its higher-id ghosts:
            # where it has none of the latter, the pair pass stops at the split
            compute_end = np.where(n_comp == split - offsets[:-1], split, offsets[1:])
            buffer_base = np.empty(n + 1, dtype=np.int64)
            buffer_slot = np.empty(m, dtype=np.int32)
            n_buffer = cells.buffer_slots(n, p.gid, offsets, split, nbr, nbr_gid, buffer_base,
                                          buffer_slot)
            nl = NeighbourList(offsets, nbr, nbr_gid, mirror, touching, spring, n, self.skin,
                               slot=slot, n_pairs=n_pairs, split=split, pair_springs=True,
                               compute_end=compute_end, buffer_base=buffer_base,
                               buffer_slot=buffer_slot)
            state.pairs = PairBuffer.sized(n_buffer, p.real)
        else:
            touching = np.zeros(m, dtype=np.int8)
            spring = np.zeros((m if ctx.history else 0, 3), dtype=p.real)
            nl = NeighbourList(offsets, nbr, nbr_gid, mirror, touching, spring, n, self.skin)
        state.neighbours = nl
        state.previous_neighbours = old
        state.previous_order = perm
        if ctx.walls.any:
            list_walls(state, ctx, self.skin)
        p.x_ref[:n] = p.x[:n]
        state.n_builds += 1
        self.last_built = (n, offsets)

    # room for this much more than the previous list held over the same rows: between two
    # builds no particle moves more than skin/2, so a row's partners change little
    ROOM = 1.1
    ROOM_MIN = 64

    def warm(self, state, ctx):
        """The one-pass fill runs from the second build on: compiled here, on no rows, so that
        no compilation lands in the timed loop."""
        p = state.particles
        index = np.int32 if p.n_total < 2 ** 31 else np.int64
        none = np.zeros(0, dtype=np.int64)
        grid = (p.x, p.radius, p.mass, self.skin, none, none, none, np.ones(3, dtype=np.int64))
        one = np.zeros(1, dtype=np.int64)
        cells.fill_chunks.warm(p.n_owned, 1, *grid, p.gid, one, one, np.zeros(0, dtype=index),
                               none, none, none, none)
        cells.compact_chunks(0, one, one, np.zeros(0, dtype=index), none, none, none, one)

    def _sort_due(self, state) -> bool:
        return self.sorted_at is None or state.step - self.sorted_at >= self.SORT_EVERY

    def _fill_once(self, n, gid, grid, index):
        """The list in one pass over the rows (:func:`cells.fill_chunks`), sized from the
        previous list this stage built; returns (offsets, nbr, nbr_gid, split, n_comp), or
        None where there is none or a range of rows outgrew its room."""
        if self.last_built is None or n == 0 or self.last_built[0] == 0:
            return None
        last_n, last_offsets = self.last_built
        n_chunks = numba.get_num_threads() if n >= dispatch.PARALLEL_MIN else 1
        bounds = np.arange(n_chunks + 1, dtype=np.int64) * n // n_chunks
        if last_n == n:
            # the rows keep their places but for the cell re-ordering of particles that moved
            expected = np.diff(last_offsets[bounds])
        else:       # a migration changed the rows: the mean entries per row
            expected = np.diff(bounds) * (last_offsets[last_n] / last_n)
        room = (np.asarray(expected, dtype=np.float64) * self.ROOM).astype(np.int64) \
            + self.ROOM_MIN
        cap_end = np.cumsum(room)
        base = cap_end - room
        size = int(cap_end[-1])
        nbr = np.empty(size, dtype=index)
        nbr_gid = np.empty(size, dtype=np.int64)
        row_end = np.empty(n, dtype=np.int64)
        split = np.empty(n, dtype=np.int64)
        n_comp = np.empty(n, dtype=np.int64)
        used = cells.fill_chunks(n, n_chunks, *grid, gid, base, cap_end, nbr, nbr_gid, row_end,
                                 split, n_comp)
        if (used < 0).any():
            return None
        offsets = np.empty(n + 1, dtype=np.int64)
        m = cells.compact_chunks(n, base, used, nbr, nbr_gid, row_end, split, offsets)
        return offsets, nbr[:m], nbr_gid[:m], split, n_comp


class HistoryRemap(Stage):
    key = "history_remap"
    reads = ("neighbours", "order", "spring")
    writes = ("spring",)
    trigger = OnRebuild()
    doc = "tangential springs of the old list -> new list, merged by partner global id"

    @classmethod
    def needed(cls, scene, ctx):
        if scene.contact.friction == 0.0:
            return False, "no friction: no tangential history"
        if scene.contact.tangential != "history":
            return False, "tangential: no_history"
        return True, "friction with tangential history"

    def warm(self, state, ctx):
        # priming builds the first list with no old one to remap from
        new = state.neighbours
        if new is None:
            return
        none = np.zeros(0, dtype=np.int64)
        if not new.pair_springs:
            cells.remap_history.warm(new.n_rows, none, new.offsets, new.nbr_gid, new.spring,
                                     new.offsets, new.nbr_gid, new.spring)
            return
        for old_slot in (new.slot, none):     # an old list of pair springs, or per entry
            cells.remap_pair_springs.warm(new.n_rows, none, new.offsets, new.nbr_gid,
                                          old_slot, new.spring, state.particles.gid,
                                          new.offsets, new.nbr, new.nbr_gid, new.slot,
                                          new.spring)

    def run(self, state, ctx):
        old = state.previous_neighbours
        new = state.neighbours
        perm = state.previous_order
        if new.pair_springs:
            old_slot = old.slot if old.pair_springs else np.arange(old.spring.shape[0])
            cells.remap_pair_springs(new.n_rows, perm, old.offsets, old.nbr_gid, old_slot,
                                     old.spring, state.particles.gid, new.offsets, new.nbr,
                                     new.nbr_gid, new.slot, new.spring)
        else:
            cells.remap_history(new.n_rows, perm, old.offsets, old.nbr_gid,
                                old.entry_springs(), new.offsets, new.nbr_gid, new.spring)
        state.previous_neighbours = None
