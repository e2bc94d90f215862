"""Output: the rerun recording ``run.rrd`` and ``timings.h5`` (DESIGN section 7).

Every ``output.rerun.every`` steps (and at the end): the decimated particles, each rank's
timings per stage, load, weight, counts, communication and wait time, and the global
imbalance, kinetic energy and contact count, the force and torque on each wall (with the
recording), the moving walls in their pose; at each repartition the RCB boxes.

All ranks share one recording id. The per-rank numbers (a few floats) are always gathered to
rank 0. The particles either travel to rank 0 as well (``ranks: gather``), or each rank
writes its own file, which rank 0 merges into ``run.rrd`` at the end (``ranks: merge``);
``tools/bench_rerun.py`` measures the two.
"""

from __future__ import annotations

import numpy as np

from ..diagnostics import pair_contacts, translational_energy, wall_loads
from ..io.rerun_log import COMM_STAGES, WAIT_STAGES
from ..pipeline import Stage, Trigger


LOAD_LABELS = ("force_x", "force_y", "force_z", "torque_x", "torque_y", "torque_z")


class EveryOrRepartition(Trigger):
    def __init__(self, every):
        self.every = every

    def __call__(self, state, ctx):
        return (state.step % self.every == 0 or state.step == ctx.last_step
                or getattr(state, "repartition", False))

    def __repr__(self):
        return f"every {self.every} steps, at repartitions and at the end"


class RerunLog(Stage):
    key = "rerun_log"
    reads = ("gid", "x", "v", "radius")
    writes = ()

    @classmethod
    def needed(cls, scene, ctx):
        r = scene.output.rerun
        if r is None:
            return False, "no output.rerun in the scene"
        return True, (f"every {r.every} steps -> run.rrd ({r.points:,} points at most, "
                      f"coloured by {r.colour}) + timings.h5")

    def __init__(self, every: int):
        self.trigger = EveryOrRepartition(every)
        self.rec = None
        self.timing = None

    def setup(self, state, ctx):
        import uuid

        from ..io.rerun_log import RerunRecording

        cfg = ctx.scene.output.rerun
        self.cfg = cfg
        self.record = cfg.recording
        if not self.record:
            # the timings read no particle data: a GPU rank keeps its state on the device
            self.reads = ()
        self.merge = cfg.ranks == "merge" and ctx.size > 1 and self.record
        rid = str(uuid.uuid4()) if ctx.rank == 0 else None
        if ctx.size > 1:
            rid = ctx.comm.bcast(rid, root=0)
        out = ctx.out_dir
        if ctx.rank == 0:
            out.mkdir(parents=True, exist_ok=True)
        if ctx.size > 1:
            ctx.comm.Barrier()
        self.path = out / "run.rrd"
        self.part = out / f"run.rank{ctx.rank}.rrd" if self.merge else self.path
        if self.record and (ctx.rank == 0 or self.merge):
            self.rec = RerunRecording(self.part, rid, ranks=ctx.size)
        self.n_total = int(ctx.n_particles)
        self.last = {}        # timer totals at the last log
        self.last_step = state.step
        self.logged_boxes = False
        if ctx.rank == 0 and self.record:
            self.rec.at(state.step, state.time)
            self._walls(ctx, static=True)
            self.stage_keys = None
            self.timing = None
        self.v_max = None
        self.stage_keys = None
        self.timing = None

    # -- what each rank contributes -------------------------------------------------------------
    def _rank_row(self, state, ctx):
        t = ctx.timers.seconds
        steps = max(state.step - self.last_step, 1)
        per = {k: (v - self.last.get(k, 0.0)) / steps for k, v in t.items()
               if k not in ("setup", "loop")}
        self.last = dict(t)
        self.last_step = state.step
        p = state.particles
        n = p.n_owned
        # the energy and contact series belong to the recording; timings.h5 holds neither
        ke = translational_energy(p) if self.record else 0.0
        contacts = pair_contacts(state) if self.record else 0
        comm = sum(per.get(k, 0.0) for k in COMM_STAGES)
        wait = sum(per.get(k, 0.0) for k in WAIT_STAGES)
        return {"stages": per, "load": float(ctx.load), "owned": n, "ghosts": int(p.n_ghost),
                "comm": comm, "wait": wait, "ke": ke, "contacts": contacts}

    def _points(self, state, ctx):
        from ..io.rerun_log import PALETTE, speed_colours

        p = state.particles
        n = p.n_owned
        keep = _keep(p.gid[:n], self.n_total, self.cfg.points)
        x = p.x[:n][keep].astype(np.float32)
        r = p.radius[:n][keep].astype(np.float32)
        if self.cfg.colour == "rank":
            c = np.repeat(PALETTE[ctx.rank % len(PALETTE)][None, :], x.shape[0], axis=0)
        else:
            speed = np.linalg.norm(p.v[:n][keep].astype(np.float64), axis=1)
            if self.v_max is None:      # one colour scale for the whole run, set collectively
                v = float(np.linalg.norm(p.v[:n].astype(np.float64), axis=1).max()) if n else 0.0
                self.v_max = ctx.comm.allreduce(v, op=_max()) if ctx.size > 1 else v
                self.v_max = self.v_max or 1.0
            c = speed_colours(speed, self.v_max)
        return x, r, c

    def run(self, state, ctx):
        row = self._rank_row(state, ctx)
        if not self.record:
            rows = ctx.comm.gather(row, root=0) if ctx.size > 1 else [row]
            if ctx.rank == 0:
                self._timings(state, ctx, rows)
            return
        pts = self._points(state, ctx)
        # collective: every rank takes part in the sum
        load = wall_loads(state, ctx) if ctx.walls.any else None
        if ctx.size > 1:
            rows = ctx.comm.gather(row, root=0)
            if self.merge:
                self.rec.at(state.step, state.time)
                self.rec.points("world/particles", *pts)
            else:
                pts_all = ctx.comm.gather(pts, root=0)
        else:
            rows, pts_all = [row], [pts]
        if ctx.rank != 0:
            return
        rec = self.rec
        rec.at(state.step, state.time)
        if not self.merge:
            x = np.concatenate([q[0] for q in pts_all])
            r = np.concatenate([q[1] for q in pts_all])
            c = np.concatenate([q[2] for q in pts_all])
            rec.points("world/particles", x, r, c)
        if ctx.boxes is not None and (getattr(state, "repartition", False) or not self.logged_boxes):
            rec.boxes(np.asarray(ctx.boxes), range(ctx.size))
            self.logged_boxes = True
        weights = self._timings(state, ctx, rows, load)
        if ctx.walls.moving:
            ctx.walls.pose(state.time)       # the walls where the particles are now
            self._walls(ctx, static=False)
        if load is not None:
            from ..io.rerun_log import entity_name

            for name, row in zip(ctx.walls.wall_names(), load):
                for label, value in zip(LOAD_LABELS, row):
                    rec.scalar(f"walls/{entity_name(name)}/{label}", value)
        for r, rw in enumerate(rows):
            for k in self.stage_keys:
                rec.scalar(f"timing/rank{r}/{k}", rw["stages"].get(k, 0.0))
            rec.scalar(f"balance/load/rank{r}", rw["load"])
            rec.scalar(f"balance/weight/rank{r}", weights[r])
            rec.scalar(f"comm/communication/rank{r}", rw["comm"])
            rec.scalar(f"comm/wait/rank{r}", rw["wait"])
            rec.scalar(f"counts/owned/rank{r}", rw["owned"])
            rec.scalar(f"counts/ghosts/rank{r}", rw["ghosts"])
        rec.scalar("balance/lambda", ctx.lam)
        rec.scalar("global/kinetic_energy", sum(rw["ke"] for rw in rows))
        rec.scalar("global/contacts", sum(rw["contacts"] for rw in rows))

    def _walls(self, ctx, static: bool) -> None:
        from ..scenes.wall_mesh import wall_surfaces

        s = ctx.scene
        self.rec.walls(s.domain.lo, s.domain.hi, s.walls.box, wall_surfaces(ctx.walls), static)

    def _timings(self, state, ctx, rows, load=None):
        """Rank 0: one row of timings.h5 (with the walls' loads where the recording has
        them); returns the weights it wrote."""
        if self.timing is None:
            from ..io.rerun_log import TimingFile

            # every stage of the pipeline, whether or not it has run yet
            self.stage_keys = [k for k in ctx.stage_keys if k != self.key]
            self.timing = TimingFile(ctx.out_dir / "timings.h5", ctx.size, self.stage_keys,
                                     ctx.scene.name)
            if ctx.walls.any:
                self.timing.f.attrs["walls"] = ctx.walls.wall_names()
        weights = ctx.weights if ctx.weights is not None else np.ones(1)
        table = {f"stage/{k}": [rw["stages"].get(k, 0.0) for rw in rows] for k in self.stage_keys}
        table.update({"load": [rw["load"] for rw in rows], "weight": list(weights),
                      "owned": [rw["owned"] for rw in rows],
                      "ghosts": [rw["ghosts"] for rw in rows],
                      "communication": [rw["comm"] for rw in rows],
                      "wait": [rw["wait"] for rw in rows]})
        whole = {} if load is None else {"wall_load": load}
        flows = ctx.flows.totals(ctx.scene) if ctx.flows is not None else {}
        if flows:       # the columns of timing_units("flows"), 0 where the scene has none
            whole["flows"] = np.array([flows.get(k, 0) for k in ("inserted", "inserted_mass",
                                                                 "removed", "removed_mass")],
                                      dtype=float)
        self.timing.append(state.step, state.time, ctx.lam, table, whole or None)
        return weights

    def teardown(self, state, ctx):
        if self.rec is not None:
            self.rec.close()
        if self.timing is not None:
            self.timing.close()
        if self.merge and not ctx.failed_here:   # (a rank's own failure: no collective)
            ctx.comm.Barrier()      # every part is complete
            if ctx.rank == 0:
                from ..io.rerun_log import merge

                merge([ctx.out_dir / f"run.rank{r}.rrd" for r in range(ctx.size)], self.path)


def _keep(gid, n_total, budget):
    from ..io.rerun_log import keep_mask

    return keep_mask(gid, n_total, budget)


def _max():
    from mpi4py import MPI

    return MPI.MAX
