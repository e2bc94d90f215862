"""Output: checkpoints every N steps, at the end of the run, and when SIGINT or SIGTERM
arrives (the signal is noted, every rank agrees at the next step boundary, the checkpoint is
written and the run stops). See :mod:`demflow.io.checkpoint` for the file."""

from __future__ import annotations

from pathlib import Path

from ..pipeline import Stage, Trigger


class CheckpointDue(Trigger):
    def __init__(self, every: int):
        self.every = every

    def __call__(self, state, ctx):
        return (ctx.stop_requested or state.step == ctx.last_step
                or (self.every > 0 and state.step % self.every == 0))

    def __repr__(self):
        return (f"every {self.every} steps, " if self.every else "") + "at the end, on SIGINT/SIGTERM"


class Checkpoint(Stage):
    key = "checkpoint"
    reads = ("gid", "x", "v", "omega", "force", "torque", "neighbours")
    writes = ()

    @classmethod
    def needed(cls, scene, ctx):
        c = scene.output.checkpoints
        if c is None:
            return False, "no output.checkpoints in the scene"
        return True, (f"every {c.every} steps, at the end and on SIGINT/SIGTERM -> ckpt/, keep "
                      f"the last {c.keep}")

    def __init__(self, every: int, keep: int):
        self.trigger = CheckpointDue(every)
        self.keep = keep
        self.written = []

    def setup(self, state, ctx):
        from ..io.run_folder import run_checkpoints

        self.folder = ctx.out_dir / "ckpt"
        # only this run's checkpoints are ever pruned: those it wrote before it was resumed,
        # then the new ones (another run's files in the folder are never touched)
        self.written = run_checkpoints(self.folder, ctx.run_id) if (
            ctx.rank == 0 and ctx.resumed and ctx.run_id) else []

    def run(self, state, ctx):
        from ..io.checkpoint import prune, write_checkpoint

        path = write_checkpoint(self.folder / f"step_{state.step:010d}.h5", state, ctx)
        if path is not None:
            if path in self.written:
                self.written.remove(path)
            before = set(self.written)
            self.written = prune(self.written + [path], self.keep)
            origin = getattr(ctx, "resumed_from", None)
            dropped = {Path(p).resolve() for p in before - set(self.written)}
            if origin is not None and origin in dropped and ctx.echo:
                ctx.echo(f"checkpoints.keep = {self.keep}: {origin.name}, which this run "
                         f"resumed from, was pruned")
