"""The ``demflow`` command line. Physics lives in the YAML scene; run control in flags.

Heavy imports (numba, h5py) happen inside the commands so that ``--help`` is instant.
"""

from __future__ import annotations

import os
import sys
import time

import click

from . import __version__
from .errors import DemflowError, PhysicsError


def _fail(exc: DemflowError):
    _echo_error(str(exc))
    sys.exit(exc.exit_status)


def _load(path):
    from .config import load_scene

    scene, text = load_scene(path)
    return scene, text


# how long the launcher's other ranks wait for its first to print a refusal, s
_REFUSAL_WAIT_S = 20.0


def _world():
    """COMM_WORLD when started under mpiexec with more than one rank, else None. A launcher
    of another MPI is refused (status 2) before MPI_Init where it would abort, else as soon
    as the world is seen to hold one rank where the launcher started several."""
    import mpi4py

    from .parallel import launcher

    try:
        if "mpi4py.MPI" not in sys.modules:
            mpi4py.rc.initialize = False      # MPI_Init of the wrong family aborts
            mpi4py.rc.finalize = True
            from mpi4py import MPI

            launcher.check_before_init(MPI)
            MPI.Init_thread(MPI.THREAD_MULTIPLE)
        from mpi4py import MPI

        comm = MPI.COMM_WORLD
        launcher.check_after_init(comm, MPI)
    except DemflowError as exc:
        # every process of the launch sees the same: the first of the launcher's ranks says it.
        # The others wait, so that none ends first and has the launcher kill the first before
        # its message is out; the launcher ends them when the first exits.
        if os.environ.get("OMPI_COMM_WORLD_RANK", os.environ.get("PMI_RANK", "0")) == "0":
            _echo_error(str(exc))
            sys.stderr.flush()
        else:
            time.sleep(_REFUSAL_WAIT_S)
        sys.exit(exc.exit_status)
    if comm.size == 1:
        return None
    from .parallel.comm import install_abort_hook

    install_abort_hook(comm)
    return comm


def _rank_threads(scene, threads, comm):
    """(threads of this rank, where the number came from)."""
    if threads is None and scene.parallel.threads is not None and comm is not None:
        if len(scene.parallel.threads) != comm.size:
            from .errors import ConfigError

            raise ConfigError(f"in key 'parallel.threads': expected {comm.size} entries (one "
                              f"per rank), got {len(scene.parallel.threads)}")
        return scene.parallel.threads[comm.rank], f"key 'parallel.threads[{comm.rank}]'"
    return threads, "--threads"


def _check_rank_weights(scene, comm):
    """``parallel.weights`` gives one weight per rank of this run."""
    w = scene.parallel.weights
    if w is not None and comm is not None and len(w) != comm.size:
        from .errors import ConfigError

        raise ConfigError(f"in key 'parallel.weights': expected {comm.size} entries (one per "
                          f"rank), got {len(w)}")


def _set_threads(threads, source="--threads"):
    if threads is None:
        return
    import numba

    from .errors import ConfigError

    limit = numba.config.NUMBA_NUM_THREADS
    if threads < 1 or threads > limit:
        raise ConfigError(f"in {source}: expected 1 .. {limit} threads (NUMBA_NUM_THREADS, "
                          f"the cores numba sees), got {threads}")
    numba.set_num_threads(threads)


def _agree(comm, fn):
    """Run ``fn`` (which holds no collective call) on every rank; if it fails on any rank,
    every rank learns it and all exit together with the failing rank's status, rank 0
    printing that rank's message: an error seen by one rank alone never leaves the others
    waiting. Returns fn's result."""
    import traceback

    try:
        result, failure = fn(), None
    except DemflowError as exc:
        result, failure = None, (exc.exit_status, str(exc))
    except Exception as exc:
        if comm is None:
            raise
        result, failure = None, (1, "unhandled exception:\n" + "".join(
            traceback.format_exception(type(exc), exc, exc.__traceback__)).rstrip())
    failures = [failure] if comm is None else comm.allgather(failure)
    bad = [(r, f) for r, f in enumerate(failures) if f is not None]
    if not bad:
        return result
    first_rank, (status, message) = bad[0]
    everywhere = len(bad) == len(failures) and all(f == bad[0][1] for _, f in bad)
    if comm is None or comm.rank == 0:
        where = "" if everywhere or comm is None else f" on rank {first_rank}"
        _echo_error(message, where)
    sys.exit(status)


def _echo_error(message: str, where: str = "") -> None:
    head = f"demflow: error{where}:"
    click.echo(f"{head} {message}" if "\n" not in message else
               f"{head}\n  " + message.replace("\n", "\n  "), err=True)


class Progress:
    """A one-line progress bar on stderr: steps/s, particle-steps/s, ETA. ``particle_steps``
    gives the run's particle-steps so far (the particles of each step: insertion and outlets
    change their number)."""

    def __init__(self, first: int, last: int, particle_steps, enabled: bool = True,
                 extra=None):
        self.first, self.last, self.particle_steps = first, last, particle_steps
        self.extra = extra
        self.t0 = time.perf_counter()
        self.next = self.t0 + 0.5
        self.tty = sys.stderr.isatty()
        self.enabled = enabled
        self.last_print_fraction = -1.0

    def __call__(self, step: int) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if step == self.first + 1:
            # the first step may load or compile kernels: measure the rate from here on;
            # off a terminal the first line waits as long as the others (a rate over half a
            # second of a short run is noise: it showed "ETA 806 s" for a 7 s run)
            self.t0, self.first_timed = now, step
            self.first_particle_steps = self.particle_steps()
            self.next = now + (0.5 if self.tty else 10.0)
            return
        if now < self.next and step != self.last:
            return
        self.next = now + (0.5 if self.tty else 10.0)
        done = step - self.first
        total = max(self.last - self.first, 1)
        elapsed = max(now - self.t0, 1e-9)
        rate = (step - getattr(self, "first_timed", self.first)) / elapsed
        p_rate = (self.particle_steps() - getattr(self, "first_particle_steps", 0)) / elapsed
        eta = (self.last - step) / rate if rate > 0 else float("inf")
        width = 30
        fill = int(width * done / total)
        line = (f"[{'#' * fill}{'.' * (width - fill)}] step {step:,}/{self.last:,}  "
                f"{rate:,.0f} steps/s  {p_rate:.3g} particle-steps/s  ETA {eta:,.0f} s"
                + (self.extra() if self.extra else ""))
        if self.tty:
            click.echo("\r" + line, err=True, nl=(step == self.last))
        else:
            click.echo(line, err=True)


@click.group()
@click.version_option(__version__, prog_name="demflow")
def cli():
    """demflow: discrete element simulations of frictional visco-elastic spheres (SI units)."""


@cli.command()
@click.argument("scene_path", metavar="SCENE.yaml", type=click.Path(dir_okay=False))
@click.option("--steps", type=click.IntRange(min=0), help="steps to run (default: the scene's)")
@click.option("--out", "out_dir", type=click.Path(), help="output folder")
@click.option("--threads", type=int, help="numba threads of this process")
@click.option("--quiet", is_flag=True, help="no progress bar")
@click.option("--device", type=click.Choice(["cpu", "cuda", "auto"]),
              help="where the kernels run, for every rank (default: the scene's "
                   "parallel.devices, else cpu); auto: local rank i takes GPU i if present")
@click.option("--overwrite", is_flag=True,
              help="replace another run's output in the output folder (only the files a "
                   "demflow run writes are removed)")
def run(scene_path, steps, out_dir, threads, quiet, device, overwrite):
    """Run a scene."""
    comm = _world()

    def load():
        from pathlib import Path

        from .scenes import generate

        scene, text = _load(scene_path)
        _set_threads(*_rank_threads(scene, threads, comm))
        _check_rank_weights(scene, comm)
        return scene, text, generate(scene, Path(scene_path).parent, scene_path)

    # the scene and its particles are read and checked by every rank alone (no collective)
    scene, text, init = _agree(comm, load)
    # from here on an error may be local to one rank: under MPI the abort hook ends all ranks
    from .build import build

    held = {"init": init}     # handed over, not kept: the run frees the initial arrays
    del init
    _execute(lambda: build(scene, text, scene_path, out_dir=out_dir, init=held.pop("init"),
                           comm=comm, device=device, overwrite=overwrite),
             steps, quiet, comm)


@cli.command()
@click.argument("checkpoint", metavar="CKPT.h5", type=click.Path())
@click.option("--steps", type=click.IntRange(min=0),
              help="steps to run (default: what remains of the scene's run)")
@click.option("--out", "out_dir", type=click.Path(),
              help="output folder (default: the run folder of the checkpoint)")
@click.option("--threads", type=int, help="numba threads of this process")
@click.option("--quiet", is_flag=True, help="no progress bar")
@click.option("--device", type=click.Choice(["cpu", "cuda", "auto"]),
              help="where the kernels run (default: the scene's parallel.devices, else cpu)")
@click.option("--overwrite", is_flag=True,
              help="with --out: replace another run's output in that folder")
def resume(checkpoint, steps, out_dir, threads, quiet, device, overwrite):
    """Continue a run from a checkpoint, on any number of ranks."""
    comm = _world()

    from .io.checkpoint import read_checkpoint
    from .resume import resume as resume_sim

    # the file is read and checked by every rank alone, before any collective call
    ck = _agree(comm, lambda: (_set_threads(threads), read_checkpoint(checkpoint))[1])

    def make():
        sim = resume_sim(checkpoint, comm=comm, out_dir=out_dir, steps=steps, device=device,
                         checkpoint=ck)
        sim.ctx.overwrite = overwrite
        return sim

    _execute(make, None, quiet, comm)



def _with_input_warnings(make):
    """make()'s result and the warnings about the scene's input (a mesh's dropped triangles)
    as text, so that they reach the run's log rather than only stderr."""
    import warnings

    from .geometry.stl import MeshWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", MeshWarning)
        made = make()
    notes = []
    for w in caught:
        if issubclass(w.category, MeshWarning):
            notes.append(str(w.message))
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return made, notes

def _execute(make_sim, steps, quiet, comm):
    """Build (or take) the simulation, run it with a progress bar, report; everything said
    goes to the run's log.txt as well (:class:`demflow.io.log.RunLog`)."""
    from . import signals
    from .io.log import RunLog

    rank = comm.rank if comm is not None else 0
    log = RunLog(lambda text: click.echo(text, err=True), rank)
    say = log.say
    sim = None
    signals.install()
    try:
        sim, notes = _with_input_warnings(make_sim)
        for w in notes:
            say(f"warning: {w}")
        if sim.resumed:
            say(f"resuming {sim.ctx.resumed_from} at step {sim.state.step:,} "
                f"(t = {sim.state.time:.6g} s)")
        n = sim.steps if steps is None else steps
        n_all = sim.ctx.n_particles
        say(f"demflow {__version__}: {n_all:,} particles, {n:,} steps of dt = "
            f"{sim.state.dt:.4g} s ({sim.ctx.scene.precision}); stages: "
            f"{', '.join(sim.pipeline.keys)}")
        from .build import dt_warnings

        for w in dt_warnings(sim.ctx.scene, sim.sized, sim.state.dt):
            say(f"warning: {w}")
        sim.ctx.command = _command_line()
        sim.claim_output(say=say)
        layout = _layout(sim, comm)
        _agree(comm, lambda: _open_log(log, sim, layout))
        say(f"output folder: {sim.ctx.out_dir} (run {sim.ctx.run_id[:8]}; log.txt)")
        say(layout)
        sim.ctx.echo = _thermo_echo(log, quiet)
        if comm is not None:
            _announce_ranks(sim.ctx.scene, comm, say)
        t0 = time.perf_counter()
        sim.start(n)
        t_setup = time.perf_counter() - t0
        extra = (lambda: f"  lambda {sim.ctx.lam:.3f}  weights "
                 + " ".join(f"{w:.3f}" for w in sim.ctx.weights)) if comm is not None else None
        progress = Progress(sim.state.step, sim.state.step + n,
                            lambda: sim.ctx.particle_steps, enabled=not quiet and rank == 0,
                            extra=extra)
        try:
            sim.run(n, progress)
        except BaseException as exc:
            # an error of this rank alone: the teardown makes no collective call, which the
            # other ranks, inside the step's own, would never answer (the abort hook ends
            # them); a guard's error is every rank's at once, and they tear down together
            shared = isinstance(exc, PhysicsError) and exc.collective
            sim.ctx.failed_here = comm is not None and not shared
            try:
                sim.close()
            except Exception:     # the error in flight is the one to report
                pass
            raise
        sim.close()
        loop = sim.ctx.timers.seconds["loop"]
        if comm is not None:
            from mpi4py import MPI

            loop = comm.allreduce(loop, op=MPI.MAX)
        done = sim.state.step - (sim.ctx.last_step - n)
        # the particles of each step (insertion and outlets change their number)
        rate = sim.ctx.particle_steps / loop if loop > 0 else float("nan")
        from .diagnostics import totals

        final = totals(sim.state, sim.ctx)
        per = 2.0 * final["contacts"] / max(sim.ctx.n_particles, 1)
        if sim.ctx.stop_requested:
            written = "checkpoint written" if "checkpoint" in sim.pipeline else \
                "no checkpoint (the scene has no output.checkpoints)"
            say(f"stopped by a signal at step {sim.state.step:,}; {written}")
        say(f"done: {done:,} steps in {loop:.3f} s ({rate:.4g} particle-steps/s; set-up and "
            f"compilation {t_setup:.2f} s; {sim.state.n_builds} neighbour-list builds; "
            f"{per:.2f} contacts per particle, {final['wall_contacts']} wall contacts "
            f"at the end)")
        say(_timing_table(sim.ctx.timers))
        _report_compilation(sim, comm, say)     # collective under MPI
        if comm is not None or sim.state.device is not None:
            _report_device(sim, comm, say)     # collective under MPI
        if comm is not None:
            _report_balance(sim, comm, say)
        say(f"output folder: {sim.ctx.out_dir}")
        if sim.ctx.stop_requested:
            sys.exit(130)
    except PhysicsError as exc:
        if comm is not None and not exc.collective:
            raise                     # one rank's error: the abort hook ends every rank
        if sim is not None and sim.claimed:
            _failure_checkpoint(sim, say)      # collective under MPI
        if rank == 0:
            _echo_error(str(exc))
            log.keep(f"demflow: error: {exc}")
        sys.exit(exc.exit_status)
    except DemflowError as exc:
        log.keep(f"demflow: error: {exc}")
        if comm is not None:
            raise
        _fail(exc)
    finally:
        log.close()
        signals.restore()


def _command_line() -> str:
    """The command as the user gave it, from click's own record of it (sys.argv is another
    program's where demflow is called in-process)."""
    import shlex

    ctx = click.get_current_context()
    words = ctx.command_path.split()
    for param in ctx.command.params:
        value = ctx.params.get(param.name)
        if isinstance(param, click.Argument):
            words.append(str(value))
        elif value is True:
            words.append(param.opts[0])
        elif value not in (None, False):
            words += [param.opts[0], str(value)]
    return shlex.join(words)


def _open_log(log, sim, layout) -> None:
    from .errors import OutputError

    try:
        log.open(sim.ctx.out_dir, sim.ctx.scene_text, layout, sim.resumed, sim.ctx.command)
    except OSError as exc:
        raise OutputError.from_os("write the log", sim.ctx.out_dir / "log.txt", exc) from None


def _layout(sim, comm) -> str:
    """Ranks, threads and devices of the run, in one line (collective under MPI)."""
    import numba

    pinned = ""
    if comm is not None and sim.ctx.scene.parallel.pin:
        from .parallel.pinning import cores_text, pin_ranks

        cores, why = pin_ranks(comm, numba.get_num_threads())
        every = comm.allgather((cores, numba.config.NUMBA_NUM_THREADS))
        pinned = ("; pinned to cores " + ", ".join(
            f"{r}: {cores_text(c)}" for r, (c, _) in enumerate(every)) if cores is not None
            else f"; not pinned: {why}")
        # a thread pool wider than its block: its idle threads may spin on the rank's cores
        wide = [f"rank {r} ({pool} on {len(c)})" for r, (c, pool) in enumerate(every)
                if c is not None and pool > len(c)]
        if wide:
            pinned += ("; thread pools wider than their cores (NUMBA_NUM_THREADS): "
                       + ", ".join(wide))
    mine = (numba.get_num_threads(), sim.ctx.device)
    every = [mine] if comm is None else comm.allgather(mine)
    if max(t for t, _ in every) > 1:      # this rank's layer (the ranks share one environment)
        from .threading_layer import name

        pinned += f"; numba threading layer {name()}"
    if len(set(every)) == 1:
        threads, device = every[0]
        return (f"layout: {len(every)} rank{'s' if len(every) > 1 else ''} x {threads} "
                f"thread{'s' if threads > 1 else ''}, device {device}{pinned}")
    return f"layout: {len(every)} ranks: " + ", ".join(
        f"rank {r} {d} ({t} thread{'s' if t > 1 else ''})"
        for r, (t, d) in enumerate(every)) + pinned


def _thermo_echo(log, quiet):
    """How thermo lines are shown: above the progress bar on a terminal, and in the log."""
    tty = sys.stderr.isatty() and not quiet

    def echo(line):
        click.echo(("\r" + line.ljust(100)) if tty else line, err=True)
        log.keep(line)
    return echo


def _failure_checkpoint(sim, say):
    """One rank: keep the state that failed, for inspection (not for resuming blindly)."""
    from .io.checkpoint import write_checkpoint

    try:
        sim.pipeline.sync_host(sim.state)
        path = write_checkpoint(sim.ctx.out_dir / "ckpt" / f"failure_step_{sim.state.step:010d}.h5",
                                sim.state, sim.ctx)
        say(f"failure checkpoint: {path}")
    except Exception as exc:   # the run failed already; report, do not mask it
        say(f"could not write the failure checkpoint: {exc}")


def _announce_ranks(scene, comm, say):
    say(f"MPI: {comm.size} ranks; repartition "
        f"{'weighted' if scene.parallel.repartition.weighted else 'unweighted'}, every "
        f"{scene.parallel.repartition.period} steps or when lambda > "
        f"{scene.parallel.repartition.imbalance_threshold}")
    if scene.parallel.slow:
        say("TEST AID ACTIVE: slowed ranks " + ", ".join(
            f"{r} x{f:g}" for r, f in sorted(scene.parallel.slow.items()))
            + f" ({scene.parallel.slow_wait})")
    if scene.parallel.load_clock == "work":
        say("TEST AID ACTIVE: load_clock work (the load is rows and list entries visited, "
            "not time)")


def _report_device(sim, comm, say):
    """GPU ranks: device memory held by the state, and what the device reports in use."""
    d = sim.state.device
    line = None
    if d is not None:
        from numba import cuda

        n = max(sim.state.particles.n_owned, 1)
        free, total = cuda.current_context().get_memory_info()
        line = (f"rank {sim.ctx.rank} {sim.ctx.device}: state {d.memory_bytes() / n:.0f} "
                f"B/particle ({d.memory_bytes() / 2**20:.1f} MiB for "
                f"{sim.state.particles.n_owned:,} particles); device memory in use "
                f"{(total - free) / 2**20:.0f} of {total / 2**20:.0f} MiB; {d.uploads} uploads, "
                f"{d.downloads} downloads of the whole state")
    for text in ([line] if comm is None else comm.gather(line, root=0) or []):
        if text:
            say(text)


def _report_compilation(sim, comm, say):
    """Kernels that numba compiled inside the time loop, on any rank: their seconds are in
    the timing table's ``compilation`` line, not in the stages' times or the balancer's
    loads."""
    from .compile_clock import BUCKET

    mine = (sim.ctx.rank, sim.ctx.timers.seconds.get(BUCKET, 0.0), sim.ctx.loop_compiled)
    for rank, seconds, names in ([mine] if comm is None else comm.gather(mine, root=0) or []):
        if names:
            listed = ", ".join(sorted(set(names)))
            say(f"note: rank {rank} compiled {len(names)} kernel(s) inside the time loop "
                f"({seconds:.2f} s, booked as compilation, not as the stages' work): {listed}")


def migration_summary(migrations) -> str:
    """One line on the repartitions' migrations from every rank's ``migration_log``: the
    share of the particles that changed rank, the time of the slowest rank (its cuts, then
    its exchange, waits included), each phase's longest time on any rank, and the most
    bytes a rank sent (with the share of the rows sent that carried a wall or mesh contact
    state, which travels only for those)."""
    from .parallel.migrate import migration_costs

    costs = migration_costs(migrations)
    moved = [c["moved"] for c in costs]
    took = [c["slowest_s"] for c in costs]
    cuts = max(m["cuts_s"] for rank in migrations for m in rank)
    phases = {}
    for rank in migrations:
        for m in rank:
            for name, sec in m.get("phases", {}).items():
                phases[name] = max(phases.get(name, 0.0), sec)
    most = max(m.get("sent_bytes", 0) for rank in migrations for m in rank)
    rows = sum(m["sent"] for rank in migrations for m in rank)
    touched = sum(m.get("contact_rows", 0) for rank in migrations for m in rank)
    return (f"migrations: {len(moved)}; particles that changed rank "
            f"{100 * min(moved):.3g}-{100 * max(moved):.3g} % "
            f"(mean {100 * sum(moved) / len(moved):.3g} %); slowest rank "
            f"{min(took):.3g}-{max(took):.3g} s a migration (cuts at most {cuts:.3g} s"
            + "".join(f"; {name} at most {sec:.3g} s" for name, sec in phases.items())
            + f"); at most {most / 1e6:.3g} MB sent by a rank, "
            f"{100 * touched / max(rows, 1):.3g} % of the rows sent with a contact state")


def _alone_summary(sim, comm, say):
    """The steps run by one rank alone (demflow.parallel.alone), with each rank's sleep
    (collective; rank 0 gets the summary, the others None)."""
    alone = sim.pipeline.alone
    if alone is None:
        return None
    mine = alone.summary()
    waited = comm.gather(mine["waited_s"], root=0)
    if comm.rank != 0:
        return None
    if mine["steps"]:
        say(f"steps alone: {mine['steps']:,} of them in {mine['spans']:,} spans, run by the "
            f"rank that holds every particle while the others slept (s per rank: "
            f"{[round(w, 3) for w in waited]})")
    return dict(mine, waited_s=waited)


def _report_balance(sim, comm, say):
    counts = comm.gather(sim.state.particles.n_owned, root=0)
    loads = comm.gather(sim.ctx.load, root=0)
    timers = comm.gather(dict(sim.ctx.timers.seconds), root=0)
    devices = comm.gather(sim.ctx.device, root=0)
    migrations = comm.gather(sim.ctx.migration_log, root=0)
    ghosts = getattr(sim.ctx, "ghosts", None)
    ghost_s = comm.gather(dict(ghosts.seconds) if ghosts is not None else None, root=0)
    alone = _alone_summary(sim, comm, say)
    say(f"ranks: owned particles {counts}; weights "
        f"{[round(float(w), 4) for w in sim.ctx.weights]}; last lambda {sim.ctx.lam:.4f}; "
        f"{len(sim.ctx.history_log)} repartitions")
    if loads is not None and max(loads) > 0:
        say(f"load since the last repartition (s): {[round(float(x), 4) for x in loads]}")
    if migrations is not None and migrations[0]:
        say(migration_summary(migrations))
    if ghost_s is not None and all(g is not None for g in ghost_s):
        def per_rank(key):
            return [round(g[key], 3) for g in ghost_s]

        say(f"ghost exchange (s, per rank): rebuilds {per_rank('rebuilds')}, of which the "
            f"selection (the boxes' gather and its waits included) "
            f"{per_rank('rebuild_selection')}; step refreshes "
            f"{per_rank('refreshes')}, of which their collective (waits included) "
            f"{per_rank('refresh_collective')}"
            + ("" if not any(g["refresh_download"] for g in ghost_s) else
               f", a GPU rank's download (after its queued kernels) "
               f"{per_rank('refresh_download')} and upload {per_rank('refresh_upload')}"))
    if comm.rank == 0:
        import json

        sim.ctx.out_dir.mkdir(parents=True, exist_ok=True)
        (sim.ctx.out_dir / "balance.json").write_text(json.dumps({
            "ranks": comm.size, "owned": counts, "devices": devices,
            "seconds_per_stage": timers,
            "weights": [float(w) for w in sim.ctx.weights],
            "last_repartition_cost_s": float(getattr(sim.ctx, "repartition_cost", 0.0)),
            "fastest_alone": getattr(sim.ctx, "advice", None),
            "checks": [{"step": s, "lambda": lam} for s, lam in sim.ctx.lambda_log],
            "migrations": migrations,
            "ghost_exchange_s": ghost_s,
            "alone_steps": alone,
            "repartitions": [{"step": s, "lambda": lam, "loads": ld, "weights": w}
                             for s, lam, ld, w in sim.ctx.history_log]}, indent=1))


def _timing_table(timers) -> str:
    loop = timers.seconds.get("loop", 0.0)
    rows = [(k, v) for k, v in timers.seconds.items() if k not in ("loop", "setup")]
    staged = sum(v for k, v in rows)
    lines = ["time per stage in the time loop:"]
    for k, v in sorted(rows, key=lambda kv: -kv[1]):
        share = f"{100 * v / loop:5.1f} %" if loop else ""
        lines.append(f"  {k:<16} {v:9.4f} s {share}")
    if loop:
        lines.append(f"  {'python overhead':<16} {max(loop - staged, 0.0):9.4f} s "
                     f"{100 * max(loop - staged, 0.0) / loop:5.1f} %")
    return "\n".join(lines)


@cli.command()
@click.argument("scene_path", metavar="SCENE.yaml", type=click.Path(dir_okay=False))
def describe(scene_path):
    """Print the assembled pipeline and the derived numbers of a scene."""
    comm = _world()
    try:
        scene, text = _load(scene_path)
        from .build import build, describe as describe_sim

        sim = build(scene, text, scene_path, comm=comm)
        report = describe_sim(sim)
        if comm is not None:
            counts = comm.gather(sim.state.particles.n_owned, root=0)
            r = scene.parallel.repartition
            early = (f", and every step from {r.first_check} steps after the start until "
                     f"the first repartition" if 0 < r.first_check < r.check_every else "")
            report += (f"\n\nMPI: {comm.size} ranks; initial weights "
                       f"{[round(float(w), 4) for w in sim.ctx.weights]}; owned particles "
                       f"{counts}; imbalance lambda = (L_max - L_avg)/L_max is measured while "
                       f"running; repartition {'weighted' if r.weighted else 'unweighted'} "
                       f"every {r.period} steps or when lambda > {r.imbalance_threshold} "
                       f"(checked every {r.check_every} steps{early}; hysteresis {r.hysteresis})")
            from .parallel.alone import AloneSteps

            usable, why = AloneSteps.usable_in(sim.pipeline, sim.ctx)
            report += (f"; steps alone {'on' if usable else 'off'}: {why}"
                       + (" (demflow.parallel.alone)" if usable else ""))
        if comm is None or comm.rank == 0:
            click.echo(report)
    except DemflowError as exc:
        if comm is not None and comm.rank != 0:
            sys.exit(exc.exit_status)
        _fail(exc)


@cli.command()
@click.argument("scene_path", metavar="SCENE.yaml", type=click.Path(dir_okay=False))
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default="out/tradeoff",
              show_default=True, help="folder for tradeoff.csv, tradeoff.md, tradeoff.png")
@click.option("--threads", type=int, help="numba threads of this process")
def tradeoff(scene_path, out_dir, threads):
    """Run SCENE.yaml over a grid of dt, precision, skin and contact law; report the cost
    (particle-steps/s) and the error of each against the finest setting, with the Pareto
    front; each variant is timed several times (the fastest counts, the spread is shown)."""
    from .tradeoff import tradeoff as run_grid

    _set_threads(threads)
    try:
        run_grid(scene_path, out_dir, say=lambda t: click.echo(t, err=True))
    except DemflowError as exc:
        _fail(exc)
    click.echo(f"wrote {out_dir}/tradeoff.md, tradeoff.csv, tradeoff.png", err=True)


@cli.command()
@click.argument("recording", metavar="RUN.rrd", type=click.Path(exists=True, dir_okay=False))
@click.option("--web", is_flag=True, help="serve the web viewer on 127.0.0.1 and print its URL")
@click.option("--port", type=int, default=9090, show_default=True, help="web viewer port")
def view(recording, web, port):
    """Open a run's rerun recording: the native viewer where a display exists, or the web
    viewer (--web)."""
    from .viewer import view as open_viewer

    try:
        open_viewer(recording, web=web, port=port, say=lambda t: click.echo(t, err=True))
    except DemflowError as exc:
        _fail(exc)


@cli.command()
@click.argument("run_dir", metavar="RUN", type=click.Path(exists=True))
@click.option("--out", "out_dir", type=click.Path(file_okay=False),
              help="folder for the PNGs (default: RUN/plots)")
def plot(run_dir, out_dir):
    """PNG plots of a run's per-rank load, weights, lambda, communication and wait time
    over time (from RUN/timings.h5; RUN may be the run folder or its run.rrd)."""
    from .plots import plot_run

    try:
        for path in plot_run(run_dir, out_dir):
            click.echo(f"wrote {path}", err=True)
    except DemflowError as exc:
        _fail(exc)


def main():
    cli(prog_name="demflow")


if __name__ == "__main__":
    main()
