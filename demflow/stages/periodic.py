"""Periodic boundaries in the step (:mod:`demflow.geometry.periodic`): the owned positions
wrapped into the domain at list rebuilds, before particles migrate and ghosts (the images
among them) are chosen. (The drift's rounding to the periodic quantum is integrate_first's.)"""

from __future__ import annotations

from ..pipeline import OnRebuild, Stage


def _periodic(scene, ctx):
    axes = scene.domain.periodic
    if not axes:
        return False, "no periodic axis (domain.periodic)"
    return True, "periodic along " + ", ".join(axes)


class PeriodicWrap(Stage):
    key = "periodic_wrap"
    reads = ("x",)
    writes = ("x",)
    trigger = OnRebuild()
    doc = "owned positions moved by whole periods into [lo, lo + L) (exact)"

    @classmethod
    def needed(cls, scene, ctx):
        return _periodic(scene, ctx)

    def warm(self, state, ctx):
        ctx.periodic.wrap(state.particles.x, 0)

    def run(self, state, ctx):
        ctx.periodic.wrap(state.particles.x, state.particles.n_owned)
