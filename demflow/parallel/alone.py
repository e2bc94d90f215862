"""Steps run by the one rank that holds every particle, while the empty ranks sleep.

After ``fastest_alone: take`` (or a ``try`` that kept its rank) one rank holds every particle
and the others none. Each step would still make that rank wait for all of them: the rebuild
decision's reduction (which also agrees on a stop), and at every list build the ghost
rebuild's counts. On the hopper of ``tools/bench_hetero_hopper.py`` a GPU rank beside six
empty CPU ranks ran at 0.89-0.96 of its speed alone, these waits the largest part of the
difference; where the empty ranks share the working rank's cores, their polling in the
reductions costs it far more (``benchmarks/balance_flows.md``).

So, between two steps at which every rank has work to share -- a balancer check, a thermo
line, a snapshot, a checkpoint, a rerun frame, the run's last step -- the rank runs the
steps alone: every decision it takes there (rebuild, guards, outlet counts) is the one the
reduction would have given, the other ranks holding nothing. The empty ranks wait for it
asleep, not spinning in a collective, so they lend their cores. At the end it sends each of
them the step it reached and what changed meanwhile (the particles and mass the outlets
removed, the list builds, the particle-steps, the walls' pose at the last build), and every
rank runs the next step together. Which steps those are is known to every rank from the
stages' triggers alone, so every rank agrees on it without a message.

A signal to any rank ends the steps alone before the next step (an empty rank tells the
rank alone with a message; the next step, run by every rank, agrees on the stop as ever). A
failure on the rank alone reaches every rank: a guard's physics error is raised on every
rank alike (the failure checkpoint is written together), any other error releases the
others with an error of their own, so that no rank waits on a collective that its partner
never reaches. While alone, the rank's communicator is replaced by one that raises on any
call, so a collective there is an error, never a hang.
"""

from __future__ import annotations

import time
from types import SimpleNamespace

from .. import signals
from ..errors import DemflowError, PhysicsError

TAG_RELEASE = 7101       # rank alone -> each empty rank: the step reached and what changed
TAG_STOP = 7102          # an empty rank -> rank alone: a signal arrived here
POLL_S = 5e-4            # s an empty rank sleeps between looks for the release
MAX_SPAN = 10_000        # steps alone at most before a joint one (bounds the schedule's scan)

# stages whose runs need every rank (collectives or rank 0's output): the steps alone end
# before the next step at which any of them runs, found from its trigger
JOINT_STAGES = ("decide_repartition", "rcb_migrate", "thermo", "snapshots", "checkpoint",
                "rerun_log")
# stages with collectives that run at steps known only from the data: none of their scenes
# has steps alone
NEVER_ALONE = {"insert": "insertion places particles by a rule every rank takes part in",
               "periodic_wrap": "periodic images are exchanged through every rank"}


class RankAloneFailed(DemflowError):
    """The rank running steps alone failed with an error other than a guard's; the empty
    ranks end with this one (the failing rank prints its own)."""


class NoCollectiveAlone:
    """The communicator of a rank running steps alone: any call is a programming error (a
    stage that would wait for ranks that are asleep), raised at once instead of hanging."""

    def __init__(self, comm):
        self.rank, self.size = comm.rank, comm.size

    def __getattr__(self, name):
        raise RuntimeError(f"comm.{name} called by rank {self.rank} while it runs steps alone "
                           "(demflow.parallel.alone): a stage that needs every rank ran "
                           "between two joint steps")


class AloneSteps:
    """Decides after each step whether the next ones run on the rank that holds every
    particle alone, and runs them (that rank) or waits for them (the others)."""

    def __init__(self, pipeline, ctx):
        self.pipeline = pipeline
        self.usable, self.why = self.usable_in(pipeline, ctx)
        self.steps = 0             # steps run alone (the same count on every rank)
        self.spans = 0             # spans of steps alone
        self.waited = 0.0          # s this rank slept waiting for the rank alone

    @staticmethod
    def usable_in(pipeline, ctx) -> tuple[bool, str]:
        """Whether a run of this pipeline may run steps alone, and why (or why not)."""
        if ctx.size < 2 or "decide_repartition" not in pipeline:
            return False, "one rank"
        cfg = ctx.scene.parallel.repartition
        if not cfg.may_take:
            return False, "no rank is given every particle (fastest_alone: take or try)"
        if not cfg.alone_steps:
            return False, "parallel.repartition.alone_steps: false"
        if cfg.on_rebuild:
            return False, "on_rebuild checks the balance at every list build"
        for key, why in NEVER_ALONE.items():
            if key in pipeline:
                return False, why
        return True, "after fastest_alone gives one rank every particle"

    def after_step(self, state, ctx, progress=None) -> None:
        """Collective (every rank calls it after each step). Where one rank holds every
        particle and the next joint step is more than one step away, that rank runs the steps
        up to it alone and the others wait; returns with every rank at the same step."""
        if not self.usable or ctx.stop_requested:
            return
        solo = self.pipeline["decide_repartition"].solo
        if solo is None:
            return
        end = self.next_joint_step(state, ctx)
        if end <= state.step + 1:
            return
        # one gather per span: the rank taken alone holds every particle now (its move is
        # done), the same answer on every rank
        counts = ctx.comm.allgather(int(state.particles.n_owned))
        if counts[solo] != sum(counts):
            return
        if ctx.rank == solo:
            self._lead(state, ctx, end, progress)
        else:
            self._wait(state, ctx, solo)

    def next_joint_step(self, state, ctx) -> int:
        """The first step after this one at which a stage that needs every rank runs (its
        trigger asked at that step, no list build or repartition assumed; the balancer's
        checks from its schedule), or the run's last step; at most MAX_SPAN steps on."""
        decide = self.pipeline["decide_repartition"]
        stages = [s for s in self.pipeline.stages
                  if s.key in JOINT_STAGES and s.key != "decide_repartition"]
        last = min(ctx.last_step, state.step + MAX_SPAN)
        for step in range(state.step + 1, last):
            probe = SimpleNamespace(step=step, rebuild=False, repartition=False)
            if decide.checks_at(step, ctx.last_step):
                return step
            if any(s.trigger(probe, ctx) for s in stages):
                return step
        return last

    def _lead(self, state, ctx, end, progress) -> None:
        """The rank holding every particle: steps up to ``end`` - 1 alone, then the release."""
        from mpi4py import MPI

        comm = ctx.comm
        start, before = state.step, ctx.particle_steps
        failure = None
        ctx.comm, ctx.alone = NoCollectiveAlone(comm), True
        if ctx.ghosts is not None:
            ctx.ghosts.alone = True
        try:
            while state.step < end - 1:
                # a signal here, or one an empty rank reports: the next step is run by every
                # rank, and its rebuild check agrees on the stop
                if signals.requested() or comm.Iprobe(source=MPI.ANY_SOURCE, tag=TAG_STOP):
                    break
                self.pipeline.step(state, ctx)
                if progress is not None:
                    progress(state.step)
        except PhysicsError as exc:
            failure = ("physics", exc.fields)
            raise
        except BaseException as exc:
            failure = ("error", f"{type(exc).__name__}: {exc}")
            raise
        finally:
            ctx.comm, ctx.alone = comm, False
            if ctx.ghosts is not None:
                ctx.ghosts.alone = False
            self.steps += state.step - start
            self.spans += 1
            walls = ctx.walls
            release = {"step": state.step, "n_particles": ctx.n_particles,
                       "particle_steps": ctx.particle_steps - before,
                       "n_builds": state.n_builds, "flows": ctx.flows.as_dict(),
                       "walls_built": walls.built_time if walls.moving else None,
                       "failure": failure}
            requests = [comm.isend(release, dest=r, tag=TAG_RELEASE)
                        for r in range(ctx.size) if r != ctx.rank]
            MPI.Request.waitall(requests)
            while comm.Iprobe(source=MPI.ANY_SOURCE, tag=TAG_STOP):   # (read, not kept)
                comm.recv(source=MPI.ANY_SOURCE, tag=TAG_STOP)

    def _wait(self, state, ctx, solo) -> None:
        """An empty rank: asleep until the rank alone releases it; a signal meanwhile is
        passed on to that rank. Takes on the step and counters the release carries."""
        comm = ctx.comm
        t0 = time.perf_counter()
        request, told = comm.irecv(source=solo, tag=TAG_RELEASE), None
        while True:
            done, release = request.test()
            if done:
                break
            if told is None and signals.requested():
                told = comm.isend(True, dest=solo, tag=TAG_STOP)
            time.sleep(POLL_S)
        if told is not None:
            told.wait()
        waited = time.perf_counter() - t0
        self.waited += waited
        ctx.timers.add("alone_wait", waited)
        self.steps += release["step"] - state.step
        self.spans += 1
        state.step = release["step"]
        state.time = state.step * state.dt
        state.n_builds = release["n_builds"]
        ctx.n_particles = release["n_particles"]
        ctx.particle_steps += release["particle_steps"]
        flows = release["flows"]
        ctx.flows.next_gid, ctx.flows.inserted = flows["next_gid"], flows["inserted"]
        ctx.flows.removed, ctx.flows.removed_mass = flows["removed"], flows["removed_mass"]
        if release["walls_built"] is not None:
            # the rank alone built its list at this pose: the next rebuild check measures
            # the walls' motion from it on every rank alike
            ctx.walls.pose(release["walls_built"])
            ctx.walls.mark_built()
        failure = release["failure"]
        if failure is None:
            return
        kind, detail = failure
        if kind == "physics":
            raise PhysicsError(**dict(detail, collective=True))
        raise RankAloneFailed(f"rank {solo}, running steps alone, failed at step "
                              f"{state.step:,}: {detail}")

    def summary(self) -> dict:
        """For balance.json: the steps run alone and this rank's sleep."""
        return {"used": self.usable, "why": self.why, "steps": self.steps,
                "spans": self.spans, "waited_s": round(self.waited, 6)}
