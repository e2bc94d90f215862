"""Steady chute flow against Silbert et al. (Phys. Rev. E 64 (2001) 051302): the packing
fraction in the bulk and Bagnold's velocity profile.

    python tools/bench_silbert.py [--angle 22] [--layers 20] [--time 150] [--lx 20] [--ly 10]
        [--settle 20] [--cut 2] [--threads 2] [--device cpu] [--reuse-bed] [--analyse]

Silbert et al.'s linear law and units: kn = 2e5, kt = 2/7 kn, gamma_n = 50, no tangential
damping (as LAMMPS' bench/in.chute, which follows this setup), mu = 0.5, d = 1, m = 1
(density 6/pi: e = 0.88 between two spheres), gravity 1, dt = 1e-4 (LJ-style units taken as
SI numbers), in a cell periodic along x and y of lx d x ly d (Silbert et al.: 20 d x 10 d)
on Silbert et al.'s rough base, a frozen slice of a random packing: spheres started
disordered (random, non-overlapping, at a packing fraction of 0.25) are poured onto a
smooth floor under vertical gravity for ``settle`` time units; the spheres centred between
``cut`` and ``cut`` + 1.2 d are then fixed (above the layers that the flat floor orders; two
fixed spheres have no contact), those below are removed, and the rest, about ``layers`` d of
them, flow from rest under gravity tilted by ``angle`` degrees for ``time`` time units. The profiles are averaged over the snapshots of its last quarter in slabs of d/2: the packing fraction phi(z) (the part of each
sphere's volume inside the slab) and the mean velocity v_x(z) of the spheres centred in it.
Silbert et al. found, for steady flows in this range, a bulk packing fraction nearly
independent of depth (about 0.58 at 20 degrees to 0.55 at 26) and Bagnold's profile
v(z) = A (h^1.5 - (h - z)^1.5) (z above the base, h the flow height), which is fitted here
with a slip velocity v0 at the base added (A, h and v0 free; R^2 reported). Steadiness:
the kinetic energy of the last quarter against the third.

Writes benchmarks/flows_silbert.md, benchmarks/flows_silbert.png and
benchmarks/flows_silbert.json (``--name`` renames them).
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


def loop_time(log: str) -> tuple[float, float]:
    """(seconds, particle-steps/s) of the time loop over every part of a run: a run stopped
    by a signal and resumed from its checkpoint logs a ``done:`` line for each part."""
    parts = re.findall(r"done: ([\d,]+) steps in ([\d.]+) s \(([\d.e+]+) particle-steps/s",
                       log)
    if not parts:
        return loop_rate(log)       # its error names the log
    seconds = sum(float(t) for _, t, _ in parts)
    work = sum(float(t) * float(r) for _, t, r in parts)
    return seconds, work / seconds


def _scene(name: str, lx: float, ly: float, top: float, gravity, steps: int, sources,
           snapshots: int, dt: float) -> dict:
    """Silbert et al.'s law and units in a cell periodic along x and y, over a floor."""
    return {
        "name": name,
        "domain": {"lo": [0.0, 0.0, 0.0], "hi": [lx, ly, top], "periodic": ["x", "y"]},
        "materials": {"lj": {"density": 6.0 / math.pi, "youngs_modulus": 1.0e5,
                             "poisson_ratio": 0.25}},
        "contact": {"law": "linear", "stiffness": {"normal": KN},
                    "damping": {"normal": GAMMA_N}, "friction": MU,
                    "tangential_damping": False, "coulomb_cap": "total",
                    "clip_attraction": False},
        "walls": {"box": True},
        "gravity": list(gravity),
        "time": {"dt": dt, "steps": steps},
        "neighbour": {"skin": SKIN},
        "particles": sources,
        "output": {"snapshots": {"every": max(steps // snapshots, 1)},
                   "thermo": max(steps // 40, 1)},
    }


def _write_spheres(path: Path, x, v, omega) -> None:
    with h5py.File(path, "w") as f:
        f["x"] = x
        f["radius"] = np.full(len(x), 0.5)
        f["v"] = v
        f["omega"] = omega


def write_settle(folder: Path, layers: int, lx: float, ly: float, settle: float,
                 cut: float, dt: float, seed: int = 3) -> int:
    """The bed, base included, poured from a disordered start onto the floor under
    vertical gravity: about ``layers`` + ``cut`` + 1.2 d of spheres at a packing fraction
    of 0.57."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    n = int(round((layers + cut + 1.2) * lx * ly * 0.57 / (math.pi / 6.0)))
    x = random_loose(n, lx, ly, 0.0, 0.25, rng)
    _write_spheres(folder / "loose.h5", x, 0.05 * rng.standard_normal(x.shape), np.zeros_like(x))
    steps = int(round(settle / dt))
    scene = _scene("silbert_settle", lx, ly, float(x[:, 2].max()) + 2.0, (0.0, 0.0, -1.0),
                   steps, [{"file": {"path": "loose.h5", "material": "lj"}}], 2, dt)
    (folder / "settle.yaml").write_text(yaml.safe_dump(scene, sort_keys=False))
    return n


def write_flow(folder: Path, angle: float, end: float, lx: float, ly: float,
               cut: float, dt: float, thickness: float = 1.2) -> dict:
    """Silbert et al.'s rough base from the settled bed: a slice of it, ``thickness`` d thick
    from the height ``cut`` (d) up, away from the layering that the flat floor orders, is
    fixed; the spheres below the slice are removed and the rest flow at ``angle`` degrees for
    ``end`` time units. The bed is lowered so that the slice rests just above the floor."""
    with h5py.File(folder / "settle" / "snapshots.h5") as f:
        last = f["snapshots"][max(f["snapshots"], key=int)]
        x, v, omega = last["x"][:], last["v"][:], last["omega"][:]
    keep = x[:, 2] >= cut
    x, v, omega = x[keep], v[keep], omega[keep]
    below = x[:, 2] < cut + thickness
    # the lowest fixed sphere 0.01 d clear of the floor (the fixed base holds the bed)
    x[:, 2] -= x[below, 2].min() - 0.51
    _write_spheres(folder / "base.h5", x[below], np.zeros_like(x[below]),
                   np.zeros_like(x[below]))
    _write_spheres(folder / "bed.h5", x[~below], v[~below], omega[~below])
    a = math.radians(angle)
    steps = int(round(end / dt))
    scene = _scene("silbert", lx, ly, float(x[:, 2].max()) + 10.0,
                   (math.sin(a), 0.0, -math.cos(a)), steps,
                   [{"file": {"path": "base.h5", "material": "lj"}, "fixed": True},
                    {"file": {"path": "bed.h5", "material": "lj"}}], 40, dt)
    # the settled bed's contacts overlap by up to a few 1e-3 of a radius (the weight of ~20
    # layers on kn), which the initial check would take for a bad input
    scene["checks"] = {"max_initial_overlap": 0.02}
    # a long approach to a steady flow: resumable (`demflow resume`, also with --steps to
    # run it further), and a SIGTERM keeps what has been run
    scene["output"]["checkpoints"] = {"every": max(steps // 20, 1), "keep": 2}
    (folder / "silbert.yaml").write_text(yaml.safe_dump(scene, sort_keys=False))
    return {"base": int(below.sum()), "bed": int((~below).sum()), "steps": steps,
            "base_top": float(x[below, 2].max()) + 0.5}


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


def fixed_h_fit(z, v, h):
    """(A, v0, R^2) of v = v0 + A (h^1.5 - (h - z)^1.5) with h given (the measured flow
    height), by least squares."""
    basis = h ** 1.5 - np.clip(h - z, 0.0, None) ** 1.5
    ones = np.ones_like(z)
    (v0, a), *_ = np.linalg.lstsq(np.column_stack([ones, basis]), v, rcond=None)
    res = v - v0 - a * basis
    return float(a), float(v0), 1.0 - float(res @ res) / float(((v - v.mean()) ** 2).sum())


def linear_fit(z, v):
    """R^2 of the straight line through v(z) (the profile of a thin, creeping pile)."""
    coef = np.polyfit(z, v, 1)
    res = v - np.polyval(coef, z)
    return 1.0 - float(res @ res) / float(((v - v.mean()) ** 2).sum())


def surface_height(zc, phi, bulk_phi, base_top):
    """Height of the free surface above the base's top: where phi(z) falls to half the bulk
    packing fraction, interpolated between slabs."""
    above = np.nonzero((zc > base_top) & (phi < 0.5 * bulk_phi))[0]
    k = above[0]
    z0, z1, p0, p1 = zc[k - 1], zc[k], phi[k - 1], phi[k]
    return float(z0 + (0.5 * bulk_phi - p0) * (z1 - z0) / (p1 - p0)) - base_top


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--angle", type=float, default=22.0)
    ap.add_argument("--layers", type=int, default=20)
    ap.add_argument("--time", type=float, default=150.0)
    ap.add_argument("--lx", type=float, default=20.0, help="cell length along the flow (d)")
    ap.add_argument("--ly", type=float, default=10.0, help="cell width (d)")
    ap.add_argument("--settle", type=float, default=20.0,
                    help="time of the pour under vertical gravity (time units)")
    ap.add_argument("--cut", type=float, default=2.0,
                    help="the fixed base is the settled bed's slice from this height (d) up")
    ap.add_argument("--dt", type=float, default=DT,
                    help="time step (time units; Silbert et al.: 1e-4, a 50th of the "
                         "collision time 5.0e-3)")
    ap.add_argument("--work", default=str(WORK),
                    help="folder of the runs (the bed that --reuse-bed reuses)")
    ap.add_argument("--name", default="flows_silbert",
                    help="the results' file names in --out (.md, .png, .json)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--device", choices=("cpu", "cuda"), default="cpu",
                    help="where the kernels run (a few thousand spheres: a GPU runs the "
                         "long approach to a steady flow in minutes)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks"))
    ap.add_argument("--reuse-bed", action="store_true",
                    help="no pour: the bed settled by the last run (an angle scan pours once)")
    ap.add_argument("--analyse", action="store_true",
                    help="no run: the profiles of the last run of the same arguments")
    args = ap.parse_args()
    work = Path(args.work)
    env = dict(os.environ, NUMBA_NUM_THREADS=str(args.threads))

    def run(scene: str, out: str) -> None:
        cmd = [sys.executable, "-m", "demflow", "run", scene, "--out", out, "--quiet",
               "--overwrite", "--threads", str(args.threads), "--device", args.device]
        res = subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True,
                             timeout=36000)
        if res.returncode != 0:
            sys.exit(res.stderr[-3000:])

    if not (args.analyse or args.reuse_bed):
        write_settle(work, args.layers, args.lx, args.ly, args.settle, args.cut, args.dt)
        run("settle.yaml", "settle")
    info = write_flow(work, args.angle, args.time, args.lx, args.ly, args.cut, args.dt)
    if not args.analyse:
        run("silbert.yaml", "run")
    log = (work / "run" / "log.txt").read_text()
    seconds, rate = loop_time(log)
    thermo = np.array([[float(t), float(k)] for t, k in re.findall(
        r"^thermo:\s+[\d,]+\s+([\d.e+-]+)\s+([-\d.e+]+)", log, re.M)])
    ke = thermo[:, 1]
    q = len(ke) // 4
    steady = float(ke[-q:].mean() / ke[-2 * q:-q].mean())     # last quarter over the third
    zc, phi, vx, used = profiles(work, info["base"], args.lx, args.ly)
    base_top = info["base_top"]           # the highest fixed sphere's top
    flow = (phi > 0.05) & (zc > base_top) & np.isfinite(vx)
    z0 = zc[flow] - base_top
    bulk = flow & (zc > base_top + 3.0)
    top = zc[flow].max()
    bulk &= zc < top - 3.0
    a, h, v0, r2 = bagnold_fit(z0, vx[flow])
    h_s = surface_height(zc, phi, float(phi[bulk].mean()), base_top)
    a_s, v0_s, r2_s = fixed_h_fit(z0, vx[flow], h_s)
    r2_lin = linear_fit(z0, vx[flow])
    result = {"angle": args.angle, "time": args.time, "base": info["base"], "free": info["bed"],
              "phi_bulk": float(phi[bulk].mean()), "phi_bulk_std": float(phi[bulk].std()),
              "bagnold_A": a, "bagnold_h": h, "bagnold_slip": v0, "bagnold_r2": r2,
              "surface_h": h_s, "bagnold_surface_A": a_s, "bagnold_surface_slip": v0_s,
              "bagnold_surface_r2": r2_s, "linear_r2": r2_lin, "snapshots": used,
              "seconds": seconds, "rate": rate, "ke_last_over_third_quarter": steady,
              "ke_per_sphere_last_quarter": float(ke[-q:].mean() / info["bed"])}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{args.name}.json").write_text(json.dumps(result, indent=1))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 4), gridspec_kw={"width_ratios": [1, 1, 1.2]})
    ax[2].semilogy(thermo[:, 0], ke / info["bed"], "-")
    ax[2].axvspan(thermo[-q, 0], thermo[-1, 0], color="0.9", label="profiles averaged")
    ax[2].set(xlabel="time (time units)", ylabel="translational KE per free sphere (J)")
    ax[2].legend()
    ax[1].sharey(ax[0])
    ax[0].plot(phi[flow], zc[flow], "o-", ms=3)
    ax[0].set(xlabel="packing fraction", ylabel="height above the floor (d)")
    ax[1].plot(vx[flow], zc[flow], "o", ms=3, label="demflow")
    basis = h ** 1.5 - np.clip(h - z0, 0.0, None) ** 1.5
    ax[1].plot(v0 + a * basis, zc[flow], "-", label=f"Bagnold fit, R$^2$ = {r2:.4f}")
    basis_s = h_s ** 1.5 - np.clip(h_s - z0, 0.0, None) ** 1.5
    ax[1].plot(v0_s + a_s * basis_s, zc[flow], "--",
               label=f"Bagnold, h = {h_s:.1f} d measured, R$^2$ = {r2_s:.4f}")
    ax[1].axhline(base_top + h_s, color="0.6", lw=0.8)
    ax[1].set(xlabel="mean v_x (d per time unit)")
    ax[1].legend(loc="lower right")
    fig.suptitle(f"Chute flow at {args.angle:g} degrees (last quarter of {args.time:g}; kinetic "
                 f"energy of the last quarter / the third's: {steady:.3f})")
    fig.tight_layout()
    fig.savefig(out / f"{args.name}.png", dpi=110)
    text = "\n".join([
        "# Flows: steady chute flow against Silbert et al. (2001)", "", header(command_line()),
        f"- threads: {args.threads}, device: {args.device}; dt = {args.dt:g}; cell "
        f"{args.lx:g} d x {args.ly:g} d, {args.layers} d of free spheres, {args.angle:g} degrees",
        "", (__doc__.split("\n\n")[2]).replace("\n", " "), "",
        f"{info['base']} fixed and {info['bed']} free spheres, {info['steps']:,} steps "
        f"({seconds:.0f} s, {rate:.3g} particle-steps/s).", "",
        "| quantity | demflow | Silbert et al. 2001 |", "|---|---|---|",
        f"| bulk packing fraction | {result['phi_bulk']:.3f} (std over slabs "
        f"{result['phi_bulk_std']:.3f}) | about 0.58 (20 deg) to 0.55 (26 deg) |",
        f"| Bagnold fit of v_x(z), R^2 | {r2:.4f} (h = {h:.1f} d, A = {a:.3g}, slip at the "
        f"base v0 = {v0:.3g}) | "
        f"Bagnold's profile |",
        f"| Bagnold's profile with h the measured flow height ({h_s:.1f} d: phi at half the "
        f"bulk's), R^2 | {r2_s:.4f} (A = {a_s:.3g}, v0 = {v0_s:.3g}) | Bagnold's profile |",
        f"| a straight line, R^2 | {r2_lin:.4f} | (the profile of a pile near its stopping "
        f"height) |", "",
        f"Steadiness: the kinetic energy of the last quarter is {steady:.3f} times the "
        f"third's ({result['ke_per_sphere_last_quarter']:.3g} J per free sphere).", "",
        f"![profiles]({args.name}.png)", ""])
    (out / f"{args.name}.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
