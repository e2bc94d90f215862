"""The cost of insertion: a pour of N spheres against the same N started from a lattice.

    python tools/bench_pour.py [--n 100000] [--threads 2] [--steps 20000]

Both runs: the same box, material, law, time step and steps; the pour inserts its N spheres
(radius 1 mm, 10 % polydisperse) in the first half of the run from a layer at the top
(one insertion per 2 ms), the lattice starts with all N in the upper half of the box and
lets them fall. Reported: the wall time of each time loop, the insertion stage's share,
the particle-steps/s (the pour's counted with the particles present at each step), and the
ratio of the two times. Writes benchmarks/flows_pour.md and benchmarks/flows_pour.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchinfo import ROOT, command_line, header, loop_rate, stage_seconds  # noqa: E402

WORK = ROOT / "out" / "bench_pour"
DT = 5.0e-6


def scenes(n: int, steps: int):
    side = 0.002 * math.ceil((n / 0.5) ** (1 / 3)) * 1.2     # m: room for the bed
    height = 2.0 * side
    base = {
        "domain": {"lo": [0, 0, 0], "hi": [side, side, height]},
        # stiff enough for the fall from the top (2.8 m/s at the floor: overlaps below 0.1)
        "materials": {"b": {"density": 2500.0, "youngs_modulus": 5e7, "poisson_ratio": 0.25}},
        "contact": {"restitution": 0.5, "friction": 0.5},
        "walls": {"box": True}, "gravity": [0.0, 0.0, -9.81],
        "time": {"dt": DT, "steps": steps}, "neighbour": {"skin": 0.0003},
        "output": {"thermo": max(steps // 10, 1)},
    }
    duration = steps * DT
    insert = {"region": {"box": {"lo": [0.0, 0.0, 0.75 * height], "hi": [side, side, height]}},
              "rate": n / (0.5 * duration), "count": n, "interval": 0.002,
              "velocity": [0.0, 0.0, -1.0], "material": "b", "seed": 1,
              "radius": {"kind": "uniform", "min": 0.0009, "max": 0.0011}}
    # c^3 ~ n cells of edge side / c (> 2.2 mm: the largest sphere fits) in the upper half
    cells = max(int(round(n ** (1 / 3))), 1)
    lattice = {"region": {"lo": [0.0, 0.0, 0.5 * height], "hi": [side, side, height]},
               "cells": [cells, cells, cells], "seed": 1, "material": "b",
               "radius": {"kind": "uniform", "min": 0.0009, "max": 0.0011},
               "speed": [0.0, 0.1]}
    pour = dict(base, name="pour", particles=[{"insert": insert}])
    lat = dict(base, name="lattice", particles=[{"lattice": lattice}])
    return pour, lat, cells ** 3


def run(folder: Path, name: str, threads: int, again: bool = True) -> dict:
    """One run's loop time, rate, list builds and time per stage (``again`` False: read the
    log of the last run)."""
    if again:
        env = dict(os.environ, NUMBA_NUM_THREADS=str(threads))
        res = subprocess.run([sys.executable, "-m", "demflow", "run", f"{name}.yaml", "--out",
                              name, "--quiet", "--overwrite", "--threads", str(threads)],
                             cwd=folder, env=env, capture_output=True, text=True, timeout=7200)
        if res.returncode != 0:
            raise RuntimeError(res.stderr[-3000:])
    log = (folder / name / "log.txt").read_text()
    seconds, rate = loop_rate(log)
    stages = stage_seconds(log)
    builds = int(re.search(r"([\d,]+) neighbour-list builds", log).group(1).replace(",", ""))
    return {"seconds": seconds, "rate": rate, "insert_s": stages.get("insert", 0.0),
            "builds": builds, "stages": stages}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "benchmarks"))
    ap.add_argument("--report", action="store_true", help="no runs: report the last ones")
    args = ap.parse_args()
    WORK.mkdir(parents=True, exist_ok=True)
    pour, lat, n_lattice = scenes(args.n, args.steps)
    for name, scene in (("pour", pour), ("lattice", lat)):
        (WORK / f"{name}.yaml").write_text(yaml.safe_dump(scene, sort_keys=False))
    p = run(WORK, "pour", args.threads, not args.report)
    q = run(WORK, "lattice", args.threads, not args.report)
    result = {"n_pour": args.n, "n_lattice": n_lattice, "steps": args.steps, "pour": p,
              "lattice": q, "time_ratio": p["seconds"] / q["seconds"],
              "insert_share": p["insert_s"] / p["seconds"]}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "flows_pour.json").write_text(json.dumps(result, indent=1))
    text = "\n".join([
        "# Flows: the cost of insertion", "", header(command_line()),
        f"- threads: {args.threads}", "", (__doc__.split("\n\n")[2]).replace("\n", " "), "",
        "| run | spheres | time loop (s) | insertion stage (s) | particle-steps/s |",
        "|---|---|---|---|---|",
        f"| pour | {args.n:,} (inserted) | {p['seconds']:.2f} | {p['insert_s']:.2f} | "
        f"{p['rate']:.4g} |",
        f"| lattice | {n_lattice:,} | {q['seconds']:.2f} | - | {q['rate']:.4g} |", "",
        f"The pour's time loop took {result['time_ratio']:.3f} of the lattice's; the insertion "
        f"stage took {100 * result['insert_share']:.2f} % of it. List builds: pour "
        f"{p['builds']:,}, lattice {q['builds']:,} (each insertion forces one, and the "
        "inserted spheres enter moving).", "",
        "| stage | pour (s) | lattice (s) |", "|---|---|---|"]
        + [f"| {k} | {p['stages'].get(k, 0.0):.2f} | {q['stages'].get(k, 0.0):.2f} |"
           for k in sorted(set(p["stages"]) | set(q["stages"]),
                           key=lambda k: -p["stages"].get(k, 0.0))] + [""])
    (out / "flows_pour.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
