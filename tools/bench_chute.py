"""LAMMPS' chute benchmark (bench/in.chute), side by side with demflow, from one script.

    python tools/bench_chute.py [--steps 5000] [--pairs 2] [--nx 40 --ny 20 --layers 40]

The setup of LAMMPS' bench/in.chute: spheres of diameter 1 and density 1 on a frozen rough
base, periodic in x and y, ``pair_style gran/hooke/history 200000.0 NULL 50.0 NULL 0.5 0``
(kn = 2e5, kt = 2/7 kn, gamma_n = 50, gamma_t = gamma_n/2 but tangential damping off,
mu = 0.5, Coulomb's cap on spring and damping together), gravity 1 tilted by 26 degrees
along +x (``fix gravity 1.0 chute 26.0``), dt = 1e-4, skin 0.1, LJ-style units taken as SI
numbers (m, kg, s). This script writes one initial state (a base of nx ny fixed spheres on a
square lattice, heights jittered by up to 0.3 for roughness; above it nx ny layers free
spheres on a cubic lattice of spacing 1, with small random velocities, seeded) and gives it
to both codes: LAMMPS reads it as a data file (atom_style sphere), demflow as two HDF5
particle files (the base with ``fixed: true``). Each code runs on one core.

Compared: the translational and rotational kinetic energy per free particle over the run
(LAMMPS' ``ke`` and ``erotate/sphere``, demflow's thermo), and particle-steps/s of the time
loop (all particles counted, the base too, for both), as a ratio of runs made one after the
other, alternating. Known difference of the laws: LAMMPS takes the contact velocity and the
torque lever at the full radius, demflow at R - delta/2 (delta/R ~ 1e-5 here).

Writes benchmarks/flows_chute.md, benchmarks/flows_chute.png and
benchmarks/flows_chute.json (benchmarks/flows.md sums up the flow benchmarks).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchinfo import ROOT, command_line, header, loop_rate, stage_seconds  # noqa: E402

WORK = ROOT / "out" / "bench_chute"
TILT = 26.0          # degrees
KN, GAMMA_N, MU = 2.0e5, 50.0, 0.5
DT, SKIN = 1.0e-4, 0.1
DENSITY, DIAMETER = 1.0, 1.0


def initial_state(nx: int, ny: int, layers: int, seed: int = 1):
    """(base x (nb, 3), bed x (n, 3), bed v (n, 3)): a rough base under a cubic lattice."""
    rng = np.random.default_rng(seed)
    gx, gy = np.meshgrid(np.arange(nx) + 0.5, np.arange(ny) + 0.5, indexing="ij")
    base = np.column_stack([gx.ravel(), gy.ravel(), 0.3 * rng.random(gx.size)])
    top = base[:, 2].max() + DIAMETER + 0.05
    k = np.arange(layers)
    bx, by, bz = np.meshgrid(np.arange(nx) + 0.5, np.arange(ny) + 0.5, top + k * 1.0,
                             indexing="ij")
    bed = np.column_stack([bx.ravel(), by.ravel(), bz.ravel()])
    v = 0.01 * rng.standard_normal(bed.shape)
    return base, bed, v


def write_inputs(folder: Path, nx: int, ny: int, layers: int, steps: int) -> dict:
    folder.mkdir(parents=True, exist_ok=True)
    base, bed, v = initial_state(nx, ny, layers)
    lx, ly = float(nx), float(ny)
    z_lo, z_hi = -1.0, float(bed[:, 2].max() + 40.0)
    n_base, n_bed = len(base), len(bed)
    # LAMMPS: a data file (type 2: the frozen base) and the benchmark's input
    lines = ["LAMMPS chute: base and bed written by tools/bench_chute.py", "",
             f"{n_base + n_bed} atoms", "2 atom types", "",
             f"0 {lx} xlo xhi", f"0 {ly} ylo yhi", f"{z_lo} {z_hi} zlo zhi", "", "Atoms # sphere",
             ""]
    for i, p in enumerate(np.vstack([base, bed])):
        t = 2 if i < n_base else 1
        lines.append(f"{i + 1} {t} {DIAMETER} {DENSITY} " + " ".join(map(repr, map(float, p))))
    lines += ["", "Velocities", ""]
    for i in range(n_base + n_bed):
        u = v[i - n_base] if i >= n_base else np.zeros(3)
        lines.append(f"{i + 1} " + " ".join(map(repr, map(float, u))) + " 0 0 0")
    (folder / "data.chute").write_text("\n".join(lines) + "\n")
    (folder / "in.chute").write_text(f"""# LAMMPS bench/in.chute on tools/bench_chute.py's state
units           lj
atom_style      sphere
boundary        p p fs
newton          off
comm_modify     vel yes
read_data       data.chute
pair_style      gran/hooke/history {KN} NULL {GAMMA_N} NULL {MU} 0
pair_coeff      * *
neighbor        {SKIN} bin
neigh_modify    every 1 delay 0 check yes
timestep        {DT}
group           bottom type 2
group           active subtract all bottom
neigh_modify    exclude group bottom bottom
fix             1 all gravity 1.0 chute {TILT}
fix             2 bottom freeze
fix             3 active nve/sphere
compute         1 all erotate/sphere
thermo_style    custom step atoms ke c_1
thermo_modify   norm no format float %.10g
thermo          100
run             {steps}
""")
    # demflow: the same state as two particle files, the same law and steps
    import h5py

    for name, x, vel in (("base", base, np.zeros_like(base)), ("bed", bed, v)):
        with h5py.File(folder / f"{name}.h5", "w") as f:
            f["x"] = x
            f["radius"] = np.full(len(x), 0.5 * DIAMETER)
            f["v"] = vel
            f["omega"] = np.zeros_like(x)
    g = math.radians(TILT)
    scene = {
        "name": "chute",
        "domain": {"lo": [0.0, 0.0, z_lo], "hi": [lx, ly, z_hi], "periodic": ["x", "y"]},
        # the linear law reads no modulus; these give a Rayleigh time far above dt
        "materials": {"lj": {"density": DENSITY, "youngs_modulus": 1.0e5,
                             "poisson_ratio": 0.25}},
        "contact": {"law": "linear", "stiffness": {"normal": KN},
                    "damping": {"normal": GAMMA_N}, "friction": MU,
                    "tangential_damping": False, "coulomb_cap": "total",
                    "clip_attraction": False},
        "gravity": [math.sin(g), 0.0, -math.cos(g)],
        "time": {"dt": DT, "steps": steps},
        "neighbour": {"skin": SKIN},
        "particles": [{"file": {"path": "base.h5", "material": "lj"}, "fixed": True},
                      {"file": {"path": "bed.h5", "material": "lj"}}],
        "output": {"thermo": 100},
    }
    (folder / "chute.yaml").write_text(yaml.safe_dump(scene, sort_keys=False))
    return {"n_base": n_base, "n_bed": n_bed, "box": [lx, ly, z_hi - z_lo]}


def run_lammps(folder: Path) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    res = subprocess.run(["lmp", "-in", "in.chute", "-log", "log.lammps", "-screen", "none"],
                         cwd=folder, env=env, capture_output=True, text=True, timeout=7200)
    log = (folder / "log.lammps").read_text()
    if res.returncode != 0:
        raise RuntimeError(res.stderr[-2000:] + log[-2000:])
    m = re.search(r"Loop time of ([\d.e+]+) on 1 procs for (\d+) steps with (\d+) atoms", log)
    seconds, steps, atoms = float(m.group(1)), int(m.group(2)), int(m.group(3))
    rows = re.findall(r"^\s+(\d+)\s+(\d+)\s+([-\d.e+]+)\s+([-\d.e+]+)\s*$", log, re.M)
    table = np.array([[float(a), float(c), float(d)] for a, _, c, d in rows])
    # the loop's sections (their avg time column, s): Pair, Neigh, Comm, Output, Modify, Other
    breakdown = log.split("MPI task timing breakdown:")[-1].split("Nlocal")[0]
    sections = {}
    for line in breakdown.splitlines():
        cells = [c.strip() for c in line.split("|")]
        if len(cells) > 2 and cells[0] != "Section" and re.fullmatch(r"[\d.e+-]+", cells[2]):
            sections[cells[0]] = float(cells[2])
    return {"seconds": seconds, "rate": atoms * steps / seconds, "table": table,
            "stages": sections}


def run_demflow(folder: Path, threads: int) -> dict:
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads))
    res = subprocess.run([sys.executable, "-m", "demflow", "run", "chute.yaml", "--out", "demflow",
                          "--quiet", "--overwrite", "--threads", str(threads)], cwd=folder,
                         env=env, capture_output=True, text=True, timeout=7200)
    if res.returncode != 0:
        raise RuntimeError(res.stderr[-3000:])
    log = (folder / "demflow" / "log.txt").read_text()
    seconds, rate = loop_rate(log)
    rows = re.findall(r"^thermo:\s+([\d,]+)\s+[\d.e+-]+\s+([-\d.e+]+)\s+([-\d.e+]+)", log,
                      re.M)
    table = np.array([[float(a.replace(",", "")), float(b), float(c)] for a, b, c in rows])
    return {"seconds": seconds, "rate": rate, "table": table, "stages": stage_seconds(log)}


def plot(lmp, dem, n_bed, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for t, label, style in ((lmp, "LAMMPS", "-"), (dem, "demflow", "--")):
        ax[0].plot(t[:, 0] * DT, t[:, 1] / n_bed, style, label=label)
        ax[1].plot(t[:, 0] * DT, t[:, 2] / n_bed, style, label=label)
    ax[0].set(xlabel="time (s)", ylabel="translational KE per particle (J)")
    ax[1].set(xlabel="time (s)", ylabel="rotational KE per particle (J)")
    ax[0].legend()
    fig.suptitle("LAMMPS' chute benchmark: both codes from one initial state")
    fig.tight_layout()
    fig.savefig(out, dpi=110)


STAGE_NOTE = ("LAMMPS' Pair is demflow's contact_forces; its Modify holds the fixes "
              "(nve/sphere, gravity, freeze), which demflow's integrate stages do (gravity "
              "folded into the final half-kick); its Comm the periodic images (demflow's "
              "ghost_exchange); demflow's guards have no counterpart.")


def stage_table(dem_runs, lmp_runs) -> list[str]:
    """Where each code's time loop went, side by side: demflow's stages and LAMMPS' timing
    sections (s, medians over the runs), each code's longest first."""
    def medians(runs):
        keys = {k for r in runs for k in r["stages"]}
        m = {k: statistics.median(r["stages"].get(k, 0.0) for r in runs) for k in keys}
        return sorted(m.items(), key=lambda kv: -kv[1])

    dem, lmp = medians(dem_runs), medians(lmp_runs)
    lines = [f"Where the time loop went (s, medians of {len(dem_runs)} runs of each code):", "",
             "| demflow stage | s | LAMMPS section | s |", "|---|---|---|---|"]
    for k in range(max(len(dem), len(lmp))):
        a = f"{dem[k][0]} | {dem[k][1]:.3f}" if k < len(dem) else " | "
        b = f"{lmp[k][0]} | {lmp[k][1]:.3f}" if k < len(lmp) else " | "
        lines.append(f"| {a} | {b} |")
    return lines + ["", STAGE_NOTE, ""]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--pairs", type=int, default=2)
    ap.add_argument("--nx", type=int, default=40)
    ap.add_argument("--ny", type=int, default=20)
    ap.add_argument("--layers", type=int, default=40)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=str(ROOT / "benchmarks"))
    args = ap.parse_args()
    if shutil.which("lmp") is None:
        sys.exit("LAMMPS (lmp) is not installed: apt-get install lammps")
    info = write_inputs(WORK, args.nx, args.ny, args.layers, args.steps)
    lmp_runs, dem_runs = [], []
    for k in range(args.pairs):
        dem_runs.append(run_demflow(WORK, args.threads))
        lmp_runs.append(run_lammps(WORK))
        print(f"pair {k + 1}: demflow {dem_runs[-1]['rate']:.4g}, LAMMPS "
              f"{lmp_runs[-1]['rate']:.4g} particle-steps/s", flush=True)
    lmp, dem = lmp_runs[-1]["table"], dem_runs[-1]["table"]
    n = info["n_bed"]
    steps = sorted(set(lmp[:, 0]) & set(dem[:, 0]))
    li = {s: r for s, *r in lmp.tolist()}
    di = {s: r for s, *r in dem.tolist()}
    # the second half of the run: the flow's statistics, not its start from the lattice
    late = [s for s in steps if s >= args.steps / 2]
    kl = np.array([li[s][0] for s in late]) / n
    kd = np.array([di[s][0] for s in late]) / n
    rel = np.array([abs(di[s][0] - li[s][0]) / li[s][0] for s in steps if li[s][0] > 0])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plot(lmp, dem, n, out / "flows_chute.png")
    ratios = [d["rate"] / l["rate"] for d, l in zip(dem_runs, lmp_runs)]
    result = {"particles": info["n_base"] + n, "free": n, "base": info["n_base"],
              "steps": args.steps, "ke_late_lammps": [float(kl.mean()), float(kl.std())],
              "ke_late_demflow": [float(kd.mean()), float(kd.std())],
              "ke_rel_difference_max": float(rel.max()),
              "ke_rel_difference_end": float(rel[-1]),
              "rate_demflow": [d["rate"] for d in dem_runs],
              "rate_lammps": [l["rate"] for l in lmp_runs], "ratio": ratios,
              "stages_demflow": [d["stages"] for d in dem_runs],
              "stages_lammps": [l["stages"] for l in lmp_runs]}
    (out / "flows_chute.json").write_text(json.dumps(result, indent=1))
    lines = ["# Flows: LAMMPS' chute benchmark, side by side", "", header(command_line()),
             "- LAMMPS: Debian's lammps 20220106, one process, OMP_NUM_THREADS=1; demflow: "
             f"{args.threads} thread(s)", "",
             (__doc__.split("\n\n")[2]).replace("\n", " "), "",
             (__doc__.split("\n\n")[3]).replace("\n", " "), "",
             f"{info['n_base']:,} fixed and {n:,} free spheres, {args.steps:,} steps.", "",
             "| code | KE per free particle, 2nd half (J): mean | spread (std) | "
             "particle-steps/s (median) |", "|---|---|---|---|",
             f"| LAMMPS | {kl.mean():.6g} | {kl.std():.3g} | "
             f"{statistics.median(r['rate'] for r in lmp_runs):.4g} |",
             f"| demflow | {kd.mean():.6g} | {kd.std():.3g} | "
             f"{statistics.median(r['rate'] for r in dem_runs):.4g} |", "",
             f"The translational kinetic energies differ by at most {rel.max():.2e} of "
             f"LAMMPS' over the run ({rel[-1]:.2e} at the end). Speed demflow / LAMMPS: "
             f"median {statistics.median(ratios):.3f} (min {min(ratios):.3f}, max "
             f"{max(ratios):.3f}; {len(ratios)} alternating pair(s); target >= 1).", "",
             *stage_table(dem_runs, lmp_runs),
             "![chute](flows_chute.png)", ""]
    text = "\n".join(lines) + "\n"
    (out / "flows_chute.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
