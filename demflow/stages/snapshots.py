"""Output: HDF5 snapshots (id, x, v, omega, radius and per-snapshot totals) + XDMF, written
by the same two back ends as checkpoints (collective ``mpio`` slabs, or gathered to rank 0)."""

from __future__ import annotations

from ..diagnostics import totals
from ..pipeline import Periodic, Stage


class Snapshots(Stage):
    key = "snapshots"
    reads = ("gid", "x", "v", "omega", "radius")
    writes = ()

    @classmethod
    def needed(cls, scene, ctx):
        if scene.output.snapshots is None:
            return False, "no output.snapshots in the scene"
        c = scene.output.snapshots
        extra = "".join([f" with {', '.join(c.fields)}" if c.fields else "",
                         " and the contact network" if c.network else "",
                         "; VTK: vtk/*.vtp + snapshots.pvd" if c.vtk else ""])
        return True, f"every {c.every} steps -> snapshots.h5 + .xdmf{extra}"

    def __init__(self, every: int):
        self.trigger = Periodic(every)
        self.writer = None
        self.collective = False

    def setup(self, state, ctx):
        from ..io.slabs import backend
        from ..io.snapshots import SnapshotWriter

        cfg = ctx.scene.output.snapshots
        self.fields, self.network, self.vtk = list(cfg.fields), cfg.network, None
        self.want_vtk = cfg.vtk
        self.collective = backend(ctx) == "mpio"
        if ctx.rank == 0:
            ctx.out_dir.mkdir(parents=True, exist_ok=True)
        if self.collective:
            ctx.comm.Barrier()        # the folder exists before any rank opens the file
        if ctx.rank == 0 or self.collective:
            self.writer = SnapshotWriter(ctx.out_dir / "snapshots.h5", ctx.scene_text,
                                         from_step=state.step if ctx.resumed else None,
                                         comm=ctx.comm if self.collective else None)
            if self.writer.trimmed and ctx.echo is not None:
                ctx.echo(f"resumed at step {state.step:,}: {self.writer.trimmed} snapshot(s) "
                         f"from that step on are written anew")
            if ctx.walls.any:
                from ..scenes.wall_mesh import all_wall_triangles

                self.writer.walls(*all_wall_triangles(ctx.walls))
        if cfg.vtk and ctx.rank == 0:
            from ..io.vtk import VtkSeries

            self.vtk = VtkSeries(ctx.out_dir, resumed_at=state.step if ctx.resumed else None)

    def run(self, state, ctx):
        import numpy as np

        from ..diagnostics import contact_counts, contact_network, wall_loads

        p = state.particles
        n = p.n_owned
        sums = totals(state, ctx)
        load = wall_loads(state, ctx) if ctx.walls.any else None
        extra = {}
        for k in self.fields:
            extra[k] = contact_counts(state, ctx) if k == "contacts" else getattr(p, k)[:n]
        # positions in the domain whatever the rebuild schedule (periodic axes wrap only at
        # rebuilds)
        x = p.x[:n] if ctx.periodic is None else ctx.periodic.wrapped(p.x[:n])
        fields = [p.gid[:n], x, p.v[:n], p.omega[:n], p.radius[:n]] + list(extra.values())
        if self.network and ctx.ghosts is not None:
            # the ghosts' v and omega are those of the step's middle (the last exchange): the
            # network's forces take every partner's at the snapshot, as on one rank
            ctx.ghosts.refresh(p)
        network = contact_network(state, ctx) if self.network else None
        if network is not None and ctx.size > 1:     # every pair to rank 0, in id order
            parts = ctx.comm.gather(network, root=0)
            network = None if ctx.rank != 0 else tuple(
                np.concatenate([q[i] for q in parts]) for i in range(3))
        if network is not None:
            order = np.lexsort((network[0][:, 1], network[0][:, 0]))
            network = tuple(a[order] for a in network)
        elif self.network:           # the other ranks of a collective writer: no rows
            network = (np.zeros((0, 2), np.int64), np.zeros(0), np.zeros((0, 3)))
        names = list(extra)
        gathered = fields if ctx.size == 1 else None
        if ctx.size > 1 and (not self.collective or self.want_vtk):   # the same on every rank
            parts = ctx.comm.gather(fields, root=0)
            if ctx.rank == 0:
                gathered = [np.concatenate([q[k] for q in parts]) for k in range(len(fields))]
        rows = fields if self.collective else gathered
        wall_points = None
        if self.writer is not None and ctx.walls.moving:
            from ..scenes.wall_mesh import all_wall_triangles

            ctx.walls.pose(state.time)       # the walls where the particles are now
            wall_points = all_wall_triangles(ctx.walls)[0]
        if self.writer is not None:
            self.writer.write(state.step, state.time, *rows[:5], sums,
                              extra=dict(zip(names, rows[5:])), network=network,
                              wall_load=load, wall_names=ctx.walls.wall_names(),
                              wall_points=wall_points)
        if self.vtk is not None:
            self.vtk.write(state.step, state.time, *gathered[:5],
                           dict(zip(names, gathered[5:])), network)

    def teardown(self, state, ctx):
        # a collective (mpio) file is closed by every rank together: not after this rank's
        # own failure, which the abort hook ends (see RunContext.failed_here)
        if self.writer is not None and not (ctx.failed_here and self.writer.comm is not None):
            self.writer.close()
        if self.vtk is not None:
            self.vtk.close()
