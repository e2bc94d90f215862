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
        return True, f"every {scene.output.snapshots.every} steps -> snapshots.h5 + .xdmf"

    def __init__(self, every: int):
        self.trigger = Periodic(every)
        self.writer = None
        self.collective = False

    def setup(self, state, ctx):
        from ..io.slabs import backend
        from ..io.snapshots import SnapshotWriter

        self.collective = backend(ctx) == "mpio"
        if ctx.rank == 0:
            ctx.out_dir.mkdir(parents=True, exist_ok=True)
        if self.collective:
            ctx.comm.Barrier()        # the folder exists before any rank opens the file
        if ctx.rank == 0 or self.collective:
            self.writer = SnapshotWriter(ctx.out_dir / "snapshots.h5", ctx.scene_text,
                                         from_step=state.step if ctx.resumed else None,
                                         comm=ctx.comm if self.collective else None)

    def run(self, state, ctx):
        import numpy as np

        p = state.particles
        n = p.n_owned
        sums = totals(state, ctx)
        fields = [p.gid[:n], p.x[:n], p.v[:n], p.omega[:n], p.radius[:n]]
        if ctx.size > 1 and not self.collective:      # gathered to rank 0
            gathered = ctx.comm.gather(fields, root=0)
            if ctx.rank != 0:
                return
            fields = [np.concatenate([g[k] for g in gathered]) for k in range(5)]
        self.writer.write(state.step, state.time, *fields, sums)

    def teardown(self, state, ctx):
        if self.writer is not None:
            self.writer.close()
