"""Steady chute flow against Silbert et al. (Phys. Rev. E 64 (2001) 051302): the packing
fraction in the bulk and Bagnold's velocity profile.

    python tools/bench_silbert.py [--angle 22] [--layers 20] [--time 100] [--threads 2]

Silbert et al.'s law and units: kn = 2e5, kt = 2/7 kn, gamma_n = 50, gamma_t = gamma_n / 2
(tangential damping on, unlike LAMMPS' benchmark), mu = 0.5, d = 1, m = 1 (density 6/pi:
e = 0.88 between two spheres), gravity 1, dt = 1e-4 (LJ-style units taken as SI numbers),
in a cell periodic along x and y of 10 d x 10 d on a rough base: fixed spheres
at random positions on the floor, two per d^2 (they may overlap: two fixed spheres have no
contact), under ``layers`` d of flowing spheres. The flow starts from a loose lattice and
runs ``time`` (s) at ``angle`` degrees; the profiles are averaged over the snapshots of its
last quarter in slabs of d/2: the packing fraction phi(z) (each sphere's volume counted in
the slab of its centre) and the mean velocity v_x(z). Silbert et al. found, for steady
flows in this range, a bulk packing fraction nearly independent of depth (0.58 to 0.55 as
the angle goes from 20 to 26 degrees) and Bagnold's profile v(z) = A (h^1.5 - (h - z)^1.5)
(z above the base, h the flow height), which is fitted here (A and h free; R^2 reported).

Writes benchmarks/flows_silbert.md, benchmarks/flows_silbert.png and
benchmarks/flows_silbert.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchinfo import ROOT, command_line, header, loop_rate  # noqa: E402
from bench_chute import DT, GAMMA_N, KN, MU, SKIN  # noqa: E402

WORK = ROOT / "out" / "bench_silbert"
L = 10.0               # cell edge along x and y (diameters)


def write_inputs(folder: Path, angle: float, layers: int, end: float, seed: int = 3) -> dict:
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    nb = int(2 * L * L)
    base = np.column_stack([rng.random(nb) * L, rng.random(nb) * L, 0.5 + 0.2 * rng.random(nb)])
    g = np.arange(int(L)) + 0.5
    bx, by, bz = np.meshgrid(g, g, 2.0 + 1.05 * np.arange(layers), indexing="ij")
    bed = np.column_stack([bx.ravel(), by.ravel(), bz.ravel()])
    v = 0.05 * rng.standard_normal(bed.shape)
    for name, x, vel in (("base", base, np.zeros_like(base)), ("bed", bed, v)):
        with h5py.File(folder / f"{name}.h5", "w") as f:
            f["x"] = x
            f["radius"] = np.full(len(x), 0.5)
            f["v"] = vel
            f["omega"] = np.zeros_like(x)
    a = math.radians(angle)
    steps = int(round(end / DT))
    scene = {
        "name": "silbert",
        "domain": {"lo": [0.0, 0.0, 0.0], "hi": [L, L, float(layers) * 1.05 + 40.0],
                   "periodic": ["x", "y"]},
        "materials": {"lj": {"density": 6.0 / math.pi, "youngs_modulus": 1.0e5,
                             "poisson_ratio": 0.25}},
        "contact": {"law": "linear", "stiffness": {"normal": KN},
                    "damping": {"normal": GAMMA_N}, "friction": MU,
                    "tangential_damping": True, "coulomb_cap": "total",
                    "clip_attraction": False},
        "walls": {"box": True},
        "gravity": [math.sin(a), 0.0, -math.cos(a)],
        "time": {"dt": DT, "steps": steps},
        "neighbour": {"skin": SKIN},
        "particles": [{"file": {"path": "base.h5", "material": "lj"}, "fixed": True},
                      {"file": {"path": "bed.h5", "material": "lj"}}],
        "output": {"snapshots": {"every": max(steps // 40, 1)}, "thermo": max(steps // 40, 1)},
    }
    (folder / "silbert.yaml").write_text(yaml.safe_dump(scene, sort_keys=False))
    return {"base": nb, "bed": len(bed), "steps": steps}


def profiles(folder: Path, n_base: int):
    """(z centres, phi, v_x, snapshots used) from the last quarter's snapshots."""
    with h5py.File(folder / "run" / "snapshots.h5") as f:
        names = sorted(f["snapshots"], key=int)
        use = names[-max(len(names) // 4, 1):]
        edges = np.arange(0.0, 60.0, 0.5)
        vol = np.zeros(len(edges) - 1)
        mom = np.zeros(len(edges) - 1)
        cnt = np.zeros(len(edges) - 1)
        for k in use:
            g = f["snapshots"][k]
            free = g["id"][:] >= n_base
            z = g["x"][:, 2][free]
            r = g["radius"][:][free]
            vx = g["v"][:, 0][free]
            idx = np.digitize(z, edges) - 1
            ok = (idx >= 0) & (idx < len(vol))
            np.add.at(vol, idx[ok], 4.0 / 3.0 * math.pi * r[ok] ** 3)
            np.add.at(mom, idx[ok], vx[ok])
            np.add.at(cnt, idx[ok], 1)
    zc = 0.5 * (edges[1:] + edges[:-1])
    phi = vol / (len(use) * L * L * 0.5)
    vmean = np.where(cnt > 0, mom / np.maximum(cnt, 1), np.nan)
    return zc, phi, vmean, len(use)


def bagnold_fit(z, v):
    """(A, h, R^2) of v = A (h^1.5 - (h - z)^1.5) over the slabs, by a scan over h."""
    best = None
    for h in np.linspace(z.max() * 0.8, z.max() * 1.3, 200):
        basis = h ** 1.5 - np.clip(h - z, 0.0, None) ** 1.5
        a = float(basis @ v / (basis @ basis))
        res = v - a * basis
        r2 = 1.0 - float(res @ res) / float(((v - v.mean()) ** 2).sum())
        if best is None or r2 > best[2]:
            best = (a, float(h), r2)
    return best


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--angle", type=float, default=22.0)
    ap.add_argument("--layers", type=int, default=20)
    ap.add_argument("--time", type=float, default=100.0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "benchmarks"))
    args = ap.parse_args()
    info = write_inputs(WORK, args.angle, args.layers, args.time)
    env = dict(os.environ, NUMBA_NUM_THREADS=str(args.threads))
    res = subprocess.run([sys.executable, "-m", "demflow", "run", "silbert.yaml", "--out", "run",
                          "--quiet", "--overwrite", "--threads", str(args.threads)], cwd=WORK,
                         env=env, capture_output=True, text=True, timeout=36000)
    if res.returncode != 0:
        sys.exit(res.stderr[-3000:])
    seconds, rate = loop_rate((WORK / "run" / "log.txt").read_text())
    zc, phi, vx, used = profiles(WORK, info["base"])
    base_top = 1.2                       # the base's spheres reach z = 0.7 + 0.5
    flow = (phi > 0.05) & (zc > base_top) & np.isfinite(vx)
    z0 = zc[flow] - base_top
    bulk = flow & (zc > base_top + 3.0)
    top = zc[flow].max()
    bulk &= zc < top - 3.0
    a, h, r2 = bagnold_fit(z0, vx[flow])
    result = {"angle": args.angle, "time": args.time, "base": info["base"], "free": info["bed"],
              "phi_bulk": float(phi[bulk].mean()), "phi_bulk_std": float(phi[bulk].std()),
              "bagnold_A": a, "bagnold_h": h, "bagnold_r2": r2, "snapshots": used,
              "seconds": seconds, "rate": rate}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "flows_silbert.json").write_text(json.dumps(result, indent=1))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(9, 4), sharey=True)
    ax[0].plot(phi[flow], zc[flow], "o-", ms=3)
    ax[0].set(xlabel="packing fraction", ylabel="height above the floor (d)")
    ax[1].plot(vx[flow], zc[flow], "o", ms=3, label="demflow")
    basis = h ** 1.5 - np.clip(h - z0, 0.0, None) ** 1.5
    ax[1].plot(a * basis, zc[flow], "-", label=f"Bagnold fit, R$^2$ = {r2:.4f}")
    ax[1].set(xlabel="mean v_x (d per time unit)")
    ax[1].legend()
    fig.suptitle(f"Steady chute flow at {args.angle:g} degrees (last quarter of {args.time:g})")
    fig.tight_layout()
    fig.savefig(out / "flows_silbert.png", dpi=110)
    text = "\n".join([
        "# Flows: steady chute flow against Silbert et al. (2001)", "", header(command_line()),
        f"- threads: {args.threads}", "", (__doc__.split("\n\n")[2]).replace("\n", " "), "",
        f"{info['base']} fixed and {info['bed']} free spheres, {info['steps']:,} steps "
        f"({seconds:.0f} s, {rate:.3g} particle-steps/s).", "",
        "| quantity | demflow | Silbert et al. 2001 |", "|---|---|---|",
        f"| bulk packing fraction | {result['phi_bulk']:.3f} (std over slabs "
        f"{result['phi_bulk_std']:.3f}) | about 0.58 (20 deg) to 0.55 (26 deg) |",
        f"| Bagnold fit of v_x(z), R^2 | {r2:.4f} (h = {h:.1f} d, A = {a:.3g}) | "
        f"Bagnold's profile |", "", "![profiles](flows_silbert.png)", ""])
    (out / "flows_silbert.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
