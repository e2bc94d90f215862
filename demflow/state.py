"""Simulation state: particles as a structure of arrays, the neighbour list and contact history.

Rows ``[0, n_owned)`` of every per-particle array are owned by this rank; rows
``[n_owned, n_owned + n_ghost)`` are ghosts (exact copies of other ranks' particles).
All quantities in SI units.
"""

from __future__ import annotations

import time as _time
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

# fields that each particle carries, with their trailing shape; dtype "real" follows precision
PARTICLE_FIELDS = {
    "gid": ((), np.int64),
    "x": ((3,), "real"),
    "v": ((3,), "real"),
    "omega": ((3,), "real"),
    "force": ((3,), "real"),
    "torque": ((3,), "real"),
    "radius": ((), "real"),
    "mass": ((), "real"),
    "inv_mass": ((), "real"),
    "inv_inertia": ((), "real"),
    "material": ((), np.int64),
    "x_ref": ((3,), "real"),  # position at the last neighbour-list build
    "wall_touch": ((), np.int64),  # bit q set while in contact with wall q
}


def pack_columns(columns, n: int) -> np.ndarray:
    """Columns (each (n, ...)) as one (n, width) float64 matrix, bit-exact."""
    out = []
    for c in columns:
        c = np.ascontiguousarray(c)
        c = c.reshape(n, int(np.prod(c.shape[1:], dtype=np.int64)))
        if c.dtype.kind in "iu":
            out.append(c.astype(np.int64).view(np.float64))
        else:
            out.append(c.astype(np.float64))
    return np.concatenate(out, axis=1) if out else np.zeros((n, 0))


def unpack_columns(buf: np.ndarray, like):
    """Split a packed matrix back into arrays shaped and typed like ``like`` (per row)."""
    parts, col = [], 0
    for arr in like:
        w = int(np.prod(arr.shape[1:], dtype=np.int64))
        block = np.ascontiguousarray(buf[:, col:col + w])
        if arr.dtype.kind in "iu":
            block = block.view(np.int64).astype(arr.dtype)
        else:
            block = block.astype(arr.dtype)
        parts.append(block.reshape((buf.shape[0],) + arr.shape[1:]))
        col += w
    return parts


def rows_2d(a):
    """A (rows, width) view of a C-contiguous per-particle array of any rank (a host or a
    device array)."""
    width = int(np.prod(a.shape[1:], dtype=np.int64))
    return a.reshape(a.shape[0], width) if a.ndim != 2 else a


def bit_view(a):
    """The same memory as integers of the same width (a float's bits; host or device)."""
    return a if a.dtype.kind in "iu" else a.view(np.dtype(f"i{a.dtype.itemsize}"))


def packed_fields(arrays, names):
    """(name, the field as a (rows, width) view, its first column in a packed row) of each
    named field with a column, ``arrays`` giving the fields by name (host or device): the
    layout of ``pack_columns``."""
    col = 0
    for k in names:
        a = rows_2d(arrays[k])
        if a.shape[1]:
            yield k, a, col
        col += a.shape[1]


def rows_with_room(rows: int, growing: int) -> int:
    """Rows to allocate for ``rows`` of which ``growing`` change in number from one rebuild
    to the next (ghosts, a step's ghost rows): room for a quarter more of those (and 16), so
    that the next rebuilds fit in place; none where nothing grows."""
    return rows + growing // 4 + 16 if growing else rows


def fits_in_place(room: int, rows: int) -> bool:
    """Whether storage of ``room`` rows serves ``rows`` in place: enough of it, and not so
    much more that a rank which gave most of its particles away would keep the memory of
    them (beyond twice the rows and 4,096 rows, the arrays are made again at their size)."""
    return rows <= room <= max(2 * rows, rows + 4096)


def is_prefix(rows: np.ndarray, n: int) -> bool:
    """Whether ``rows`` is 0, 1, ..., len(rows) - 1 (at most n of them): rows kept in place."""
    rows = np.asarray(rows)
    return (rows.ndim == 1 and len(rows) <= n
            and bool(np.array_equal(rows, np.arange(len(rows), dtype=rows.dtype))))


class Particles:
    """Per-rank particle arrays (structure of arrays)."""

    def __init__(self, n: int, real=np.float64, n_walls: int = 0, wall_history: bool = False,
                 mesh_slots: int = 0):
        self.real = np.dtype(real)
        self.n_owned = n
        self.n_ghost = 0
        for name, (shape, dt) in PARTICLE_FIELDS.items():
            dtype = self.real if dt == "real" else dt
            setattr(self, name, np.zeros((n,) + shape, dtype=dtype))
        self.wall_spring = np.zeros((n, n_walls if wall_history else 0, 3), dtype=self.real)
        # mesh contacts (kernels.wall_rows): per slot the spring (m) and the contact point
        # (m), and the mesh's index + 1 (0: a free slot)
        self.mesh_hist = np.zeros((n, mesh_slots, 6), dtype=self.real)
        self.mesh_tag = np.zeros((n, mesh_slots), dtype=np.int64)

    @property
    def n_total(self) -> int:
        return self.n_owned + self.n_ghost

    def per_particle_arrays(self):
        names = list(PARTICLE_FIELDS) + ["wall_spring", "mesh_hist", "mesh_tag"]
        return {k: getattr(self, k) for k in names}

    def permute(self, perm: np.ndarray) -> None:
        """Reorder the owned rows: new row i takes old row perm[i]."""
        n = self.n_owned
        for name, arr in self.per_particle_arrays().items():
            arr[:n] = arr[perm]

    # the fields a migrating particle carries (x_ref is reset by the rebuild that follows)
    MIGRATING = ("gid", "x", "v", "omega", "force", "torque", "radius", "mass", "inv_mass",
                 "inv_inertia", "material", "wall_spring", "wall_touch", "mesh_hist", "mesh_tag")
    # the walls' and meshes' contact state of a particle: most of a migrating row where the
    # scene has meshes (60 of 82 columns in the hopper) and zero for a particle touching no
    # wall, so that a migration sends it only for the rows with a bit set in it
    CONTACT_STATE = ("wall_spring", "mesh_hist", "mesh_tag")
    MIGRATING_DENSE = MIGRATING[:MIGRATING.index("wall_spring")] + ("wall_touch",)
    # the fields a ghost carries at a rebuild (on every other step: x, v, omega, packed by
    # kernels.cells.pack_motion)
    GHOST_FULL = ("gid", "x", "v", "omega", "radius", "mass", "material")

    def owned(self, name: str) -> np.ndarray:
        """The owned rows of one field (a view)."""
        return getattr(self, name)[:self.n_owned]

    def row_width(self, names) -> int:
        return sum(int(np.prod(getattr(self, k).shape[1:], dtype=np.int64)) for k in names)

    def pack(self, rows: np.ndarray, names) -> np.ndarray:
        """Rows of the named fields as one float64 matrix, bit-exact: floats are widened,
        integers travel as their 64 bits (``pack_columns``' layout), a field at a time
        straight into the matrix, where gathering, converting and joining the columns
        copied each three times (tools/bench_pack.py)."""
        from .kernels.cells import pack_field

        rows = np.ascontiguousarray(rows, dtype=np.int64)
        out = np.empty((len(rows), self.row_width(names)))
        out_int = out.view(np.int64)
        if len(rows):
            for _, a, col in packed_fields(self._fields(names), names):
                pack_field(rows, a, col, out_int if a.dtype.kind in "iu" else out)
        return out

    def unpack_into(self, buf: np.ndarray, start: int, names) -> None:
        """Write packed rows into rows [start, start + len(buf)): each field assigned
        straight from its columns of the matrix (``unpack_columns``' casts, without its
        copies of each column first)."""
        self._unpack(buf, slice(start, start + buf.shape[0]), names)

    def rows_with_bits(self, rows: np.ndarray, names) -> np.ndarray:
        """Whether each of ``rows`` has a bit set in any of the named fields (a -0.0 is set:
        the sparse rows of a migration keep every bit)."""
        from .kernels.cells import flag_set_rows

        rows = np.ascontiguousarray(rows, dtype=np.int64)
        flags = np.zeros(len(rows), dtype=np.int8)
        if len(rows):
            for _, a, _ in packed_fields(self._fields(names), names):
                flag_set_rows(rows, bit_view(a), flags)
        return flags.astype(bool)

    def unpack_at(self, buf: np.ndarray, rows: np.ndarray, names) -> None:
        """Write packed rows into the rows ``rows`` (one each, in order), as
        :meth:`unpack_into` writes consecutive ones."""
        self._unpack(buf, np.asarray(rows, dtype=np.int64), names)

    def _unpack(self, buf: np.ndarray, where, names) -> None:
        """Packed rows into the rows ``where`` (a slice or row indices) of each named field."""
        buf = np.ascontiguousarray(buf, dtype=np.float64)
        as_int = buf.view(np.int64)
        n = buf.shape[0]
        if n == 0:
            return
        for k, a, col in packed_fields(self._fields(names), names):
            arr = getattr(self, k)      # (assigned as it is shaped: a view or not)
            src = (as_int if arr.dtype.kind in "iu" else buf)[:, col:col + a.shape[1]]
            arr[where] = src.reshape((n,) + arr.shape[1:])

    def _fields(self, names) -> dict:
        return {k: getattr(self, k) for k in names}

    def resize(self, n_owned: int, n_ghost: int, keep_owned: int | None = None) -> None:
        """Reallocate every array for n_owned + n_ghost rows, keeping the first
        ``keep_owned`` owned rows (default: as many as fit)."""
        keep = min(self.n_owned, n_owned) if keep_owned is None else keep_owned
        if keep == n_owned == self.n_owned and self._in_place(keep, n_owned, n_ghost):
            return
        self._reallocate(slice(0, keep), keep, n_owned, n_ghost)

    def compact(self, keep: np.ndarray, n_owned: int) -> None:
        """Reallocate for ``n_owned`` owned rows (no ghosts) whose first ``len(keep)`` are the
        old rows ``keep``, in that order; the others are zero. New storage keeps room for
        as many ghosts as the rank held, so that the ghost rebuild after a migration fits
        in place instead of copying every array once more; kept rows that are a prefix are
        copied as one block (an index array's gather took two to five times as long)."""
        prefix = is_prefix(keep, self.n_owned)
        if prefix and self._in_place(len(keep), n_owned, 0):
            return
        self._reallocate(slice(0, len(keep)) if prefix else keep, len(keep), n_owned, 0,
                         ghost_room=self.n_ghost)

    def _in_place(self, n_kept: int, n_owned: int, n_ghost: int) -> bool:
        """Rows [0, n_kept) kept where they are and rows [n_kept, n_owned + n_ghost) zeroed,
        in each array's own storage where it has room (every ghost rebuild: the owned rows
        stay; a migration where this rank sends no row: it only takes rows in). This saves
        a copy of every array (hundreds of bytes per particle) and the allocation. False
        where some array has no room: then everything is reallocated, with headroom."""
        total = n_owned + n_ghost
        arrays = self.per_particle_arrays()
        stores = getattr(self, "_storage", {})

        def storage(k, a):
            s = stores.get(k)
            if s is not None and (a is s or a.base is s):
                return s
            return a if a.base is None else None      # an array of its own is its storage

        found = {k: storage(k, a) for k, a in arrays.items()}
        if any(s is None or not fits_in_place(s.shape[0], total) for s in found.values()):
            return False
        for name, s in found.items():
            view = s if s.shape[0] == total else s[:total]
            view[n_kept:] = 0
            setattr(self, name, view)
        self._storage = found
        self.n_owned, self.n_ghost = n_owned, n_ghost
        return True

    def _reallocate(self, rows, n_kept: int, n_owned: int, n_ghost: int,
                    ghost_room: int = 0) -> None:
        """New zeroed arrays of n_owned + n_ghost rows; the first n_kept are the old ``rows``;
        their storage has room for ``ghost_room`` ghosts more (see ``rows_with_room``)."""
        total = n_owned + n_ghost
        room = rows_with_room(total + ghost_room, n_ghost + ghost_room)
        self._storage = {}
        for name, arr in self.per_particle_arrays().items():
            store = np.zeros((room,) + arr.shape[1:], dtype=arr.dtype)
            store[:n_kept] = arr[rows]
            self._storage[name] = store
            setattr(self, name, store[:total] if room > total else store)
        self.n_owned, self.n_ghost = n_owned, n_ghost

    def set_mass_properties(self, density_of_material: np.ndarray, fixed=None,
                            rows=slice(None)) -> None:
        """m = rho 4/3 pi R^3, I = 2/5 m R^2 (solid sphere). A ``fixed`` particle (bool per
        row) has 1/m = 1/I = 0, so velocity Verlet never moves it, and its mass is stored
        negated: the sign is how the kernels know it (a contact partner of infinite mass,
        no wall contact, no gravity, no pair with another fixed particle) with no array or
        argument of its own; |m| stays its mass. ``rows``: the rows to set (default all),
        ``fixed`` given for those rows."""
        r = self.radius[rows].astype(np.float64)
        m = density_of_material[self.material[rows]] * (4.0 / 3.0) * np.pi * r ** 3
        mass, inv_mass, inv_inertia = m, 1.0 / m, 1.0 / (0.4 * m * r * r)
        if fixed is not None and np.any(fixed):
            fixed = np.asarray(fixed, dtype=bool)
            mass = np.where(fixed, -m, m)
            inv_mass = np.where(fixed, 0.0, inv_mass)
            inv_inertia = np.where(fixed, 0.0, inv_inertia)
        self.mass[rows] = mass
        self.inv_mass[rows] = inv_mass
        self.inv_inertia[rows] = inv_inertia

    @property
    def fixed(self) -> np.ndarray:
        """The owned rows that are fixed (bool)."""
        return self.mass[:self.n_owned] < 0.0


@dataclass
class NeighbourList:
    """CSR neighbour list of the owned rows, rows sorted by partner global id."""

    offsets: np.ndarray
    nbr: np.ndarray
    nbr_gid: np.ndarray
    mirror: np.ndarray
    touching: np.ndarray
    spring: np.ndarray  # (entries, 3), (pairs, 3) with pair_springs, or (0, 3) without history
    n_rows: int
    skin: float
    # the CPU two-pass kernel's pair-buffer row of each entry (one row per pair), and the
    # number of pairs; None where no two-pass kernel runs on the list
    slot: np.ndarray | None = None
    # and of each row, its first entry with a higher-id partner (cells.row_splits)
    split: np.ndarray | None = None
    # and the end of the entries it computes: split[i] where no higher-id partner is a
    # ghost, else the row's end (a ghost's pair is computed on both ranks)
    compute_end: np.ndarray | None = None
    n_pairs: int = 0
    # the pair buffer in the gather's order: row i's higher-id entries own buffer rows
    # buffer_base[i] on, and computing entry k writes row buffer_slot[k]
    # (cells.buffer_slots); None where no two-pass kernel runs on the list
    buffer_base: np.ndarray | None = None
    buffer_slot: np.ndarray | None = None
    # the CPU two-pass kernel keeps one spring per pair, in row slot[k] of ``spring`` (the
    # lower-id particle's view, as both entries of a pair hold it otherwise): half the memory
    # and traffic of a copy per entry; entry_springs() lays them out per entry
    pair_springs: bool = False
    # the rows that can reach a wall before the next build (kernels.cpu.near_walls); None
    # without walls or before the CPU list build has listed them
    wall_rows: np.ndarray | None = None
    # each row's candidate triangles (kernels.mesh_search), empty without meshes
    tri_off: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    tri_list: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    # the step whose positions ``touching`` describes (the CPU pair pass's last run), -1 for
    # none: the guards' scan trusts the flags only at that step
    touching_step: int = -1

    @property
    def n_entries(self) -> int:
        return int(self.offsets[self.n_rows])

    def entry_springs(self) -> np.ndarray:
        """The spring of every entry, (entries, 3) (a new array where they are kept per
        pair); (0, 3) without history."""
        if self.pair_springs and self.spring.shape[0]:
            return self.spring[self.slot]
        return self.spring

    @staticmethod
    def empty(n_rows: int, real, history: bool, skin: float) -> "NeighbourList":
        return NeighbourList(
            offsets=np.zeros(n_rows + 1, dtype=np.int64), nbr=np.zeros(0, dtype=np.int64),
            nbr_gid=np.zeros(0, dtype=np.int64), mirror=np.zeros(0, dtype=np.int64),
            touching=np.zeros(0, dtype=np.int8), spring=np.zeros((0, 3), dtype=real),
            n_rows=n_rows, skin=skin)


@dataclass
class PairBuffer:
    """Pair results of the CPU two-pass contact kernel, one row of 6 per pair that a
    particle of this rank sums in the gather: the force on the lower-id particle (N) and its
    torque (N m), in the gather's order (cells.buffer_slots), so that the gather reads the
    buffer front to back (the higher-id side is summed where the pair is computed). Scratch of
    one step: each list build allocates it for its pairs, none per step."""

    rows: np.ndarray

    @staticmethod
    def sized(n: int, real) -> "PairBuffer":
        return PairBuffer(np.zeros((n, 6), dtype=real))


class Timers:
    """Seconds spent in each named bucket (one per stage key), on this rank."""

    def __init__(self):
        self.seconds: dict[str, float] = defaultdict(float)
        self.cpu_seconds: dict[str, float] = defaultdict(float)   # process CPU time
        self.calls: dict[str, int] = defaultdict(int)

    def add(self, key: str, seconds: float, cpu_seconds: float = 0.0) -> None:
        self.seconds[key] += seconds
        self.cpu_seconds[key] += cpu_seconds
        self.calls[key] += 1

    def time(self, key: str):
        return _Stamp(self, key)


class _Stamp:
    __slots__ = ("timers", "key", "t0")

    def __init__(self, timers, key):
        self.timers, self.key = timers, key

    def __enter__(self):
        self.t0 = _time.perf_counter()

    def __exit__(self, *exc):
        self.timers.add(self.key, _time.perf_counter() - self.t0)


@dataclass
class SimState:
    """Everything that evolves: particles, neighbour list, step, time."""

    particles: Particles
    dt: float
    step: int = 0
    time: float = 0.0
    neighbours: NeighbourList | None = None
    pairs: PairBuffer | None = None
    rebuild: bool = True
    repartition: bool = False
    moved_sq: float = 0.0       # largest squared displacement since the last build (m^2)
    rebuild_due: bool = False   # the owned rows changed (insertion): rebuild at this step
    n_builds: int = 0
    status: np.ndarray = field(default_factory=lambda: np.zeros(2, dtype=np.int64))
    # called with the permutation whenever the owned rows are re-ordered
    permute_hooks: list = field(default_factory=list)
    device: object = None       # a DeviceMirror when the kernels run on a GPU


@dataclass
class RunContext:
    """What stays fixed during a run: the scene, derived tables, output folder, timers."""

    scene: object
    scene_text: str
    scene_path: str
    tables: object
    walls: object               # geometry.walls.WallSet: every wall and its pose
    gravity: np.ndarray
    out_dir: object = None
    timers: Timers = field(default_factory=Timers)
    last_step: int = 0
    priming: bool = False
    rank: int = 0
    size: int = 1
    comm: object = None
    history: bool = False
    rotate: bool = False
    assigning_force_stage: str = ""
    r_max: float = 0.0          # largest radius of the whole scene (m)
    n_particles: int = 0        # particles of the whole scene
    stage_keys: list = field(default_factory=list)   # the pipeline's stages, in step order
    skin: float = 0.0           # neighbour-list skin (m)
    periodic: object = None     # geometry.periodic.PeriodicBox, or None: no periodic axis
    quantum: np.ndarray = field(default_factory=lambda: np.zeros(3))   # m, per axis; 0: none
    # MPI: rank weights, this rank's load since the last repartition, the last imbalance
    weights: np.ndarray = None
    load: float = 0.0
    load_base: float = 0.0
    held: float = 0.0      # this rank's particle-steps since the last repartition
    work: float = 0.0           # the work clock's count (parallel.load_clock: work)
    spin: bool = False          # slowed ranks spin (parallel.slow_wait: spin)
    lam: float = 0.0
    loads: np.ndarray = None
    boxes: np.ndarray = None
    rcb_axes: dict = None      # the last partition's cut axis of each rank range (a, b)
    ghosts: object = None      # the GhostExchanger (MPI): outputs refresh the ghosts with it
    flows: object = None       # stages.flows.FlowState: insertion and outlet counters
    particle_steps: float = 0.0    # particles summed over the steps run (insertion changes n)
    history_log: list = field(default_factory=list)   # (step, lambda, loads, new weights)
    lambda_log: list = field(default_factory=list)    # (step, lambda) at every check
    # this rank's migrations: step, seconds of the cuts and of the exchange, rows sent, owned
    migration_log: list = field(default_factory=list)
    # seconds of each stage in the set-up force evaluation (Pipeline.prime), this rank
    prime_seconds: dict = field(default_factory=dict)
    prime_cpu_seconds: dict = field(default_factory=dict)   # process CPU time
    resumed: bool = False          # continuing from a checkpoint
    run_id: str = ""               # the run this state belongs to (run.json, checkpoints)
    loop_compiled: list = field(default_factory=list)   # kernels numba compiled in the loop
    overwrite: bool = False        # the run may replace another run's output in out_dir
    echo: object = None            # prints a thermo line (console and log); None: silent
    resumed_from: object = None    # the checkpoint this run continues (a Path), if any
    command: str = ""              # the command line that started the run (run.json, log)
    device: str = "cpu"            # where this rank's kernels run: cpu or cuda:<i>
    stop_requested: bool = False   # a signal arrived: checkpoint (if configured) and stop
    stop_pending: bool = False     # this rank's signal, until the rebuild check agrees on it
    # this rank holds every particle and runs steps alone, the others asleep
    # (demflow.parallel.alone): its decisions need no reduction
    alone: bool = False
    # this rank failed alone (not a guard's failure, which every rank raises together): the
    # others may wait in a collective, so the teardown makes none; the abort hook ends them
    failed_here: bool = False

    @property
    def reduces(self) -> bool:
        """Whether this step's decisions are reduced over the ranks: several ranks, and
        this one not running steps alone (whose partners, holding nothing, are asleep)."""
        return self.size > 1 and not self.alone
