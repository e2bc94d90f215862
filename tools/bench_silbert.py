"""Steady chute flow against Silbert et al. (Phys. Rev. E 64 (2001) 051302): the packing
fraction in the bulk and Bagnold's velocity profile.

    python tools/bench_silbert.py [--angle 24] [--layers 20] [--time 150] [--lx 20] [--ly 10]
        [--threads 2]

Silbert et al.'s linear law and units: kn = 2e5, kt = 2/7 kn, gamma_n = 50, no tangential
damping (as LAMMPS' bench/in.chute, which follows this setup), mu = 0.5, d = 1, m = 1
(density 6/pi: e = 0.88 between two spheres), gravity 1, dt = 1e-4 (LJ-style units taken as
SI numbers), in a cell periodic along x and y of lx d x ly d (Silbert et al.: 20 d x 10 d)
on a rough base: fixed spheres at random positions on the floor, two per d^2 (they may
overlap: two fixed spheres have no contact), under about ``layers`` d of flowing spheres
(the number that fills that depth at a packing fraction of 0.57). The free spheres start
disordered (random, non-overlapping, at a packing fraction of 0.25) and fall onto the base;
the flow runs ``time`` (s) at ``angle`` degrees. The profiles are averaged over the
snapshots of its last quarter in slabs of d/2: the packing fraction phi(z) (the part of each
sphere's volume inside the slab) and the mean velocity v_x(z) of the spheres centred in it.
Silbert et al. found, for steady flows in this range, a bulk packing fraction nearly
independent of depth (about 0.58 at 20 degrees to 0.55 at 26) and Bagnold's profile
v(z) = A (h^1.5 - (h - z)^1.5) (z above the base, h the flow height), which is fitted here
with a slip velocity v0 at the base added (A, h and v0 free; R^2 reported). Steadiness:
the kinetic energy of the last quarter against the third.

Writes benchmarks/flows_silbert.md, benchmarks/flows_silbert.png and
benchmarks/flows_silbert.json.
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

import h5py
import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchinfo import ROOT, command_line, header, loop_rate  # noqa: E402
from bench_chute import DT, GAMMA_N, KN, MU, SKIN  # noqa: E402

WORK = ROOT / "out" / "bench_silbert"


def random_loose(n: int, lx: float, ly: float, z0: float, fraction: float, rng) -> np.ndarray:
    """n centres of unit-diameter spheres, none overlapping (periodic along x and y), placed
    one after the other at uniform random points of a box of packing fraction ``fraction``
    from height z0: a disordered start, so that the flow keeps no memory of a lattice."""
    height = n * (math.pi / 6.0) / (lx * ly * fraction)
    cells = {}
    out = np.empty((n, 3))
    nx, ny = int(lx), int(ly)          # cells of at least one diameter
    k = 0
    while k < n:
        p = rng.random(3) * (lx, ly, height) + (0.0, 0.0, z0 + 0.5)
        c = (int(p[0] / lx * nx), int(p[1] / ly * ny), int((p[2] - z0)))
        ok = True
        for ix in (-1, 0, 1):
            for iy in (-1, 0, 1):
                for iz in (-1, 0, 1):
                    for q in cells.get(((c[0] + ix) % nx, (c[1] + iy) % ny, c[2] + iz), ()):
                        d = out[q] - p
                        d[0] -= lx * round(d[0] / lx)
                        d[1] -= ly * round(d[1] / ly)
                        if d @ d < 1.0:
                            ok = False
        if ok:
            out[k] = p
            cells.setdefault(c, []).append(k)
            k += 1
    return out


def write_inputs(folder: Path, angle: float, layers: int, end: float, lx: float, ly: float,
                 seed: int = 3) -> dict:
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    nb = int(2 * lx * ly)
    base = np.column_stack([rng.random(nb) * lx, rng.random(nb) * ly,
                            0.5 + 0.2 * rng.random(nb)])
    # the free spheres of a bed `layers` d deep at a packing fraction of about 0.57
    n_free = int(round(layers * lx * ly * 0.57 / (math.pi / 6.0)))
    bed = random_loose(n_free, lx, ly, 1.5, 0.25, rng)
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
        "domain": {"lo": [0.0, 0.0, 0.0], "hi": [lx, ly, float(bed[:, 2].max()) + 10.0],
                   "periodic": ["x", "y"]},
        "materials": {"lj": {"density": 6.0 / math.pi, "youngs_modulus": 1.0e5,
                             "poisson_ratio": 0.25}},
        "contact": {"law": "linear", "stiffness": {"normal": KN},
                    "damping": {"normal": GAMMA_N}, "friction": MU,
                    "tangential_damping": False, "coulomb_cap": "total",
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


def slab_volume(zc, r, lo, hi):
    """Volume of each sphere (centre height zc, radius r) between the heights lo and hi:
    pi * integral of (r^2 - t^2) dt over the part of [lo - zc, hi - zc] inside [-r, r]."""
    a = np.clip(lo - zc, -r, r)
    b = np.clip(hi - zc, -r, r)
    return math.pi * (r * r * (b - a) - (b ** 3 - a ** 3) / 3.0)


def profiles(folder: Path, n_base: int, lx: float, ly: float, slab: float = 0.5):
    """(z centres, phi, v_x, snapshots used) from the last quarter's snapshots: phi(z) from
    the part of each sphere's volume inside each slab, v_x(z) the mean over the spheres
    whose centres lie in it."""
    with h5py.File(folder / "run" / "snapshots.h5") as f:
        names = sorted(f["snapshots"], key=int)
        use = names[-max(len(names) // 4, 1):]
        edges = np.arange(0.0, 80.0, slab)
        vol = np.zeros(len(edges) - 1)
        mom = np.zeros(len(edges) - 1)
        cnt = np.zeros(len(edges) - 1)
        for k in use:
            g = f["snapshots"][k]
            free = g["id"][:] >= n_base
            z = g["x"][:, 2][free]
            r = g["radius"][:][free]
            vx = g["v"][:, 0][free]
            for s_ in range(len(vol)):
                vol[s_] += slab_volume(z, r, edges[s_], edges[s_ + 1]).sum()
            idx = np.digitize(z, edges) - 1
            ok = (idx >= 0) & (idx < len(vol))
            np.add.at(mom, idx[ok], vx[ok])
            np.add.at(cnt, idx[ok], 1)
    zc = 0.5 * (edges[1:] + edges[:-1])
    phi = vol / (len(use) * lx * ly * slab)
    vmean = np.where(cnt > 0, mom / np.maximum(cnt, 1), np.nan)
    return zc, phi, vmean, len(use)


def bagnold_fit(z, v):
    """(A, h, v0, R^2) of v = v0 + A (h^1.5 - (h - z)^1.5) over the slabs (v0: the slip at
    the base), by least squares at each h of a scan."""
    best = None
    ones = np.ones_like(z)
    for h in np.linspace(z.max() * 0.6, z.max() * 1.6, 400):
        basis = h ** 1.5 - np.clip(h - z, 0.0, None) ** 1.5
        (v0, a), *_ = np.linalg.lstsq(np.column_stack([ones, basis]), v, rcond=None)
        res = v - v0 - a * basis
        r2 = 1.0 - float(res @ res) / float(((v - v.mean()) ** 2).sum())
        if best is None or r2 > best[3]:
            best = (float(a), float(h), float(v0), r2)
    return best


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--angle", type=float, default=24.0)
    ap.add_argument("--layers", type=int, default=20)
    ap.add_argument("--time", type=float, default=150.0)
    ap.add_argument("--lx", type=float, default=20.0, help="cell length along the flow (d)")
    ap.add_argument("--ly", type=float, default=10.0, help="cell width (d)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "benchmarks"))
    ap.add_argument("--analyse", action="store_true",
                    help="no run: the profiles of the last run of the same arguments")
    args = ap.parse_args()
    info = write_inputs(WORK, args.angle, args.layers, args.time, args.lx, args.ly)
    env = dict(os.environ, NUMBA_NUM_THREADS=str(args.threads))
    cmd = [sys.executable, "-m", "demflow", "run", "silbert.yaml", "--out", "run", "--quiet",
           "--overwrite", "--threads", str(args.threads)]
    res = None if args.analyse else subprocess.run(cmd, cwd=WORK, env=env, capture_output=True,
                                                   text=True, timeout=36000)
    if res is not None and res.returncode != 0:
        sys.exit(res.stderr[-3000:])
    log = (WORK / "run" / "log.txt").read_text()
    seconds, rate = loop_rate(log)
    ke = np.array([float(m) for m in re.findall(r"^thermo:\s+[\d,]+\s+[\d.e+-]+\s+([-\d.e+]+)",
                                                log, re.M)])
    q = len(ke) // 4
    steady = float(ke[-q:].mean() / ke[-2 * q:-q].mean())     # last quarter over the third
    zc, phi, vx, used = profiles(WORK, info["base"], args.lx, args.ly)
    base_top = 1.2                       # the base's spheres reach z = 0.7 + 0.5
    flow = (phi > 0.05) & (zc > base_top) & np.isfinite(vx)
    z0 = zc[flow] - base_top
    bulk = flow & (zc > base_top + 3.0)
    top = zc[flow].max()
    bulk &= zc < top - 3.0
    a, h, v0, r2 = bagnold_fit(z0, vx[flow])
    result = {"angle": args.angle, "time": args.time, "base": info["base"], "free": info["bed"],
              "phi_bulk": float(phi[bulk].mean()), "phi_bulk_std": float(phi[bulk].std()),
              "bagnold_A": a, "bagnold_h": h, "bagnold_slip": v0, "bagnold_r2": r2, "snapshots": used,
              "seconds": seconds, "rate": rate, "ke_last_over_third_quarter": steady,
              "ke_per_sphere_last_quarter": float(ke[-q:].mean() / info["bed"])}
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
    ax[1].plot(v0 + a * basis, zc[flow], "-", label=f"Bagnold fit, R$^2$ = {r2:.4f}")
    ax[1].set(xlabel="mean v_x (d per time unit)")
    ax[1].legend()
    fig.suptitle(f"Chute flow at {args.angle:g} degrees (last quarter of {args.time:g}; kinetic "
                 f"energy of the last quarter / the third's: {steady:.3f})")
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
        f"| Bagnold fit of v_x(z), R^2 | {r2:.4f} (h = {h:.1f} d, A = {a:.3g}, slip at the "
        f"base v0 = {v0:.3g}) | "
        f"Bagnold's profile |", "",
        f"Steadiness: the kinetic energy of the last quarter is {steady:.3f} times the "
        f"third's ({result['ke_per_sphere_last_quarter']:.3g} J per free sphere).", "", "![profiles](flows_silbert.png)", ""])
    (out / "flows_silbert.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
