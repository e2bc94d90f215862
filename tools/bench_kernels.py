"""Contact kernels side by side: two_pass (each pair once + gather) against gather (each pair
from both sides). Both give identical bits; this measures their cost.

Runs the two alternately (A B A B ...), reports particle-steps/s of the time loop (set-up and
compilation excluded) and the per-stage breakdown, and writes benchmarks/kernels.md.

    python tools/bench_kernels.py [--cells 40 40 20] [--steps 200] [--pairs 3] [--threads N]
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import numba
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchinfo import ROOT, command_line, header  # noqa: E402

from demflow.build import build  # noqa: E402
from demflow.config import parse_scene  # noqa: E402


def dense_scene(cells, kernel, steps):
    """Touching spheres on a cubic lattice under gravity: 6 contacts per interior particle."""
    edge = 0.005
    hi = [c * edge for c in cells]
    d = {
        "name": f"dense-{kernel}",
        "domain": {"lo": [0, 0, 0], "hi": [hi[0], hi[1], hi[2] * 1.5]},
        "materials": {"glass": {"density": 2500.0, "youngs_modulus": 5e7, "poisson_ratio": 0.25}},
        "contact": {"restitution": 0.5, "friction": 0.5},
        "walls": {"box": True},
        "time": {"rayleigh_fraction": 0.1, "steps": steps},
        "neighbour": {"kernel": kernel, "skin": 0.1 * edge},
        "particles": [{"lattice": {"region": {"lo": [0, 0, 0], "hi": hi}, "cells": list(cells),
                                   "diameter_fraction": 1.0, "speed": [0.0, 0.01], "seed": 5,
                                   "material": "glass"}}],
    }
    text = yaml.safe_dump(d)
    return parse_scene(text, "<bench>"), text


def run_once(cells, kernel, steps):
    scene, text = dense_scene(cells, kernel, steps)
    sim = build(scene, text)
    sim.start(steps)
    sim.run(steps)
    n = sim.state.particles.n_owned
    loop = sim.ctx.timers.seconds["loop"]
    nl = sim.state.neighbours
    # the gather kernel flags every entry of each row, so the flags count contacts per particle
    contacts = float(nl.touching.sum()) / n if kernel == "gather" else None
    stages = {k: v / loop for k, v in sim.ctx.timers.seconds.items() if k not in ("loop", "setup")}
    return n * steps / loop, stages, contacts


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, nargs=3, default=[40, 40, 20])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "kernels.md"))
    args = ap.parse_args()
    if args.threads:
        numba.set_num_threads(args.threads)
    for kernel in ("two_pass", "gather"):       # compile and warm up
        run_once(args.cells, kernel, 5)
    rates = {"two_pass": [], "gather": []}
    stages = {}
    contacts = None
    for _ in range(args.pairs):
        for kernel in ("two_pass", "gather"):
            rate, st, c = run_once(args.cells, kernel, args.steps)
            rates[kernel].append(rate)
            stages[kernel] = st
            contacts = c or contacts
            print(f"{kernel:9s} {rate:.4g} particle-steps/s", flush=True)
    ratios = [a / b for a, b in zip(rates["two_pass"], rates["gather"])]
    n = args.cells[0] * args.cells[1] * args.cells[2]
    lines = [
        "# Contact kernels: two_pass against gather",
        "",
        header(command_line()),
        f"- threads: {numba.get_num_threads()}",
        f"- scene: {n:,} touching spheres on a {args.cells} lattice, gravity, box walls, "
        f"Hertz-Mindlin with history; {contacts:.2f} contacts per particle; {args.steps} steps "
        f"per run, {args.pairs} alternating pairs",
        "",
        "| kernel | particle-steps/s (median) | min | max |",
        "|---|---|---|---|",
    ]
    for k, v in rates.items():
        lines.append(f"| {k} | {statistics.median(v):.4g} | {min(v):.4g} | {max(v):.4g} |")
    lines += ["", f"ratio two_pass / gather: median {statistics.median(ratios):.3f} "
              f"(min {min(ratios):.3f}, max {max(ratios):.3f})", "",
              "Share of the time loop per stage (last run):", "",
              "| stage | two_pass | gather |", "|---|---|---|"]
    for key in stages["two_pass"]:
        lines.append(f"| {key} | {100 * stages['two_pass'][key]:.1f} % | "
                     f"{100 * stages['gather'].get(key, 0):.1f} % |")
    text = "\n".join(lines) + "\n"
    Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
