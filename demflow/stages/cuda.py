"""The kernel stages on a CUDA device: the same keys, reads, writes, triggers and ``needed``
as their CPU counterparts (they subclass them), with ``run`` launching the kernels of
:mod:`demflow.kernels.cuda` on the device copy of the state (:mod:`demflow.device`).

A ``run`` launches and returns without a device synchronisation: the pipeline times each
device stage with CUDA events (:mod:`demflow.stage_clock`), so that a stage's timer holds its
kernels' time and the load the balancer measures is real, while the device's queue stays full
from one stage to the next. Host code that reads device data does so through blocking copies,
which wait for the kernels before them.
"""

from __future__ import annotations

import numpy as np
from numba import cuda

from ..kernels import cuda as k
from .flows import Outlets, host_changed, host_current
from .forces import ContactForces
from .guards import Guards, raise_agreed
from .integrate import IntegrateFinal, IntegrateFirst
from .neighbours import ContactSearch, HistoryRemap, RebuildCheck
from .periodic import PeriodicWrap
from .thermo import Thermo
from .walls import Gravity, Walls


class _OnDevice:
    on_device = True

    def upload_parameters(self):
        """Device copies of the contact parameters the CPU stage's setup prepared."""
        self.d_prm = cuda.to_device(self.prm)
        self.d_opt = cuda.to_device(self.opt)
        self.d_opt_setup = cuda.to_device(self.opt_setup)


class CudaIntegrateFirst(_OnDevice, IntegrateFirst):
    def run(self, state, ctx):
        d = state.device
        self._launch(state, ctx, d.n_owned)

    def warm_device(self, state, ctx):
        self._launch(state, ctx, 0)

    @staticmethod
    def _launch(state, ctx, n):
        d = state.device
        a = d.arrays
        k.verlet_first[k.blocks(n), k.THREADS](n, a["x"], a["v"], a["omega"], a["force"],
                                               a["torque"], a["inv_mass"], a["inv_inertia"],
                                               state.dt, ctx.rotate, a["x_ref"], d.quantum,
                                               d.block_moved(n))


class CudaPeriodicWrap(_OnDevice, PeriodicWrap):
    def run(self, state, ctx):
        d = state.device
        if d.n_owned:
            self._launch(d, d.n_owned)

    def warm_device(self, state, ctx):
        self._launch(state.device, 0)

    @staticmethod
    def _launch(d, n):
        k.wrap_rows[k.blocks(n), k.THREADS](n, d.arrays["x"], d.period_lo, d.period_length)


@cuda.reduce
def _device_sum(a, b):
    return a + b


class CudaRebuildCheck(_OnDevice, RebuildCheck):
    writes = ()       # it changes no device data

    def run(self, state, ctx):
        d = state.device
        state.moved_sq = d.largest_move()
        RebuildCheck.run(self, state, ctx)

    def warm_device(self, state, ctx):
        x = state.device.arrays["x"]
        if x.shape[0]:
            _device_sum(x[:1].ravel())       # compiles the reduction for this precision

    @staticmethod
    def _positions_inside(state, ctx) -> bool:
        """The sum of the owned coordinates on the device is finite when every one is (a
        false alarm needs coordinates near 1e308; the scan then finds nothing). A finite
        position outside the domain is left to the guards (the grid copes with it)."""
        d = state.device
        n = d.n_owned
        if n == 0:
            return True
        return bool(np.isfinite(_device_sum(d.arrays["x"][:n].ravel())))

    @staticmethod
    def _host_state(state) -> None:
        state.device.download(state)


class CudaContactSearch(_OnDevice, ContactSearch):
    """Kernel 1 on the device: bounds, cell index and per-cell counts (atomics), prefix sum,
    scatter and per-cell sort; owned rows re-ordered by cell; neighbour rows counted, summed,
    filled and sorted by partner id; mirrors."""

    def setup(self, state, ctx):
        ContactSearch.setup(self, state, ctx)
        self.two_pass = ctx.scene.neighbour.kernel == "two_pass"
        self._ident = None
        self._mesh_search = None

    def _bin(self, n, x, lo, inv_h, dims, n_cells):
        cell = cuda.device_array(max(n, 1), dtype=np.int64)
        counts = k.zeros(n_cells, np.int64)
        if n:
            k.cell_index[k.blocks(n), k.THREADS](n, x, lo, inv_h, dims, cell, counts)
        start = k.exclusive_scan(counts, n_cells)
        fill = k.zeros(n_cells, np.int64)
        order = cuda.device_array(max(n, 1), dtype=np.int64)
        if n:
            k.scatter_to_cells[k.blocks(n), k.THREADS](n, cell, start, fill, order)
            k.sort_cells[k.blocks(n_cells), k.THREADS](n_cells, start, order)
        return cell, start, order

    def _grid(self, d, n_total):
        """The grid rule of :func:`demflow.kernels.cells.grid_for_bounds` on device bounds."""
        from ..kernels.cells import grid_for_bounds

        box = cuda.to_device(np.array([np.inf] * 3 + [-np.inf] * 3))
        if n_total:
            k.bounds[k.blocks(n_total), k.THREADS](n_total, d.arrays["x"], box)
        b = box.copy_to_host()
        return grid_for_bounds(b[:3], b[3:], n_total, self.cell_size)

    def _identity(self, n):
        """The rows' order kept: 0, 1, ..., n - 1 on the device (made again only when the
        number of owned rows changes)."""
        ident = self._ident
        if ident is None or ident.shape[0] != max(n, 1):
            ident = self._ident = cuda.to_device(np.arange(max(n, 1), dtype=np.int64))
        return ident

    def _permute(self, d, perm, n):
        from ..device import gather_rows

        for name, arr in list(d.arrays.items()):
            if arr.shape[0] == 0 or n == 0:
                continue
            out = gather_rows(arr, perm, n, cuda.device_array(arr.shape, dtype=arr.dtype))
            if arr.shape[0] > n:       # ghost rows keep their place
                out[n:].copy_to_device(arr[n:])
            d.arrays[name] = out

    def run(self, state, ctx):
        from ..device import DeviceNeighbours

        d = state.device
        n, n_total = d.n_owned, d.n_owned + d.n_ghost
        lo, inv_h, dims = self._grid(d, n_total)
        n_cells = int(np.prod(dims))
        g_lo, g_inv, g_dims = cuda.to_device(lo), cuda.to_device(inv_h), cuda.to_device(dims)
        if self._sort_due(state):
            # spatial order of the owned rows, for locality; as on the CPU, every SORT_EVERY
            # steps only: the sort moves every row of every array (at 1.3M spheres a third of
            # a list build's time), and a bed's order decays slowly
            _, _, perm = self._bin(n, d.arrays["x"], g_lo, g_inv, g_dims, n_cells)
            self._permute(d, perm, n)
            if state.permute_hooks:
                host_perm = perm.copy_to_host()[:n]
                for hook in state.permute_hooks:
                    hook(host_perm)
            self.sorted_at = state.step
        else:
            perm = self._identity(n)
        cell, start, order = self._bin(n_total, d.arrays["x"], g_lo, g_inv, g_dims, n_cells)
        a = d.arrays
        counts = cuda.device_array(max(n, 1), dtype=np.int64)
        if n:
            k.count_neighbours[k.blocks(n), k.THREADS](n, a["x"], a["radius"], a["mass"],
                                                       self.skin, cell, start, order, g_dims,
                                                       counts)
        offsets = k.exclusive_scan(counts, n)
        m = int(offsets[n:n + 1].copy_to_host()[0])
        nbr = cuda.device_array(max(m, 1), dtype=np.int64)
        nbr_gid = cuda.device_array(max(m, 1), dtype=np.int64)
        mirror = cuda.device_array(max(m, 1), dtype=np.int64)
        if n:
            k.fill_neighbours[k.blocks(n), k.THREADS](n, a["x"], a["radius"], a["mass"],
                                                      self.skin, cell, start, order, g_dims,
                                                      a["gid"], offsets, nbr, nbr_gid)
            k.find_mirrors[k.blocks(n), k.THREADS](n, a["gid"], offsets, nbr, nbr_gid, mirror)
        spring = k.zeros((m if ctx.history else 0, 3), d.real)
        touching = k.zeros(m, np.int8)
        d.previous_neighbours, d.previous_order = d.neighbours, perm
        d.neighbours = DeviceNeighbours(n, m, {
            "offsets": offsets, "nbr": nbr[:m], "nbr_gid": nbr_gid[:m], "mirror": mirror[:m],
            "touching": touching, "spring": spring})
        if self.two_pass:
            d.pairs(m)
        if n:
            k.copy_rows[k.blocks(n), k.THREADS](n, a["x"], a["x_ref"])
        if ctx.walls.mesh is not None:
            self._mesh_candidates(state, ctx, d, n)
        state.n_builds += 1

    def _mesh_candidates(self, state, ctx, d, n):
        """Each owned row's candidate triangles, found on the device in the present pose."""
        walls = ctx.walls
        walls.pose(state.time)
        d.upload_walls()
        if self._mesh_search is None:
            self._mesh_search = DeviceMeshSearch()
        a = d.arrays
        d.tri_off, d.tri_list = self._mesh_search.candidates(
            walls.mesh, n, a["x"], a["radius"], self.skin, ctx.r_max + self.skin, d.tri_f)
        walls.mark_built()


class DeviceMeshSearch:
    """The meshes' candidate triangles of the first n rows, on the device: the CPU's grids
    (:mod:`demflow.kernels.mesh_search`, uploaded once per pad) and row function, so that the
    positions never cross to the host at a list build. The counts of every mesh are summed,
    then each row's triangles written mesh by mesh, ascending, as on the CPU."""

    def __init__(self):
        self._pad = None
        self._grids = []

    def _device_grids(self, mesh, pad):
        if pad != self._pad:
            self._grids = [None if g.empty else
                           tuple(cuda.to_device(np.ascontiguousarray(v))
                                 for v in (g.lo, g.h, g.dims, g.start, g.members))
                           for g in mesh.search_grids(pad)]
            self._pad = pad
        return self._grids

    def candidates(self, mesh, n, x, radius, reach, pad, tri_f):
        """(offsets (n + 1), triangle ids) on the device: the triangles within R + ``reach``
        (m) of each centre; ``pad`` (m) bounds R + reach."""
        grids = self._device_grids(mesh, pad)
        searched = []
        for grid, frame in zip(grids, mesh.reference_frames()):
            if grid is None or n == 0:
                continue
            xc = x
            if frame is not None:
                xc = cuda.device_array((n, 3), dtype=np.float64)
                r, moved_origin, origin = (cuda.to_device(v) for v in frame)
                k.to_reference_frame[k.blocks(n), k.THREADS](n, x, r, moved_origin, origin, xc)
            searched.append((grid, xc))
        pos = k.zeros(max(n, 1), np.int64)
        unused = cuda.device_array(1, dtype=np.int64)
        for grid, xc in searched:
            k.mesh_candidates[k.blocks(n), k.THREADS](n, x, xc, radius, reach, tri_f, *grid,
                                                      False, unused, pos, unused)
        offsets = k.exclusive_scan(pos, n)
        total = int(offsets[n:n + 1].copy_to_host()[0])
        out = cuda.device_array(max(total, 1), dtype=np.int64)
        if total:
            pos = k.zeros(n, np.int64)
            for grid, xc in searched:
                k.mesh_candidates[k.blocks(n), k.THREADS](n, x, xc, radius, reach, tri_f, *grid,
                                                          True, offsets, pos, out)
        return offsets, out


class CudaHistoryRemap(_OnDevice, HistoryRemap):
    def run(self, state, ctx):
        d = state.device
        old, new = d.previous_neighbours, d.neighbours
        n = new.n_rows
        if n and new.n_entries:
            if old is None or old.n_entries == 0:
                old_spring = cuda.to_device(np.zeros((1, 3), dtype=d.real))
                old_offsets = cuda.to_device(np.zeros(n + 1, dtype=np.int64))
                old_gid = cuda.to_device(np.zeros(1, dtype=np.int64))
            else:
                old_spring, old_offsets, old_gid = old.spring, old.offsets, old.nbr_gid
            k.remap_history[k.blocks(n), k.THREADS](n, d.previous_order, old_offsets, old_gid,
                                                    old_spring, new.offsets, new.nbr_gid,
                                                    new.spring)
        d.previous_neighbours = None


class CudaContactForces(_OnDevice, ContactForces):
    def setup(self, state, ctx):
        ContactForces.setup(self, state, ctx)
        self.upload_parameters()

    def run(self, state, ctx):
        d = state.device
        a, nl = d.arrays, d.neighbours
        n = nl.n_rows
        opt = self.d_opt_setup if ctx.priming else self.d_opt
        if n == 0:
            return
        if ctx.scene.neighbour.kernel == "two_pass" and nl.n_entries:
            pf, pt = d.pairs(nl.n_entries)
            if nl.computed is None:
                nl.computed = k.computed_entries(nl, a["gid"])
            n_pairs, pair_k, pair_i = nl.computed
            if n_pairs:
                k.pair_pass[k.blocks(n_pairs), k.THREADS](
                    n_pairs, pair_k, pair_i, a["gid"], a["x"], a["v"], a["omega"], a["radius"],
                    a["mass"], a["material"], nl.nbr, nl.nbr_gid, nl.mirror, d.e_star,
                    d.g_star, self.d_prm, opt, nl.spring, pf, pt, nl.touching, d.status)
            k.gather_pass[k.blocks(n), k.THREADS](n, nl.offsets, nl.touching, pf, pt,
                                                  a["force"], a["torque"])
        else:
            k.gather_contacts[k.blocks(n), k.THREADS](
                n, a["gid"], a["x"], a["v"], a["omega"], a["radius"], a["mass"], a["material"],
                nl.offsets, nl.nbr, nl.nbr_gid, d.e_star, d.g_star, self.d_prm, opt, nl.spring,
                nl.touching, a["force"], a["torque"], d.status)
        # read once the step's last kernels are queued (DeviceMirror.check_status): a
        # blocking copy here would empty the device's queue before the walls' launch
        d.read_status_later(state.step, ctx.rank)


class CudaWalls(_OnDevice, Walls):
    def setup(self, state, ctx):
        Walls.setup(self, state, ctx)
        self.upload_parameters()

    def run(self, state, ctx):
        d = state.device
        a = d.arrays
        n = d.n_owned
        walls = ctx.walls
        if walls.moving:
            walls.pose(state.time)
            d.upload_walls()
        tri_off = d.tri_off
        if walls.mesh is not None and tri_off.shape[0] != n + 1:
            # no list build (a single particle): every row tests every triangle
            t_count = walls.mesh.n_triangles
            d.set_candidates(np.arange(n + 1, dtype=np.int64) * t_count,
                             np.tile(np.arange(t_count, dtype=np.int64), n))
        opt = self.d_opt_setup if ctx.priming else self.d_opt
        if n and walls.mesh is None:
            k.analytic_wall_forces[k.blocks(n), k.THREADS](
                n, a["x"], a["v"], a["omega"], a["radius"], a["mass"], a["material"], d.geo,
                d.e_wall, d.g_wall, self.d_prm, opt, a["wall_spring"], a["wall_touch"],
                d.gravity, self.gravity, a["force"], a["torque"], self.assign, d.no_loads)
        elif n:
            k.wall_forces[k.blocks(n), k.THREADS](
                n, a["x"], a["v"], a["omega"], a["radius"], a["mass"], a["material"], d.geo,
                d.e_wall, d.g_wall, self.d_prm, opt, a["wall_spring"], a["wall_touch"],
                d.tri_f, d.tri_i, d.verts, d.vert_off, d.vert_adj, d.mesh_motion, d.tri_off,
                d.tri_list, a["mesh_hist"], a["mesh_tag"], d.gravity, self.gravity,
                a["force"], a["torque"], self.assign, d.no_loads)


class CudaGravity(_OnDevice, Gravity):
    def run(self, state, ctx):
        d = state.device
        n = d.n_owned
        if n:
            k.body_force[k.blocks(n), k.THREADS](n, d.arrays["mass"], d.gravity,
                                                 d.arrays["force"], self.assign)


class CudaIntegrateFinal(_OnDevice, IntegrateFinal):
    def run(self, state, ctx):
        d = state.device
        if d.n_owned:
            self._launch(state, ctx, d.n_owned)

    def warm_device(self, state, ctx):
        self._launch(state, ctx, 0)

    @staticmethod
    def _launch(state, ctx, n):
        a = state.device.arrays
        k.verlet_final[k.blocks(n), k.THREADS](n, a["v"], a["omega"], a["force"], a["torque"],
                                               a["inv_mass"], a["inv_inertia"], state.dt,
                                               ctx.rotate)


class _DeviceScan:
    def device_scan(self, d, scan, n=None):
        """(largest guard code, largest overlap over the smaller radius) of the first n owned
        rows (all of them by default), by the guards' scan (a StateScan's bounds) on the
        device."""
        if not hasattr(self, "d_lo"):
            self.d_lo, self.d_hi = cuda.to_device(scan.lo), cuda.to_device(scan.hi)
            # no touch flags: the device scan measures every entry
            self.d_unflagged = cuda.to_device(np.zeros(0, dtype=np.int8))
        a, nl = d.arrays, d.neighbours
        n = d.n_owned if n is None else n
        d.guard_out.copy_to_device(d.zeros)
        k.guard_scan[k.blocks(n), k.THREADS](n, a["x"], a["v"], a["omega"], a["radius"],
                                             a["gid"], self.d_lo, self.d_hi, d.geo,
                                             nl.offsets, nl.nbr, nl.nbr_gid,
                                             self.d_unflagged, d.guard_out)
        return d.guard_out.copy_to_host(d.host_guard)


class CudaGuards(_OnDevice, _DeviceScan, Guards):
    """The guards' scan on the device; only on a failure is the state downloaded, so that the
    host guard can name the particle."""

    def run(self, state, ctx):
        d = state.device
        failure = None
        if d.n_owned:
            scan = self.scanner
            code, ratio = self.device_scan(d, scan)
            if code > 0 or not ratio <= scan.limit:
                d.download(state)
                failure = scan.failure(state, ctx)
        raise_agreed(ctx, failure)

    def warm_device(self, state, ctx):
        if state.device.neighbours is not None:
            self.device_scan(state.device, self.scanner, 0)


class CudaOutlets(Outlets):
    """On a GPU rank the device counts, every step, the rows an outlet takes (the CPU's row
    function); only at a step with some do the data cross to the host, where the CPU stage
    removes them and the rows that remain go back to the device."""

    device_aware = True

    def setup(self, state, ctx):
        Outlets.setup(self, state, ctx)
        put = cuda.to_device
        self.d_lo, self.d_hi = put(self.lo), put(self.hi)
        self.d_boxes, self.d_cylinders = put(self.boxes), put(self.cylinders)
        self.d_count = put(np.zeros(1, dtype=np.int64))
        self.h_count = np.zeros(1, dtype=np.int64)
        self.zero = np.zeros(1, dtype=np.int64)

    def run(self, state, ctx):
        d = state.device
        n = d.n_owned
        if n == 0:
            return
        if self._count(d, n) == 0:
            return
        host_current(state)
        Outlets.run(self, state, ctx)
        host_changed(state)

    def warm_device(self, state, ctx):
        self._count(state.device, 0)

    def _count(self, d, n) -> int:
        """How many of the first n owned rows an outlet takes (counted on the device)."""
        self.d_count.copy_to_device(self.zero)
        k.count_leaving[k.blocks(n), k.THREADS](n, d.arrays["x"], self.d_lo, self.d_hi,
                                                self.d_boxes, self.d_cylinders, self.d_count)
        return int(self.d_count.copy_to_host(self.h_count)[0])


class CudaThermo(_DeviceScan, Thermo):
    """A thermo line's terms computed on the device (kernels/cuda.py's thermo_rows, summed
    by a device reduction, and the guards' scan for the largest overlap), so that a line
    does not copy the state to the host: a whole download (about 1.6 kB per particle of a
    dense bed, with its neighbour list) made the default ten lines of a 500-step run of 4M
    particles on an H100 take 20 s of its 32 s. The energies are summed in another order
    than the CPU's (they agree to rounding); the contacts and the overlap are the same."""

    device_aware = True

    def local_terms(self, state, ctx):
        d = state.device
        if d is None or not d.device_dirty or d.neighbours is None:
            return Thermo.local_terms(self, state, ctx)
        n = d.n_owned
        if n == 0:
            return 0.0, 0.0, 0, 0.0
        t = self._terms(d, n)
        ke_t, ke_r, c = (float(_device_sum(t[r, :n])) for r in range(3))
        worst = float(self.device_scan(d, self.scan)[1])
        return ke_t, ke_r, int(round(c)), worst

    def warm_device(self, state, ctx):
        d = state.device
        if d.neighbours is not None:
            _device_sum(self._terms(d, 0)[0, :1])
            self.device_scan(d, self.scan, 0)

    def _terms(self, d, n):
        """The device rows of each particle's thermo terms, of the first n owned rows."""
        a, nl = d.arrays, d.neighbours
        if getattr(self, "d_terms", None) is None or self.d_terms.shape[1] < n:
            self.d_terms = cuda.device_array((3, int(n * 1.25) + 16), dtype=np.float64)
        t = self.d_terms
        k.thermo_rows[k.blocks(n), k.THREADS](n, a["mass"], a["radius"], a["x"], a["v"],
                                              a["omega"], a["gid"], nl.offsets, nl.nbr,
                                              nl.nbr_gid, t)
        return t


CUDA_STAGES = {cls.key: cls for cls in (
    CudaIntegrateFirst, CudaRebuildCheck, CudaPeriodicWrap, CudaContactSearch, CudaHistoryRemap,
    CudaContactForces, CudaWalls, CudaGravity, CudaIntegrateFinal, CudaGuards, CudaOutlets,
    CudaThermo)}
