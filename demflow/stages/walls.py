"""Kernel 4: planar walls (the contact law with the wall as an infinite sphere) and gravity.

The wall law runs only for the rows that the list build found within r + skin of a wall
(``NeighbourList.wall_rows``): no other particle can reach a wall before the next build.
Gravity then follows for every row, so a particle's force sums contacts, walls, then m g.
"""

from __future__ import annotations

import numpy as np

from ..kernels import cpu
from ..pipeline import Stage


class Walls(Stage):
    key = "walls"
    reads = ("x", "v", "omega", "radius", "mass", "material")
    writes = ("force", "torque", "wall_spring")

    @classmethod
    def needed(cls, scene, ctx):
        n = ctx["n_walls"]
        if n == 0:
            return False, "no walls in the scene"
        return True, (f"{n} planar wall(s)" + (", rigid" if scene.walls.material is None
                                                else f", material {scene.walls.material}")
                      + (", and gravity" if any(scene.gravity) else ""))

    def setup(self, state, ctx):
        self.prm = ctx.tables.prm.copy()
        self.opt = ctx.tables.opt.copy()
        self.opt_setup = self.opt.copy()
        self.opt_setup[cpu.O_UPDATE] = 0
        self.assign = ctx.assigning_force_stage == self.key
        self.g = np.asarray(ctx.gravity, dtype=np.float64)
        self.gravity = bool(np.any(self.g != 0.0))
        self.all_rows = np.zeros(0, dtype=np.int32)

    def run(self, state, ctx):
        p = state.particles
        n = p.n_owned
        t = ctx.tables
        nl = state.neighbours
        if nl is not None and nl.wall_rows is not None and nl.n_rows == n:
            rows = nl.wall_rows
        else:       # no CPU list build (a single particle): every row tests every wall
            if self.all_rows.shape[0] != n:
                self.all_rows = np.arange(n, dtype=np.int32)
            rows = self.all_rows
        if self.assign:
            p.force[:n] = 0.0
            p.torque[:n] = 0.0
        cpu.wall_forces(rows.shape[0], rows, p.x, p.v, p.omega, p.radius, p.mass, p.material,
                        ctx.wall_points, ctx.wall_normals, t.e_wall, t.g_wall, self.prm,
                        self.opt_setup if ctx.priming else self.opt, p.wall_spring, p.wall_touch,
                        p.force, p.torque)
        if self.gravity:
            cpu.body_force(n, p.mass, self.g, p.force, False)


class Gravity(Stage):
    key = "gravity"
    reads = ("mass",)
    writes = ("force",)
    doc = "F += m g"

    @classmethod
    def needed(cls, scene, ctx):
        if not any(scene.gravity):
            return False, "gravity is zero"
        if ctx["n_walls"] > 0:
            return False, f"g = {list(scene.gravity)} m/s^2, added by the walls stage"
        return True, f"g = {list(scene.gravity)} m/s^2"

    def setup(self, state, ctx):
        self.g = np.asarray(ctx.gravity, dtype=np.float64)
        self.assign = ctx.assigning_force_stage == self.key

    def run(self, state, ctx):
        p = state.particles
        cpu.body_force(p.n_owned, p.mass, self.g, p.force, self.assign)
