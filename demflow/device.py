"""A rank's particle data on a CUDA device, and when it crosses to the host.

The device copy is the authoritative one while device stages run. The pipeline asks
:meth:`DeviceMirror.before` ahead of every stage it runs and :meth:`DeviceMirror.after`
behind it:

* a device stage finds the device current: anything a host stage changed is uploaded first;
* a host stage that reads particle data (snapshots, checkpoints) finds the host current: the
  device is downloaded first, only then. Migration and the ghost rebuild work on the rows
  where they live (:class:`DeviceRows`).

So a one-GPU run crosses to the host only for output; the per-step ghost refresh of a GPU rank
packs its rows on the device and moves just those (see ``stages.parallel.GhostExchange``).
"""

from __future__ import annotations

import numpy as np

from .state import NeighbourList, bit_view, packed_fields, rows_2d

# the state fields whose data live on the device while device stages run
DEVICE_FIELDS = frozenset({"gid", "x", "v", "omega", "force", "torque", "radius", "mass",
                           "inv_mass", "inv_inertia", "material", "x_ref", "spring",
                           "wall_spring", "mesh_hist", "mesh_tag", "neighbours", "particles",
                           "ghosts"})
PARTICLE_ARRAYS = ("gid", "x", "v", "omega", "force", "torque", "radius", "mass", "inv_mass",
                   "inv_inertia", "material", "x_ref", "wall_touch", "wall_spring", "mesh_hist",
                   "mesh_tag")
LIST_ARRAYS = ("offsets", "nbr", "nbr_gid", "mirror", "touching", "spring")


class DeviceNeighbours:
    """The CSR neighbour list and contact history on the device."""

    def __init__(self, n_rows, m, arrays):
        self.n_rows, self.n_entries = n_rows, m
        for k in LIST_ARRAYS:
            setattr(self, k, arrays[k])
        # (count, entry, row) of the pairs that the two-pass kernel computes, made from the
        # list on its first use (kernels/cuda.py's computed_entries)
        self.computed = None


class DeviceMirror:
    def __init__(self, state, ctx):
        from numba import cuda

        self.cuda = cuda
        t = ctx.tables
        real = state.particles.real
        put = cuda.to_device
        self.e_star, self.g_star = put(t.e_star), put(t.g_star)
        self.e_wall, self.g_wall = put(t.e_wall), put(t.g_wall)
        self.walls = ctx.walls
        self.upload_walls(moved_only=False)
        self.no_loads = put(np.zeros((0, 0, 6)))
        self.tri_off = put(np.zeros(0, dtype=np.int64))     # candidates: set at list builds
        self.tri_list = put(np.zeros(0, dtype=np.int64))
        self.gravity = put(np.asarray(ctx.gravity, dtype=np.float64))
        self.status = put(np.zeros(2, dtype=np.int64))
        # reductions read back by the host, with host buffers made once (no per-step allocation)
        # max |x - x_ref|^2 of integrate_first, per block of rows, and the host's copy (page-
        # locked, as the buffers below: a copy into pageable memory is staged, twice as slow)
        self._block_moved = put(np.zeros(1))
        self._host_block_moved = cuda.pinned_array(1)
        self._moved_blocks = 0
        self.quantum = put(np.asarray(ctx.quantum, dtype=np.float64))   # periodic quantum (m)
        box = ctx.periodic
        self.period_lo = put(box.lo if box is not None else np.zeros(3))      # m
        self.period_length = put(box.length if box is not None else np.zeros(3))
        self.guard_out = put(np.zeros(2))           # max guard code, max overlap ratio
        self.zeros = np.zeros(2)
        self.host_guard = cuda.pinned_array(2)
        self.host_status = cuda.pinned_array(2, dtype=np.int64)
        # the contact kernel's status, copied back behind the step's later kernels and read
        # when they are done (read_status_later, check_status): (step, rank) while unread
        self._stream = cuda.default_stream()
        self._status_copied = cuda.event()
        self.status_due = None
        self.real = real
        self.arrays: dict = {}
        self.neighbours: DeviceNeighbours | None = None
        self.pair_f = self.pair_t = None
        self.host_dirty = True      # the host holds changes the device lacks
        self.device_dirty = False   # the device holds changes the host lacks
        self.uploads = self.downloads = 0
        from numba import config

        from .stage_clock import StageClock

        self.clock = StageClock(cuda, simulated=bool(config.ENABLE_CUDASIM))
        self.upload(state)

    def upload_walls(self, moved_only: bool = True) -> None:
        """Host -> device: the walls' pose (the analytic rows, the meshes' vertices, normals
        and rates); with ``moved_only`` False also the meshes' topology. A few kB per step
        for moving walls, nothing otherwise."""
        from .stages.walls import EMPTY_MESH

        put = self.cuda.to_device
        walls = self.walls
        self.geo = put(np.ascontiguousarray(walls.geo))
        m = walls.mesh
        if m is None:
            if not moved_only:
                (self.tri_f, self.tri_i, self.verts, self.vert_off, self.vert_adj,
                 self.mesh_motion) = (put(a) for a in EMPTY_MESH[:6])
            return
        self.tri_f, self.verts, self.mesh_motion = put(m.tri_f), put(m.verts), put(m.mesh_motion)
        if not moved_only:
            self.tri_i, self.vert_off, self.vert_adj = put(m.tri_i), put(m.vert_off), put(m.vert_adj)

    def set_candidates(self, tri_off: np.ndarray, tri_list: np.ndarray) -> None:
        """Host -> device: each owned row's candidate triangles (a list build's)."""
        self.tri_off = self.cuda.to_device(tri_off)
        self.tri_list = self.cuda.to_device(tri_list if tri_list.size else np.zeros(1, np.int64))

    # -- transfers ----------------------------------------------------------------------------
    def upload(self, state) -> None:
        """Host -> device: every particle array and the neighbour list."""
        p = state.particles
        for k in PARTICLE_ARRAYS:
            a = np.ascontiguousarray(getattr(p, k))
            d = self.arrays.get(k)
            if d is None or d.shape != a.shape or d.dtype != a.dtype:
                self.arrays[k] = self.cuda.to_device(a)
            elif a.size:
                d.copy_to_device(a)
        if state.neighbours is not None:
            self.set_neighbours(state.neighbours)
        self.n_owned, self.n_ghost = p.n_owned, p.n_ghost
        self.host_dirty = False
        self.uploads += 1

    def set_neighbours(self, nl: NeighbourList) -> None:
        """Host -> device: the neighbour list and its history only."""
        m = int(nl.offsets[nl.n_rows]) if nl.offsets.shape[0] else 0
        arrays = {k: self.cuda.to_device(np.ascontiguousarray(getattr(nl, k)))
                  for k in LIST_ARRAYS}
        self.neighbours = DeviceNeighbours(nl.n_rows, m, arrays)

    def owned_column(self, name: str) -> np.ndarray:
        """Host copy of the owned rows of one particle array."""
        a = self.arrays[name]
        n = self.n_owned
        if n == 0 or a.size == 0:
            return np.zeros((n,) + a.shape[1:], dtype=a.dtype)
        return a[:n].copy_to_host()

    def stored_springs(self):
        """(owner row, partner id, spring) of every stored (non-zero) spring of the list, on
        the host: the contact history that migrates, compacted on the device first so that
        only it crosses."""
        from .kernels import cuda as k

        none = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3), self.real))
        nl = self.neighbours
        n = nl.n_rows if nl is not None else 0
        if n == 0 or nl.n_entries == 0 or nl.spring.shape[0] == 0:
            return none
        counts = self.cuda.device_array(n, dtype=np.int64)
        k.count_stored[k.blocks(n), k.THREADS](n, nl.offsets, nl.spring, counts)
        pos = k.exclusive_scan(counts, n)
        total = int(pos[n:n + 1].copy_to_host()[0])
        if total == 0:
            return none
        owner = self.cuda.device_array(total, dtype=np.int64)
        partner = self.cuda.device_array(total, dtype=np.int64)
        spring = self.cuda.device_array((total, 3), dtype=self.real)
        k.gather_stored[k.blocks(n), k.THREADS](n, nl.offsets, nl.nbr_gid, nl.spring, pos,
                                                owner, partner, spring)
        return owner.copy_to_host(), partner.copy_to_host(), spring.copy_to_host()

    def download(self, state) -> None:
        """Device -> host: every particle array and the neighbour list."""
        p = state.particles
        for k in PARTICLE_ARRAYS:
            d = self.arrays[k]
            if getattr(p, k).shape != d.shape:
                setattr(p, k, np.empty(d.shape, dtype=d.dtype))
            if d.size:
                d.copy_to_host(getattr(p, k))
        dn = self.neighbours
        if dn is not None:
            host = {k: getattr(dn, k).copy_to_host() for k in LIST_ARRAYS}
            state.neighbours = NeighbourList(host["offsets"], host["nbr"], host["nbr_gid"],
                                             host["mirror"], host["touching"], host["spring"],
                                             dn.n_rows, state.neighbours.skin)
        self.device_dirty = False
        self.downloads += 1

    # -- the pipeline's hooks -----------------------------------------------------------------
    def before(self, stage, state) -> None:
        if self.status_due is not None and stage.key not in self.STATUS_OVERLAPPED:
            self.check_status()
        if getattr(stage, "on_device", False):
            if self.host_dirty:
                self.upload(state)
        elif not getattr(stage, "device_aware", False) and self.device_dirty and \
                DEVICE_FIELDS.intersection(stage.reads):
            self.download(state)

    def after(self, stage, state) -> None:
        if getattr(stage, "on_device", False):
            if stage.writes:
                self.device_dirty = True
        elif not getattr(stage, "device_aware", False) and DEVICE_FIELDS.intersection(stage.writes):
            self.host_dirty = True

    def synchronize(self) -> None:
        self.cuda.synchronize()

    # the stages that may run between the contact forces and the reading of their status:
    # the rest of the step's force evaluation and integration, all on the device
    STATUS_OVERLAPPED = frozenset({"walls", "gravity", "integrate_final"})

    def read_status_later(self, step: int, rank: int) -> None:
        """Queue the copy of the contact kernel's status word behind its kernels (into
        page-locked memory, so the copy does not block), to be read by :meth:`check_status`.
        The walls', gravity's and second Verlet half's launches then overlap the contact
        kernel instead of waiting for it: a blocking copy empties the device's queue, which
        costs each later launch's host time in a step bound by its launches."""
        self.status.copy_to_host(self.host_status, stream=self._stream)
        self._status_copied.record(self._stream)
        self.status_due = (step, rank)

    def check_status(self) -> None:
        """Raise the contact kernel's error (stages.forces.check_contact_status) of a status
        queued by :meth:`read_status_later`, once its copy has landed; nothing if none is
        due. Called before any stage outside STATUS_OVERLAPPED and at the end of each step,
        so no output, guard or collective sees the step of a failed contact evaluation."""
        if self.status_due is None:
            return
        from .stages.forces import check_contact_status

        step, rank = self.status_due
        self.status_due = None
        self._status_copied.synchronize()
        check_contact_status(self.host_status, step, rank)

    def block_moved(self, n: int):
        """The first Verlet half's per-block maxima for n rows (grown, never shrunk); the
        blocks it fills are kept, for :meth:`largest_move` (an insertion or an outlet between
        the two changes the owned rows)."""
        from .kernels.cuda import blocks

        self._moved_blocks = blocks(n) if n else 0
        if self._block_moved.shape[0] < self._moved_blocks:
            size = int(self._moved_blocks * 1.25) + 1
            self._block_moved = self.cuda.device_array(size)
            self._host_block_moved = self.cuda.pinned_array(size)
        return self._block_moved

    def largest_move(self) -> float:
        """max |x - x_ref|^2 (m^2) over the rows the first Verlet half moved, from its block
        maxima (a NaN wins: np.max propagates it); 0 without rows."""
        b = self._moved_blocks
        if b == 0:
            return 0.0
        host = self._host_block_moved[:b]
        self._block_moved[:b].copy_to_host(host)
        return float(host.max())

    def pairs(self, m: int):
        """Device pair buffer of the two-pass kernel (each entry's force and torque on its
        row's particle), grown (never shrunk) to m entries."""
        if self.pair_f is None or self.pair_f.shape[0] < m:
            size = int(m * 1.25) + 16
            self.pair_f, self.pair_t = (
                self.cuda.device_array((size, 3), dtype=self.real) for _ in range(2))
        return self.pair_f, self.pair_t

    def memory_bytes(self) -> int:
        """Device bytes held by this rank's particle arrays, list and pair buffer."""
        total = sum(a.nbytes for a in self.arrays.values())
        if self.neighbours is not None:
            total += sum(getattr(self.neighbours, k).nbytes for k in LIST_ARRAYS)
            if self.neighbours.computed is not None:
                total += sum(a.nbytes for a in self.neighbours.computed[1:])
        if self.pair_f is not None:
            total += 2 * self.pair_f.nbytes
        return total


class DeviceRows:
    """A GPU rank's particle rows worked on where they live: the row operations of
    :class:`demflow.state.Particles` that migration and the ghost rebuild use (``owned``,
    ``pack``, ``unpack_into``, ``resize``, ``compact``, ``row_width``) on the device copy.

    Only the rows that travel cross to the host -- the leaving particles, the ghosts sent and
    received -- and the owned positions and ids that the cuts and the checksum need (the
    ghosts are chosen on the device: their indices cross, not the positions); the
    host arrays stay stale (the device is marked the current copy) until something reads
    them. Packed rows are byte for byte those of ``Particles.pack``, so a GPU rank and a CPU
    rank exchange the same buffers.
    """

    def __init__(self, mirror: DeviceMirror, particles):
        self.d, self.p = mirror, particles
        self.real = particles.real

    @property
    def n_owned(self) -> int:
        return self.d.n_owned

    def row_width(self, names) -> int:
        return self.p.row_width(names)

    def owned(self, name: str) -> np.ndarray:
        """Host copy of the owned rows of one field."""
        return self.d.owned_column(name)

    def owned_bounds(self) -> np.ndarray:
        """(2, 3): the smallest and largest owned position on each axis (m; +inf and -inf
        for no row), reduced on the device: only six numbers cross (``point_bounds``)."""
        from .kernels import cuda as k

        n = self.d.n_owned
        box = self.d.cuda.to_device(np.array([np.inf] * 3 + [-np.inf] * 3))
        if n:
            k.bounds[k.blocks(n), k.THREADS](n, self.d.arrays["x"], box)
        return box.copy_to_host().reshape(2, 3)

    def select_ghosts(self, bounds: np.ndarray, rank: int, halo: float, shifts=None):
        """:func:`demflow.parallel.ghosts.select_ghosts` on the device copy, so that only the
        chosen rows' indices cross, where the host selection needs every owned position (17
        MB for 718,000 rows in float64) and a pass over them per box (22-33 ms for 7
        boxes). The (shift, box) pairs together: one kernel flags each row for each pair
        (a matrix of pairs by rows), one prefix sum over the matrix, one compaction, and
        two copies back (each pair's first place and the chosen rows), where a pass per
        pair made those launches and waited for its count each time; pairs are taken in
        chunks of at most SELECTION_ENTRIES flags."""
        from .kernels import cuda as k
        from .parallel.ghosts import joined_selection

        cuda = self.d.cuda
        n = self.d.n_owned
        bounds = np.ascontiguousarray(bounds, dtype=np.float64)
        shifts = np.zeros((1, 3)) if shifts is None else np.asarray(shifts, dtype=np.float64)
        picked = [[] for _ in range(bounds.shape[0])]
        # the pairs in the host's order: shift by shift, box by box; the zero shift skips
        # this rank's box (its own particles), an image may not; a rank with no particle
        # has no finite box
        pairs = [(t, q) for t in range(len(shifts)) for q in range(bounds.shape[0])
                 if not (t == 0 and q == rank) and np.all(np.isfinite(bounds[q]))]
        if n == 0 or not pairs:
            return joined_selection(picked)
        x = self.d.arrays["x"]
        # the pairs in chunks of at most SELECTION_ENTRIES flags (three int64 arrays of that
        # many: flags, their prefix sum, the compaction), so that a rank holding millions of
        # particles with a periodic scene's many images stays within bounded memory
        per_chunk = max(1, SELECTION_ENTRIES // n)
        for c0 in range(0, len(pairs), per_chunk):
            chunk = pairs[c0:c0 + per_chunk]
            n_pairs = len(chunk)
            boxes = cuda.to_device(np.ascontiguousarray(
                [bounds[q].ravel() for _, q in chunk], dtype=np.float64))
            pair_shift = cuda.to_device(np.ascontiguousarray([shifts[t] for t, _ in chunk],
                                                             dtype=np.float64))
            m = n_pairs * n
            flags = cuda.device_array(m, dtype=np.int64)
            offsets = cuda.device_array(m + 1, dtype=np.int64)
            chosen = cuda.device_array(m, dtype=np.int64)
            k.halo_flags_pairs[k.blocks(n), k.THREADS](n, x, boxes, pair_shift, float(halo),
                                                       flags)
            k.exclusive_scan(flags, m, offsets)
            # launched even where none is flagged: the priming rebuild compiles it
            k.compact_flagged_pairs[k.blocks(m), k.THREADS](m, n, flags, offsets, chosen)
            firsts = cuda.device_array(n_pairs + 1, dtype=np.int64)
            k.every_nth[k.blocks(n_pairs + 1), k.THREADS](n_pairs + 1, n, offsets, firsts)
            first = firsts.copy_to_host()
            total = int(first[-1])
            rows = chosen[:total].copy_to_host() if total else np.zeros(0, dtype=np.int64)
            for p, (t, q) in enumerate(chunk):
                a, b = int(first[p]), int(first[p + 1])
                if b > a:
                    picked[q].append((rows[a:b], np.broadcast_to(shifts[t], (b - a, 3))))
        return joined_selection(picked)

    def _gather(self, a, rows_dev, k_rows: int):
        """Device array of rows ``rows_dev`` of ``a``, in that order."""
        out = self.d.cuda.device_array((k_rows,) + a.shape[1:], dtype=a.dtype)
        return gather_rows(a, rows_dev, k_rows, out)

    def pack(self, rows: np.ndarray, names) -> np.ndarray:
        """Rows ``rows`` of the fields ``names`` packed as ``Particles.pack`` packs them, on
        the device: one kernel per field into one float64 buffer, then one copy to the host
        (where each field crossed on its own, a copy waited for per field)."""
        from .kernels import cuda as k

        rows = np.ascontiguousarray(rows, dtype=np.int64)
        n_rows = len(rows)
        width = self.row_width(names)
        if n_rows == 0:
            return np.zeros((0, width))
        cuda = self.d.cuda
        rows_dev = cuda.to_device(rows)
        out = cuda.device_array((n_rows, width), dtype=np.float64)
        out_int = out.view(np.int64)
        for _, a, col in packed_fields(self.d.arrays, names):
            k.pack_column[k.blocks(n_rows), k.THREADS](
                n_rows, rows_dev, a, col, out_int if a.dtype.kind in "iu" else out)
        return out.copy_to_host()

    def unpack_into(self, buf: np.ndarray, start: int, names) -> None:
        """Packed rows into rows ``start``... of the fields ``names``, as
        ``Particles.unpack_into``: the buffer crosses in one copy and a kernel per field puts
        its columns in place, where the host split it into columns first (a strided copy
        per field: a migration's arrivals on a GPU rank that takes a third of a
        million-particle bed are hundreds of MB)."""
        from .kernels import cuda as k

        self._unpack(buf, names, k.unpack_column, start)

    def rows_with_bits(self, rows: np.ndarray, names) -> np.ndarray:
        """``Particles.rows_with_bits`` on the device: a kernel per field flags the rows,
        and only the flags cross."""
        from .kernels import cuda as k

        rows = np.ascontiguousarray(rows, dtype=np.int64)
        n_rows = len(rows)
        if n_rows == 0:
            return np.zeros(0, dtype=bool)
        cuda = self.d.cuda
        rows_dev = cuda.to_device(rows)
        flags = cuda.to_device(np.zeros(n_rows, dtype=np.int8))
        for _, a, _ in packed_fields(self.d.arrays, names):
            k.flag_set_rows[k.blocks(n_rows), k.THREADS](n_rows, rows_dev, bit_view(a), flags)
        return flags.copy_to_host().astype(bool)

    def unpack_at(self, buf: np.ndarray, rows: np.ndarray, names) -> None:
        """``Particles.unpack_at`` on the device: the rows and their indices cross in a copy
        each, a kernel per field scatters its columns."""
        from .kernels import cuda as k

        if buf.shape[0]:
            rows_dev = self.d.cuda.to_device(np.ascontiguousarray(rows, dtype=np.int64))
            self._unpack(buf, names, k.unpack_column_at, rows_dev)

    def _unpack(self, buf: np.ndarray, names, kernel, where) -> None:
        """The buffer up in one copy, then ``kernel(n, src, col, where, field)`` per field
        (``where``: the first row, or the rows on the device)."""
        from .kernels import cuda as k

        n_rows = buf.shape[0]
        if n_rows == 0:
            return
        src = self.d.cuda.to_device(np.ascontiguousarray(buf, dtype=np.float64))
        src_int = src.view(np.int64)
        for _, a, col in packed_fields(self.d.arrays, names):
            kernel[k.blocks(n_rows), k.THREADS](
                n_rows, src_int if a.dtype.kind in "iu" else src, col, where, a)
        self.d.device_dirty = True

    def resize(self, n_owned: int, n_ghost: int) -> None:
        """New arrays for n_owned + n_ghost rows keeping the first owned rows (as many as
        fit); the others are zero."""
        keep = min(self.d.n_owned, n_owned)
        if keep == n_owned and self._in_place(keep, n_owned, n_ghost):
            return
        self._reallocate(None, keep, n_owned, n_ghost)

    def compact(self, keep: np.ndarray, n_owned: int) -> None:
        """New arrays for ``n_owned`` owned rows (no ghosts) whose first ``len(keep)`` are
        the old rows ``keep``, in that order; the others are zero."""
        from .state import is_prefix

        prefix = is_prefix(keep, self.d.n_owned)
        if prefix and self._in_place(len(keep), n_owned, 0):
            return
        keep = np.ascontiguousarray(keep, dtype=np.int64)
        # a prefix is copied as one block; new storage keeps room for the ghosts the rank
        # held (``Particles.compact``)
        rows_dev = self.d.cuda.to_device(keep) if len(keep) and not prefix else None
        self._reallocate(rows_dev, len(keep), n_owned, 0, ghost_room=self.d.n_ghost)

    def _in_place(self, n_kept: int, n_owned: int, n_ghost: int) -> bool:
        """As ``Particles._in_place``, on the device: rows [0, n_kept) kept where they are,
        the rest up to n_owned + n_ghost zeroed, in each array's storage
        (``DeviceMirror.storage``, made by the last reallocation; an array not made there is
        a whole allocation, its own storage) where it has room -- instead of a new
        allocation and a copy of the whole state at every ghost rebuild, and at a
        migration where this rank sends no row."""
        from .kernels import cuda as k
        from .state import fits_in_place

        d = self.d
        total = n_owned + n_ghost
        stores = getattr(d, "storage", {})
        found = {name: stores[name][1] if name in stores and stores[name][0] is a else a
                 for name, a in d.arrays.items()}
        if not all(fits_in_place(st.shape[0], total) for st in found.values()):
            return False
        for name, st in found.items():
            view = _first_rows(st, total)
            rest = view[n_kept:]
            if rest.size:
                k.zero_flat[k.blocks(rest.size), k.THREADS](rest.size, rest.reshape(rest.size))
            d.arrays[name] = view
            found[name] = (view, st)
        d.storage = found
        d.n_owned, d.n_ghost = n_owned, n_ghost
        self.p.n_owned, self.p.n_ghost = n_owned, n_ghost
        d.device_dirty = True
        d.host_dirty = False
        return True

    def _reallocate(self, rows_dev, n_kept: int, n_owned: int, n_ghost: int,
                    ghost_room: int = 0) -> None:
        from .kernels import cuda as k
        from .state import rows_with_room

        total = n_owned + n_ghost
        room = rows_with_room(total + ghost_room, n_ghost + ghost_room)
        storage = {}
        for name, a in list(self.d.arrays.items()):
            if rows_dev is not None:
                head = self._gather(a, rows_dev, n_kept)
            store = self.d.cuda.device_array((room,) + a.shape[1:], dtype=a.dtype)
            if store.size:
                k.zero_flat[k.blocks(store.size), k.THREADS](store.size,
                                                              store.reshape(store.size))
            new = _first_rows(store, total)
            if n_kept and new.size:
                new[:n_kept].copy_to_device(head if rows_dev is not None else a[:n_kept])
            self.d.arrays[name] = new
            storage[name] = (new, store)
        self.d.storage = storage
        self.d.n_owned, self.d.n_ghost = n_owned, n_ghost
        # the host copy is stale from here on: its sizes follow, its data come at download
        self.p.n_owned, self.p.n_ghost = n_owned, n_ghost
        self.d.device_dirty = True
        self.d.host_dirty = False


# the most (row, box) flags a GPU rank's ghost selection holds at once (DeviceRows.select_ghosts)
SELECTION_ENTRIES = 1 << 24


def _first_rows(store, rows: int):
    """The first ``rows`` rows of a device array. A slice of an array with no element (a
    field of width zero, the mesh history of a scene without a mesh) comes back from
    numba-cuda with one row whatever the slice asks, so such a view is made at its shape
    instead (an allocation of no bytes)."""
    if store.shape[0] == rows:
        return store
    if store.size == 0:
        from numba import cuda

        return cuda.device_array((rows,) + store.shape[1:], dtype=store.dtype)
    return store[:rows]


def gather_rows(a, rows_dev, n_rows: int, out):
    """out[:n_rows] = a[rows_dev[:n_rows]] on the device, for contiguous arrays of any rank;
    returns out."""
    from .kernels import cuda as k

    if n_rows == 0 or out.size == 0:
        return out
    if a.ndim == 1:
        k.gather_rows_1d[k.blocks(n_rows), k.THREADS](n_rows, rows_dev, a, out)
    else:
        k.gather_rows_2d[k.blocks(n_rows), k.THREADS](n_rows, rows_dev, rows_2d(a), rows_2d(out))
    return out


def choose_device(requested: str | None, scene, comm) -> str:
    """This rank's device: "cpu" or "cuda:<i>".

    ``requested`` (the ``--device`` flag, for every rank) wins over the scene's
    ``parallel.devices`` (one entry per rank); the default is the CPU. ``auto``: local rank i
    (its index among the ranks of its node) takes GPU i when the node has one, else the CPU.
    """
    from .errors import ConfigError

    rank = comm.rank if comm is not None else 0
    size = comm.size if comm is not None else 1
    choice = requested
    # like parallel.threads, the per-rank list applies under MPI only
    if choice is None and scene.parallel.devices is not None and comm is not None:
        if len(scene.parallel.devices) != size:
            raise ConfigError(f"in key 'parallel.devices': expected {size} entries (one per "
                              f"rank), got {len(scene.parallel.devices)}")
        choice = scene.parallel.devices[rank]
    choice = choice or "cpu"
    if comm is not None and (scene.parallel.devices is not None or requested is not None):
        from mpi4py import MPI     # collective: every rank splits, whatever it chose

        node = comm.Split_type(MPI.COMM_TYPE_SHARED)
        local = node.rank
        node.Free()
    else:
        local = 0
    if choice == "cpu":
        return "cpu"
    n_gpus = gpu_count()
    if choice == "auto":
        return f"cuda:{local}" if local < n_gpus else "cpu"
    if n_gpus == 0:
        raise ConfigError("device 'cuda' was asked for, but numba-cuda sees no CUDA GPU on "
                          "this node: install the 'gpu' extra on a machine with an NVIDIA GPU, "
                          "run with --device cpu, or set NUMBA_ENABLE_CUDASIM=1 to simulate "
                          "the GPU on the CPU (slow; for tests)")
    return f"cuda:{local % n_gpus}"


def gpu_count() -> int:
    try:
        from numba import cuda
    except ImportError:
        return 0
    try:
        if not cuda.is_available():
            return 0
        return len(cuda.gpus)
    except Exception:          # a driver that cannot start counts as no GPU
        return 0


def activate(device: str) -> None:
    """Make this process's CUDA context live on the chosen GPU, and time its kernel
    compilations apart from the stages' work (:mod:`demflow.compile_clock`)."""
    from .compile_clock import listen_to_cuda

    listen_to_cuda()
    if device.startswith("cuda:"):
        from numba import cuda

        cuda.select_device(int(device.split(":")[1]))
