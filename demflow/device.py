"""A rank's particle data on a CUDA device, and when it crosses to the host.

The device copy is the authoritative one while device stages run. The pipeline asks
:meth:`DeviceMirror.before` ahead of every stage it runs and :meth:`DeviceMirror.after`
behind it:

* a device stage finds the device current: anything a host stage changed is uploaded first;
* a host stage that reads particle data (snapshots, checkpoints, migration, the ghost lists of
  a rebuild) finds the host current: the device is downloaded first, only then.

So a one-GPU run crosses to the host only for output; the per-step ghost refresh of a GPU rank
packs its rows on the device and moves just those (see ``stages.parallel.GhostExchange``).
"""

from __future__ import annotations

import numpy as np

from .state import NeighbourList

# the state fields whose data live on the device while device stages run
DEVICE_FIELDS = frozenset({"gid", "x", "v", "omega", "force", "torque", "radius", "mass",
                           "inv_mass", "inv_inertia", "material", "x_ref", "spring",
                           "wall_spring", "neighbours", "particles", "ghosts"})
PARTICLE_ARRAYS = ("gid", "x", "v", "omega", "force", "torque", "radius", "mass", "inv_mass",
                   "inv_inertia", "material", "x_ref", "wall_touch", "wall_spring")
LIST_ARRAYS = ("offsets", "nbr", "nbr_gid", "mirror", "touching", "spring")


class DeviceNeighbours:
    """The CSR neighbour list and contact history on the device."""

    def __init__(self, n_rows, m, arrays):
        self.n_rows, self.n_entries = n_rows, m
        for k in LIST_ARRAYS:
            setattr(self, k, arrays[k])


class DeviceMirror:
    def __init__(self, state, ctx):
        from numba import cuda

        self.cuda = cuda
        t = ctx.tables
        real = state.particles.real
        put = cuda.to_device
        self.e_star, self.g_star = put(t.e_star), put(t.g_star)
        self.e_wall, self.g_wall = put(t.e_wall), put(t.g_wall)
        self.wall_points = put(np.ascontiguousarray(ctx.wall_points, dtype=np.float64))
        self.wall_normals = put(np.ascontiguousarray(ctx.wall_normals, dtype=np.float64))
        self.gravity = put(np.asarray(ctx.gravity, dtype=np.float64))
        self.status = put(np.zeros(2, dtype=np.int64))
        # reductions read back by the host, with host buffers made once (no per-step allocation)
        self.moved = put(np.zeros(1))               # max |x - x_ref|^2 of integrate_first
        self.guard_out = put(np.zeros(2))           # max guard code, max overlap ratio
        self.zeros = np.zeros(2)
        self.host_moved = np.zeros(1)
        self.host_guard = np.zeros(2)
        self.host_status = np.zeros(2, dtype=np.int64)
        self.real = real
        self.arrays: dict = {}
        self.neighbours: DeviceNeighbours | None = None
        self.pair_f = self.pair_ta = self.pair_tb = None
        self.host_dirty = True      # the host holds changes the device lacks
        self.device_dirty = False   # the device holds changes the host lacks
        self.uploads = self.downloads = 0
        self.upload(state)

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
        nl = state.neighbours
        if nl is not None:
            m = int(nl.offsets[nl.n_rows]) if nl.offsets.shape[0] else 0
            arrays = {k: self.cuda.to_device(np.ascontiguousarray(getattr(nl, k)))
                      for k in LIST_ARRAYS}
            self.neighbours = DeviceNeighbours(nl.n_rows, m, arrays)
        self.n_owned, self.n_ghost = p.n_owned, p.n_ghost
        self.host_dirty = False
        self.uploads += 1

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

    def pairs(self, m: int):
        """Device pair buffer of the two-pass kernel, grown (never shrunk) to m entries."""
        if self.pair_f is None or self.pair_f.shape[0] < m:
            size = int(m * 1.25) + 16
            self.pair_f, self.pair_ta, self.pair_tb = (
                self.cuda.device_array((size, 3), dtype=self.real) for _ in range(3))
        return self.pair_f, self.pair_ta, self.pair_tb

    def memory_bytes(self) -> int:
        """Device bytes held by this rank's particle arrays, list and pair buffer."""
        total = sum(a.nbytes for a in self.arrays.values())
        if self.neighbours is not None:
            total += sum(getattr(self.neighbours, k).nbytes for k in LIST_ARRAYS)
        if self.pair_f is not None:
            total += 3 * self.pair_f.nbytes
        return total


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
    """Make this process's CUDA context live on the chosen GPU."""
    if device.startswith("cuda:"):
        from numba import cuda

        cuda.select_device(int(device.split(":")[1]))
