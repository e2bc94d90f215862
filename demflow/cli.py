"""The ``demflow`` command line. Physics lives in the YAML scene; run control in flags.

Heavy imports (numba, h5py) happen inside the commands so that ``--help`` is instant.
"""

from __future__ import annotations

import sys
import time

import click

from . import __version__
from .errors import DemflowError


def _fail(exc: DemflowError):
    click.echo(f"demflow: error: {exc}" if "\n" not in str(exc) else
               "demflow: error:\n  " + str(exc).replace("\n", "\n  "), err=True)
    sys.exit(exc.exit_status)


def _load(path):
    from .config import load_scene

    scene, text = load_scene(path)
    return scene, text


def _set_threads(threads):
    if threads is None:
        return
    import numba

    limit = numba.config.NUMBA_NUM_THREADS
    if threads < 1 or threads > limit:
        raise click.BadParameter(f"expected 1..{limit} (NUMBA_NUM_THREADS), got {threads}",
                                 param_hint="--threads")
    numba.set_num_threads(threads)


class Progress:
    """A one-line progress bar on stderr: steps/s, particle-steps/s, ETA."""

    def __init__(self, first: int, last: int, n_particles: int, enabled: bool = True):
        self.first, self.last, self.n = first, last, n_particles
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
            # the first step may load or compile kernels: measure the rate from here on
            self.t0, self.first_timed = now, step
            self.next = now + 0.5
            return
        if now < self.next and step != self.last:
            return
        self.next = now + (0.5 if self.tty else 10.0)
        done = step - self.first
        total = max(self.last - self.first, 1)
        rate = (step - getattr(self, "first_timed", self.first)) / max(now - self.t0, 1e-9)
        eta = (self.last - step) / rate if rate > 0 else float("inf")
        width = 30
        fill = int(width * done / total)
        line = (f"[{'#' * fill}{'.' * (width - fill)}] step {step:,}/{self.last:,}  "
                f"{rate:,.0f} steps/s  {rate * self.n:.3g} particle-steps/s  ETA {eta:,.0f} s")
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
@click.option("--out", "out_dir", type=click.Path(file_okay=False), help="output folder")
@click.option("--threads", type=int, help="numba threads of this process")
@click.option("--quiet", is_flag=True, help="no progress bar")
def run(scene_path, steps, out_dir, threads, quiet):
    """Run a scene."""
    try:
        scene, text = _load(scene_path)
        _set_threads(threads)
        from .build import build

        sim = build(scene, text, scene_path, out_dir=out_dir)
        n = sim.steps if steps is None else steps
        p = sim.state.particles
        click.echo(f"demflow {__version__}: {p.n_owned:,} particles, {n:,} steps of "
                   f"dt = {sim.state.dt:.4g} s; stages: {', '.join(sim.pipeline.keys)}", err=True)
        t0 = time.perf_counter()
        sim.start(n)
        t_setup = time.perf_counter() - t0
        progress = Progress(sim.state.step, sim.state.step + n, p.n_owned, enabled=not quiet)
        try:
            sim.run(n, progress)
        finally:
            sim.close()
        loop = sim.ctx.timers.seconds["loop"]
        rate = n * p.n_owned / loop if loop > 0 else float("nan")
        from .diagnostics import totals

        final = totals(sim.state, sim.ctx)
        per = 2.0 * final["contacts"] / max(p.n_owned, 1)
        click.echo(f"done: {n:,} steps in {loop:.3f} s ({rate:.4g} particle-steps/s; set-up and "
                   f"compilation {t_setup:.2f} s; {sim.state.n_builds} neighbour-list builds; "
                   f"{per:.2f} contacts per particle, {final['wall_contacts']} wall contacts "
                   f"at the end)", err=True)
        click.echo(_timing_table(sim.ctx.timers), err=True)
    except DemflowError as exc:
        _fail(exc)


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
    try:
        scene, text = _load(scene_path)
        from .build import build, describe as describe_sim

        click.echo(describe_sim(build(scene, text, scene_path)))
    except DemflowError as exc:
        _fail(exc)


def main():
    cli(prog_name="demflow")


if __name__ == "__main__":
    main()
