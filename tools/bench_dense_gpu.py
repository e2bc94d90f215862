"""Dense beds on one GPU: a bed settled on the GPU, then timed in float64 and float32, beside
one CPU rank of many threads on the same bed, and the bed tiled to four times its size.

    python tools/bench_dense_gpu.py --out DIR [--cells 100] [--settle-time 0.8]
        [--steps 2000] [--cpu-steps 100] [--cpu-threads 16] [--thermo N] [--tile NX NY]
        [--parts settle,gpu,big,cpu]

settle: a lattice of cells^3 spheres (0.9 of a cell edge) fills a closed 1 m box and is
dropped with random speeds under gravity, with strong damping (e = 0.2) and low friction
(mu = 0.1) so that it packs densely, at a large step (0.15 of the Rayleigh time), on the GPU;
its final checkpoint is the bed. gpu: the bed under the benchmark law (Hertz-Mindlin,
e = 0.3, mu = 0.3, dt = 0.1 of the Rayleigh time, box walls, gravity), float64 and float32.
big: the bed tiled 2 x 2 in x and y (a 2 m x 2 m x 1 m box; the tiles' faces lay on walls,
so no sphere of one tile overlaps one of another), float64. cpu: the bed on one CPU rank.
``--tile NX NY`` times a bed settled smaller (``--cells``) tiled so in the gpu part.
profile (not in the default parts): Nsight Compute on a few steps of the float64 bed's kernels
(OUT/ncu_dense.txt), after the gpu part.

Each run reports particle-steps/s of the time loop (set-up and JIT excluded), the contacts per
particle at the end and the device memory per particle. Writes DIR/dense.json and
DIR/dense.md after each part. A part cut short (a device lease that ends) leaves its run's
progress in DIR/work/<run>/log.txt, whose thermo lines carry the particle-steps/s so far:
copy those too. On an H100 the settle part (JIT included) takes more than 160 s.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import h5py
import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_gpu import demflow, parse, run_parts  # noqa: E402
from benchinfo import command_line, header  # noqa: E402

MATERIAL = {"density": 2500.0, "youngs_modulus": 5.0e6, "poisson_ratio": 0.25}   # SI


def settle_scene(cells: int, seconds: float) -> dict:
    return {
        "name": "dense-settle",
        "domain": {"lo": [0, 0, 0], "hi": [1, 1, 1]},
        "materials": {"p": MATERIAL},
        "contact": {"law": "hertz_mindlin", "restitution": 0.2, "friction": 0.1},
        "walls": {"box": True},
        "gravity": [0.0, 0.0, -9.81],
        "time": {"rayleigh_fraction": 0.15, "end_time": seconds},
        # the drop's first impacts at this step overlap by up to ~25 % of a radius; the bed
        # that is kept is the settled one (its contacts and energy are reported)
        "guards": {"max_overlap": 0.5},
        "particles": [{"lattice": {"region": {"lo": [0, 0, 0], "hi": [1, 1, 1]},
                                   "cells": [cells] * 3, "diameter_fraction": 0.9,
                                   "speed": [0.0, 0.5], "seed": 7, "material": "p"}}],
        "output": {"checkpoints": {"every": 0, "keep": 1}},
    }


def bench_scene(bed: Path, hi, precision: str, thermo: int | None = None) -> dict:
    return {
        "name": "dense",
        "domain": {"lo": [0, 0, 0], "hi": list(hi)},
        "materials": {"p": MATERIAL},
        "contact": {"law": "hertz_mindlin", "restitution": 0.3, "friction": 0.3},
        "walls": {"box": True},
        "gravity": [0.0, 0.0, -9.81],
        "precision": precision,
        "time": {"rayleigh_fraction": 0.1, "steps": 1000},
        # a settled bed carries its weight on overlaps of a few percent of a radius
        "checks": {"max_initial_overlap": 0.2},
        "particles": [{"file": {"path": str(bed.resolve()), "material": "p"}}],
        # thermo lines every ``thermo`` steps (None: demflow's default, a tenth of the run); a
        # GPU rank copies its state to the host for each line
        "output": {"thermo": thermo},
    }


def write_scene(work: Path, name: str, scene: dict) -> Path:
    path = work / f"{name}.yaml"
    path.write_text(yaml.safe_dump(scene, sort_keys=False))
    return path


def bed_path(work: Path) -> Path:
    return work / "bed.h5"


def part_settle(work, args):
    path = write_scene(work, "settle", settle_scene(args.cells, args.settle_time))
    out = work / "settle"
    log = demflow(["run", path, "--device", args.device, "--quiet", "--overwrite", "--out", out])
    ckpt = sorted((out / "ckpt").glob("*.h5"))[-1]
    with h5py.File(ckpt) as f, h5py.File(bed_path(work), "w") as g:
        for k in ("x", "v", "omega", "radius"):
            g[k] = f[f"particles/{k}"][:]
    r = parse(log)
    r["contacts_per_particle"] = contacts(log)
    return r


def contacts(log: str) -> float:
    m = re.search(r"([\d.]+) contacts per particle", log)
    return float(m.group(1)) if m else float("nan")


def timed(work, name, scene, steps, device, threads=None):
    """One timed run of ``scene`` (its bed is the file of its particle source)."""
    path = write_scene(work, name, scene)
    cmd = ["run", path, "--steps", steps, "--quiet", "--overwrite", "--out", work / name,
           "--device", device]
    env = None
    if threads:
        cmd += ["--threads", threads]
        env = {"NUMBA_NUM_THREADS": str(threads)}
    log = demflow(cmd, env)
    r = parse(log)
    r["contacts_per_particle"] = contacts(log)
    with h5py.File(scene["particles"][0]["file"]["path"]) as f:
        r["particles"] = int(f["radius"].shape[0])
    return r


def tiled(work: Path, nx: int, ny: int) -> tuple[Path, tuple]:
    """The bed tiled nx x ny in x and y (the tiles' faces lay on walls, so no sphere of one
    tile overlaps one of another): its file and the domain's upper corner (m)."""
    if (nx, ny) == (1, 1):
        return bed_path(work), (1, 1, 1)
    path = work / f"bed{nx}x{ny}.h5"
    with h5py.File(bed_path(work)) as f, h5py.File(path, "w") as g:
        x = f["x"][:]
        shifts = [(float(i), float(j), 0.0) for i in range(nx) for j in range(ny)]
        g["x"] = np.concatenate([x + np.array(s) for s in shifts])
        for k in ("v", "omega", "radius"):
            g[k] = np.concatenate([f[k][:]] * len(shifts))
    return path, (nx, ny, 1)


def part_gpu(work, args):
    bed, hi = tiled(work, *args.tile)
    return {p: timed(work, f"gpu-{p}", bench_scene(bed, hi, p, args.thermo), args.steps,
                     args.device) for p in ("float64", "float32")}


def part_big(work, args):
    bed, hi = tiled(work, 2 * args.tile[0], 2 * args.tile[1])
    return timed(work, "big-float64", bench_scene(bed, hi, "float64", args.thermo),
                 max(args.steps // 4, 100), args.device)


def part_cpu(work, args):
    scene = bench_scene(bed_path(work), (1, 1, 1), "float64", args.thermo)
    timed(work, "cpu-warm", scene, 3, "cpu", args.cpu_threads)      # compiles the kernels
    return timed(work, "cpu-float64", scene, args.cpu_steps, "cpu", args.cpu_threads)


def part_profile(work, args):
    """Nsight Compute's speed-of-light, occupancy and launch sections for a few steps' kernels
    of the float64 bed (after the set-up's and the first steps' launches), written to
    OUT/ncu_dense.txt; the gpu part writes the scene it profiles."""
    import shutil
    import subprocess

    ncu = shutil.which("ncu") or next((str(p) for p in sorted(Path("/usr/local").glob(
        "cuda*/bin/ncu"))), None)
    if ncu is None:
        return {"ncu": "not found"}
    scene = work / "gpu-float64.yaml"
    cmd = [ncu, "--launch-skip", "400", "--launch-count", "16", "--section", "SpeedOfLight",
           "--section", "Occupancy", "--section", "LaunchStats", sys.executable, "-m",
           "demflow", "run", str(scene), "--steps", "100", "--device", args.device, "--quiet",
           "--overwrite", "--out", str(work / "profile")]
    res = subprocess.run(cmd, capture_output=True, text=True)
    (work.parent / "ncu_dense.txt").write_text(res.stdout + res.stderr)
    return {"ncu": ncu, "returncode": res.returncode}


def row(label, r) -> str:
    return (f"| {label} | {r['particles']:,} | {r['contacts_per_particle']:.2f} | "
            f"{r['steps']:,} | {r['seconds']:.2f} | {r['rate']:.3e} | "
            f"{r.get('state_bytes_per_particle', '')} | {r.get('device_used_mib', '')} |")


def report(res, args) -> str:
    lines = [header(command_line()), "", f"GPU: {res.get('card', 'unknown')}", ""]
    if "settle" in res:
        s = res["settle"]
        lines += [f"Settling on the GPU: {args.cells}^3 spheres, {s['steps']:,} steps in "
                  f"{s['seconds']:.1f} s ({s['rate']:.3e} particle-steps/s); "
                  f"{s['contacts_per_particle']:.2f} contacts per particle at the end.", ""]
    lines += ["| run | particles | contacts/particle | steps | loop (s) | particle-steps/s | "
              "state B/particle | device MiB in use |", "|---|---|---|---|---|---|---|---|"]
    for p, r in res.get("gpu", {}).items():
        lines.append(row(f"GPU {p}", r))
    if "big" in res:
        lines.append(row("GPU float64, 2x2 tiles", res["big"]))
    if "cpu" in res:
        lines.append(row(f"CPU {args.cpu_threads} threads float64", res["cpu"]))
    runs = [(f"GPU {p}", r) for p, r in res.get("gpu", {}).items()]
    runs += [("GPU float64, 2x2 tiles", res["big"])] if "big" in res else []
    runs += [(f"CPU {args.cpu_threads} threads", res["cpu"])] if "cpu" in res else []
    runs = [(label, r) for label, r in runs if r.get("stages")]
    if runs:
        keys = sorted({k for _, r in runs for k in r["stages"]},
                      key=lambda k: -max(r["stages"].get(k, 0.0) for _, r in runs))
        lines += ["", "Time per step in each stage (ms; list builds in the loop in brackets):", "",
                  "| stage | " + " | ".join(f"{label} ({r.get('builds', '?')})"
                                          for label, r in runs) + " |",
                  "|---|" + "---|" * len(runs)]
        for k in keys:
            lines.append(f"| {k} | " + " | ".join(
                f"{1e3 * r['stages'].get(k, 0.0) / r['steps']:.3f}" for _, r in runs) + " |")
    if "cpu" in res and "gpu" in res:
        lines += ["", f"GPU float64 / CPU rank of {args.cpu_threads} threads: "
                  f"{res['gpu']['float64']['rate'] / res['cpu']['rate']:.1f}x."]
    return "\n".join(lines) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--parts", default="settle,gpu,big,cpu")
    ap.add_argument("--cells", type=int, default=100)
    ap.add_argument("--settle-time", type=float, default=0.8, help="s")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--cpu-steps", type=int, default=100)
    ap.add_argument("--cpu-threads", type=int, default=16)
    ap.add_argument("--tile", type=int, nargs=2, default=[1, 1], metavar=("NX", "NY"),
                    help="time the bed tiled NX x NY (big: twice that each way)")
    ap.add_argument("--thermo", type=int, default=None,
                    help="steps between thermo lines (default: a tenth of the run)")
    ap.add_argument("--device", default="cuda", help="cuda; cpu for a dry run of the script")
    args = ap.parse_args()
    parts = {"settle": part_settle, "gpu": part_gpu, "big": part_big, "cpu": part_cpu,
             "profile": part_profile}
    print(report(run_parts(Path(args.out), "dense", parts, args, report), args))


if __name__ == "__main__":
    main()
