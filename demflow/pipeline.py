"""The step skeleton: stage objects, triggers and the pipeline that runs them.

One step, in the order of the published method (velocity Verlet split around the forces)::

    integrate_first     kernel 5a  v += F/m dt/2, x += v dt, omega += T/I dt/2
    insert              (insertion sources) new spheres placed; forces a rebuild
    outlets             (outlets) particles past open faces or in regions go; forces a rebuild
    rebuild_check       has any particle moved more than skin/2 since the last build?
    measure_load        (MPI) per-rank kernel time since the last decision
    decide_repartition  (MPI) lambda > threshold, skin used up or fixed period -> rebuild
    outlet_count        (outlets, rebuild steps) the removed particles counted over ranks
    periodic_wrap       (periodic, rebuild steps) positions wrapped into the domain
    rcb_migrate         (MPI, rebuild steps) weighted RCB cuts; particles + history migrate
    ghost_exchange      (MPI or periodic) positions and velocities of ghosts and images
    contact_search      kernel 1 (rebuild steps) cell grid -> CSR neighbour list
    history_remap       kernel 2 (rebuild steps) old springs -> new list, by partner id
    contact_forces      kernel 3 contact forces and moments
    walls               kernel 4a planar walls
    gravity             kernel 4b body force
    integrate_final     kernel 5b v += F/m dt/2, omega += T/I dt/2
    emulated_slowdown   (MPI test aid) slowed ranks wait in proportion to their kernel time
    guards              every few steps: non-finite state, particles out, runaway overlaps
    thermo              every N steps: a line of energies, contacts, overlap, rate (log.txt)
    snapshots           output (checkpoints and the rerun log have their own stages)

Before the first step, :meth:`Pipeline.prime` builds the neighbour list and evaluates the
forces once without advancing the contact history (as LAMMPS' ``Verlet::setup``).

A stage is a small class with a ``key``, the state fields it ``reads`` and ``writes``, a
``needed(scene, ctx)`` predicate that says whether and why the scene requires it, a
``trigger`` that says when it runs, and ``setup``, ``run``, ``teardown``. Each stage's time
is recorded in the timer bucket of its key.
"""

from __future__ import annotations

import contextlib
import time
from typing import Callable

from . import compile_clock, signals

# every key of the step skeleton, in order; MPI, checkpoint and rerun stages take their place here
STEP_ORDER = (
    "integrate_first", "insert", "outlets", "rebuild_check", "measure_load",
    "decide_repartition", "outlet_count", "periodic_wrap", "rcb_migrate", "ghost_exchange", "contact_search", "history_remap", "contact_forces", "walls", "gravity",
    "integrate_final", "emulated_slowdown", "guards", "thermo", "snapshots", "checkpoint",
    "rerun_log",
)

# the stages that write files: an OSError of theirs (a full disk, a folder made read-only)
# becomes an OutputError naming the folder (status 4)
OUTPUT_STAGES = ("snapshots", "checkpoint", "rerun_log")

# the stages that make up the force evaluation, re-run by prime()
FORCE_KEYS = ("ghost_exchange", "contact_search", "history_remap", "contact_forces", "walls",
              "gravity")


class Trigger:
    """When a stage runs. ``__call__(state, ctx) -> bool``."""

    def __call__(self, state, ctx) -> bool:  # pragma: no cover - interface
        raise NotImplementedError


class EveryStep(Trigger):
    def __call__(self, state, ctx):
        return True

    def __repr__(self):
        return "every step"


class OnRebuild(Trigger):
    """Steps on which the neighbour list is rebuilt."""

    def __call__(self, state, ctx):
        return state.rebuild

    def __repr__(self):
        return "on rebuild"


class Periodic(Trigger):
    """Every ``period`` steps, and on the last step of the run."""

    def __init__(self, period: int):
        self.period = period

    def __call__(self, state, ctx):
        return state.step % self.period == 0 or state.step == ctx.last_step

    def __repr__(self):
        return f"every {self.period} steps and at the end"


class Stage:
    """Base of all stages. Subclasses set ``key``, ``reads``, ``writes`` and ``trigger``."""

    key: str = ""
    reads: tuple[str, ...] = ()
    writes: tuple[str, ...] = ()
    trigger: Trigger = EveryStep()
    doc: str = ""

    @classmethod
    def needed(cls, scene, ctx) -> tuple[bool, str]:
        """Whether the scene requires this stage, and why (for ``demflow describe``)."""
        return True, "always"

    def setup(self, state, ctx) -> None:
        pass

    def warm(self, state, ctx) -> None:
        """Compile the kernels that this stage calls without changing the state (kernels run
        on no rows), so that compilation lands in the set-up rather than in the timed loop.
        Stages whose kernels the priming force evaluation runs need not."""

    def warm_device(self, state, ctx) -> None:
        """:meth:`warm` on a GPU rank: launch this stage's device kernels on no rows (on a
        GPU, numba compiles a kernel at its first launch: without this the first step, the
        first guard scan and the first thermo line would carry seconds of compilation)."""

    def run(self, state, ctx) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def teardown(self, state, ctx) -> None:
        pass

    def __repr__(self):
        return f"<stage {self.key}>"


@contextlib.contextmanager
def _output_errors(stage, ctx):
    """An output stage's OSError as an OutputError that names the folder and the reason."""
    if stage.key not in OUTPUT_STAGES:
        yield
        return
    try:
        yield
    except OSError as exc:
        from .errors import OutputError

        raise OutputError.from_os(f"write the {stage.key} output in", ctx.out_dir,
                                  exc) from None


class DataFlowError(RuntimeError):
    pass


def check_data_flow(stages, initial_fields) -> None:
    """Fail early if a stage reads a field that neither the initial state nor a stage writes."""
    written = set(initial_fields)
    for s in stages:
        written.update(s.writes)
    for s in stages:
        missing = [f for f in s.reads if f not in written]
        if missing:
            raise DataFlowError(f"stage '{s.key}' reads {', '.join(missing)}, which no stage "
                                f"writes and the initial state does not hold")


class Pipeline:
    """An ordered list of stages; runs the step skeleton."""

    def __init__(self, stages, initial_fields=()):
        self.stages = list(stages)
        keys = [s.key for s in self.stages]
        if len(set(keys)) != len(keys):
            raise DataFlowError(f"duplicate stage keys in {keys}")
        check_data_flow(self.stages, initial_fields)
        # under MPI the rebuild check's reduction also agrees on a stop (see step)
        self.stop_in_rebuild_check = "rebuild_check" in keys
        self.alone = None       # demflow.parallel.alone.AloneSteps, set up under MPI

    def __getitem__(self, key):
        for s in self.stages:
            if s.key == key:
                return s
        raise KeyError(key)

    def __contains__(self, key):
        return any(s.key == key for s in self.stages)

    def replace(self, stage) -> None:
        """Put ``stage`` in the place of the stage with the same key."""
        for i, s in enumerate(self.stages):
            if s.key == stage.key:
                self.stages[i] = stage
                return
        raise KeyError(f"no stage '{stage.key}' to replace")

    @property
    def keys(self):
        return [s.key for s in self.stages]

    def setup(self, state, ctx) -> None:
        for s in self.stages:
            with _output_errors(s, ctx):
                s.setup(state, ctx)
        if ctx.size > 1:
            from .parallel.alone import AloneSteps

            self.alone = AloneSteps(self, ctx)

    def prime(self, state, ctx, forces: bool = True) -> None:
        """Build the neighbour list and evaluate the forces at the initial state. A resumed
        run keeps the forces of its checkpoint (``forces=False``)."""
        ctx.priming = True
        keys = FORCE_KEYS if forces else ("ghost_exchange", "contact_search", "history_remap")
        try:
            state.rebuild = True
            with ctx.timers.time("setup"):
                compiling = compile_clock.clock()
                for s in self.stages:
                    if s.key in keys:
                        t0, c0 = time.perf_counter(), time.process_time()
                        k0 = compiling.seconds
                        self.run_stage(s, state, ctx)
                        if state.device is not None:    # its kernels' time, not the launches'
                            state.device.synchronize()
                            state.device.check_status()
                        # the balancer weighs a repartition's cost by these seconds before
                        # the first repartition: a first call's compilation (a fresh cache)
                        # is no part of what a repartition costs, and would delay the first
                        # one by tens of seconds' worth of imbalance
                        k = compiling.seconds - k0
                        ctx.prime_seconds[s.key] = max(time.perf_counter() - t0 - k, 0.0)
                        ctx.prime_cpu_seconds[s.key] = max(time.process_time() - c0 - k, 0.0)
                for s in self.stages:
                    if state.device is None:
                        s.warm(state, ctx)
                    else:
                        s.warm_device(state, ctx)
        finally:
            ctx.priming = False
            state.rebuild = False

    def step(self, state, ctx) -> None:
        """Advance one step. The step counter moves before the stages run, so that output
        stages see the state at the end of the step they belong to."""
        state.step += 1
        state.time = state.step * state.dt
        ctx.stop_requested = signals.requested()
        timers = ctx.timers
        wall, cpu = time.perf_counter, time.process_time
        if ctx.size > 1:     # a collective decision: a signal to any rank stops every rank
            if self.stop_in_rebuild_check or ctx.alone:
                # agreed in the rebuild check's reduction, before any stage reads it (one
                # collective a step fewer: each is a wait for every rank); a rank running
                # steps alone leaves it pending: they end at a signal, and the next step,
                # run by every rank, agrees on it
                ctx.stop_pending, ctx.stop_requested = ctx.stop_requested, False
            else:
                from mpi4py import MPI

                t0 = wall()
                ctx.stop_requested = ctx.comm.allreduce(ctx.stop_requested, op=MPI.LOR)
                # its own bucket: the wait for the slowest rank's previous step lands here
                timers.add("stop_check", wall() - t0)
        # a GPU rank's device stages are timed on the device (see demflow.stage_clock): they
        # end without a synchronisation, so the device's queue stays full across them
        clock = state.device.clock if state.device is not None else None
        compiling = compile_clock.clock()
        for s in self.stages:
            if s.trigger(state, ctx):
                t0, c0 = wall(), cpu()
                if clock is not None and getattr(s, "on_device", False):
                    clock.start(s.key)
                    self.run_stage(s, state, ctx)
                    clock.stop(s.key, cpu() - c0)
                else:
                    k0 = compiling.seconds
                    self.run_stage(s, state, ctx)
                    dt, dc = wall() - t0, cpu() - c0
                    k = compiling.seconds - k0
                    if k:       # numba compiled inside the stage: not the stage's work
                        timers.add(compile_clock.BUCKET, k, k)
                        dt, dc = max(dt - k, 0.0), max(dc - k, 0.0)
                    timers.add(s.key, dt, dc)
        if clock is not None:
            clock.settle(timers)
            state.device.check_status()     # (the settle has waited for the status copy)
        ctx.particle_steps += ctx.n_particles

    @staticmethod
    def run_stage(s, state, ctx) -> None:
        """Run one stage; with a device, move data to the side the stage runs on first."""
        device = state.device
        with _output_errors(s, ctx):
            if device is None:
                s.run(state, ctx)
                return
            device.before(s, state)
            s.run(state, ctx)
            device.after(s, state)

    def run(self, state, ctx, n_steps: int, progress: Callable[[int], None] | None = None) -> None:
        ctx.last_step = state.step + n_steps
        compiled = compile_clock.clock().kernels
        mark = len(compiled)
        t0 = time.perf_counter()
        try:
            while state.step < ctx.last_step:
                self.step(state, ctx)
                if progress is not None:
                    progress(state.step)
                if ctx.stop_requested:   # a signal: the checkpoint stage (if any) has written
                    break
                if self.alone is not None:   # MPI: steps alone on a rank holding everything
                    self.alone.after_step(state, ctx, progress)
        finally:
            # the kernels that numba compiled inside the loop, for the run's summary
            ctx.loop_compiled.extend(compiled[mark:])
        ctx.timers.add("loop", time.perf_counter() - t0)
        self.sync_host(state)

    @staticmethod
    def sync_host(state) -> None:
        """Make the host arrays current (after a run on a device)."""
        if state.device is not None and state.device.device_dirty:
            state.device.download(state)

    def teardown(self, state, ctx) -> None:
        """Tear every stage down, even when one fails (its error is raised at the end)."""
        first = None
        for s in self.stages:
            try:
                with _output_errors(s, ctx):
                    s.teardown(state, ctx)
            except Exception as exc:
                first = first or exc
        if first is not None:
            raise first
