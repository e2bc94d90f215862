"""Discharge of a flat-bottomed silo through circular orifices, against Beverloo's law.

    W = C rho_b sqrt(g) (D - k d)^(5/2)        (Beverloo, Leniger and van de Velde 1961)

The silo is an analytic cylinder of radius 30 mm standing on a bottom plate, a triangle mesh
(an annulus around the orifice of diameter D); a shutter (a plane under the plate) holds the
particles while they settle from a lattice, then moves down at 1 m/s to become the floor
that catches the discharge. About 7,800 spheres, d uniform in [2.4, 3.0] mm (mean 2.7 mm),
E = 5 MPa, e = 0.5, mu = 0.5, rolling friction 0.02, dt = 25 us (0.14 T_R). For each
D/d the mass below the plate is sampled every 10 ms; W is the slope of a straight line fitted
to it from t = 0.55 s (0.3 s after the shutter opened: the smallest orifice needs 0.25 s to
start flowing) while the silo still holds more than 40 % of its particles. A straight line through
W^(2/5) against D gives C and k; rho_b is the settled bed's mass over its volume (radius 30 mm,
height the 95th percentile of the centres' heights plus d/2).

    python tools/bench_beverloo.py [--ratios 4 5.5 7 8.5] [--jobs 2] [--threads 1]

writes benchmarks/geometry.md (the Beverloo section), benchmarks/beverloo.png and
benchmarks/beverloo_runs.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchinfo import ROOT, command_line, header  # noqa: E402

SILO_R = 0.03          # m
D_MEAN = 0.0027        # m, the mean diameter
RHO = 2500.0           # kg/m^3
G = 9.81
DT = 2.5e-5            # s
T_OPEN = 0.25          # s: the shutter opens
T_END = 1.05           # s
T_FIT = 0.55           # s: the fits start here (the smallest orifice starts late, by arching)
SAMPLE = 400           # steps between samples (10 ms)


def plate(orifice_radius: float, outer: float = 0.036, segments: int = 48, rings: int = 4):
    """An annulus in z = 0 from the orifice to ``outer`` (m), as triangles (T, 3, 3)."""
    phi = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
    radii = np.linspace(orifice_radius, outer, rings + 1)
    tri = []
    for r0, r1 in zip(radii[:-1], radii[1:]):
        for a in range(segments):
            b = (a + 1) % segments
            p = [(r * math.cos(phi[k]), r * math.sin(phi[k]), 0.0) for r, k in
                 ((r0, a), (r0, b), (r1, a), (r1, b))]
            tri += [[p[0], p[1], p[2]], [p[1], p[3], p[2]]]
    return np.asarray(tri)


def scene(ratio: float, mesh_file: str) -> dict:
    cell = 0.003
    half = 0.021                       # the lattice's square inscribed in the silo
    return {
        "name": f"beverloo-{ratio:g}",
        "domain": {"lo": [-0.037, -0.037, -0.1], "hi": [0.037, 0.037, 0.2]},
        "materials": {"beads": {"density": RHO, "youngs_modulus": 5.0e6, "poisson_ratio": 0.25}},
        "contact": {"law": "hertz_mindlin", "restitution": 0.5, "friction": 0.5,
                    "rolling_friction": 0.02},
        "walls": {
            "box": True,                # the floor and the sides below the silo
            "cylinders": [{"point": [0, 0, 0], "axis": [0, 0, 1], "radius": SILO_R,
                           "inside": True, "length": [0.0, 0.2]}],
            "meshes": [{"file": mesh_file}],
            # the shutter: under the plate until T_OPEN, then down to z = -0.09 m
            "planes": [{"point": [0, 0, -1e-4], "normal": [0, 0, 1],
                        "motion": {"velocity": [0, 0, -1.0], "start": T_OPEN,
                                   "stop": T_OPEN + 0.09}}],
        },
        "gravity": [0.0, 0.0, -G],
        "time": {"dt": DT, "end_time": T_END},
        "neighbour": {"skin": 0.0006},
        "particles": [{"lattice": {
            "region": {"lo": [-half, -half, 0.004], "hi": [half, half, 0.004 + 40 * cell]},
            "cells": [14, 14, 40],
            "radius": {"kind": "uniform", "min": 0.0012, "max": 0.0015},
            "speed": [0.0, 0.05], "seed": 7, "material": "beads"}}],
        "output": {"snapshots": {"every": SAMPLE}, "thermo": 4000},
    }


def run_one(ratio: float, workdir: Path, threads: int) -> dict:
    sys.path.insert(0, str(ROOT / "tests" / "geometry"))
    from meshes import write_stl

    d_orifice = ratio * D_MEAN
    sub = workdir / f"D{ratio:g}"
    sub.mkdir(parents=True, exist_ok=True)
    write_stl(sub / "plate.stl", plate(0.5 * d_orifice))
    path = sub / "scene.yaml"
    path.write_text(yaml.safe_dump(scene(ratio, "plate.stl"), sort_keys=False))
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads), PYTHONUNBUFFERED="1")
    res = subprocess.run([sys.executable, "-m", "demflow", "run", str(path), "--out",
                          str(sub / "out"), "--quiet", "--threads", str(threads)],
                         capture_output=True, text=True, env=env, timeout=6 * 3600)
    if res.returncode != 0:
        raise SystemExit(f"D/d = {ratio}: {res.stderr[-3000:]}")
    rate = [line for line in res.stderr.splitlines() if line.startswith("done:")][0]
    return {"ratio": ratio, "D": d_orifice, **measure(sub / "out" / "snapshots.h5"),
            "done": rate}


def measure(path: Path) -> dict:
    import h5py

    times, below, mass_total = [], [], None
    rho_b = None
    with h5py.File(path) as f:
        for name in sorted(f["snapshots"], key=int):
            g = f["snapshots"][name]
            t = float(g.attrs["time"])
            x = g["x"][()]
            r = g["radius"][()]
            m = RHO * 4.0 / 3.0 * math.pi * r ** 3
            mass_total = float(m.sum())
            times.append(t)
            below.append(float(m[x[:, 2] < 0.0].sum()))
            if rho_b is None and t >= T_OPEN - 1e-9:
                inside = x[:, 2] > 0.0
                height = float(np.percentile(x[inside, 2], 95)) + 0.5 * D_MEAN
                rho_b = float(m[inside].sum()) / (math.pi * SILO_R ** 2 * height)
    t = np.array(times)
    w = np.array(below)
    return {**steady_rate(t, w, mass_total), "rho_b": rho_b, "mass_total": mass_total,
            "t": t.tolist(), "below": w.tolist()}


def steady_rate(t, w, mass_total) -> dict:
    """The slope (kg/s) of the mass discharged from T_FIT on, while more than 40 % of the
    mass is in the silo."""
    t, w = np.asarray(t), np.asarray(w)
    sel = (t >= T_FIT - 1e-9) & (w < 0.6 * mass_total)
    slope, intercept = np.polyfit(t[sel], w[sel], 1)
    resid = w[sel] - (slope * t[sel] + intercept)
    return {"W": float(slope), "samples": int(sel.sum()),
            "fit_rms_kg": float(np.sqrt(np.mean(resid ** 2)))}


def fit(runs):
    """C and k from the straight line W^(2/5) = (C rho_b sqrt g)^(2/5) (D - k d)."""
    d = np.array([r["D"] for r in runs])
    y = np.array([r["W"] for r in runs]) ** 0.4
    slope, intercept = np.polyfit(d, y, 1)
    rho_b = float(np.mean([r["rho_b"] for r in runs]))
    k = -intercept / slope / D_MEAN
    c = slope ** 2.5 / (rho_b * math.sqrt(G))
    resid = y - (slope * d + intercept)
    r2 = 1.0 - float(np.sum(resid ** 2) / np.sum((y - y.mean()) ** 2))
    return {"C": float(c), "k": float(k), "rho_b": rho_b, "r2": r2,
            "slope": float(slope), "intercept": float(intercept)}


def plot(runs, f, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    for r in runs:
        t = np.array(r["t"])
        a.plot(t, np.array(r["below"]) * 1e3, label=f"D/d = {r['ratio']:g}")
    a.axvline(T_OPEN, color="grey", lw=0.8, ls="--")
    a.axvspan(T_FIT, T_END, color="grey", alpha=0.1, lw=0)
    a.set_xlabel("time (s)")
    a.set_ylabel("mass discharged (g)")
    a.set_title("discharge (shutter opens at the dashed line; fits: shaded)")
    a.legend()
    d = np.array([r["D"] for r in runs])
    y = np.array([r["W"] for r in runs]) ** 0.4
    b.plot(d * 1e3, y, "o", label="demflow")
    dd = np.linspace(0, d.max() * 1.1, 50)
    b.plot(dd * 1e3, f["slope"] * dd + f["intercept"], "-",
           label=f"fit: C = {f['C']:.3f}, k = {f['k']:.2f}")
    b.set_xlim(0, None)
    b.set_ylim(0, None)
    b.set_xlabel("orifice diameter D (mm)")
    b.set_ylabel("W^(2/5) ((kg/s)^(2/5))")
    b.set_title("Beverloo: W^(2/5) linear in D")
    b.legend()
    fig.suptitle(f"flat-bottomed silo, d = {D_MEAN * 1e3:g} mm, rho_b = {f['rho_b']:.0f} kg/m^3")
    fig.tight_layout()
    fig.savefig(out, dpi=120)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ratios", type=float, nargs="+", default=[4.0, 5.5, 7.0, 8.5])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=str(ROOT / "benchmarks"))
    ap.add_argument("--refit", action="store_true",
                    help="fit the samples of the last run's beverloo_runs.json again")
    args = ap.parse_args()
    out = Path(args.out)
    if args.refit:
        stored = json.loads((out / "beverloo_runs.json").read_text())
        runs, head = stored["runs"], stored["header"]
        head += f"\n- fitted again: `{command_line()}`"
        for r in runs:
            r.update(steady_rate(r["t"], r["below"], r["mass_total"]))
    else:
        head = header(command_line()) + f"\n- {args.jobs} runs at a time, {args.threads} thread(s) each"
        with tempfile.TemporaryDirectory() as tmp:
            with ThreadPoolExecutor(args.jobs) as pool:
                runs = list(pool.map(lambda q: run_one(q, Path(tmp), args.threads),
                                     args.ratios))
    f = fit(runs)
    (out / "beverloo_runs.json").write_text(json.dumps({"header": head, "fit": f, "runs": runs},
                                                       indent=1))
    plot(runs, f, out / "beverloo.png")
    lines = ["## Hopper discharge against Beverloo", "", head, "",
             (__doc__.split("\n\n")[1]).replace("\n", " "), "",
             "| D/d | D (mm) | W (kg/s) | rho_b (kg/m^3) | samples | fit rms (g) | run |",
             "|---|---|---|---|---|---|---|"]
    for r in runs:
        lines.append(f"| {r['ratio']:g} | {r['D'] * 1e3:.2f} | {r['W']:.4g} | {r['rho_b']:.0f} "
                     f"| {r['samples']} | {r['fit_rms_kg'] * 1e3:.2f} | "
                     f"{r['done'].split('(')[1].split(';')[0]} |")
    lines += ["", f"Fit of W^(2/5) against D: C = {f['C']:.3f}, k = {f['k']:.2f} (R^2 = "
              f"{f['r2']:.4f}); the usual ranges are C = 0.55-0.65 and k = 1.3-2 (Nedderman "
              f"1992). ![Beverloo](beverloo.png)", ""]
    text = "\n".join(lines) + "\n"
    (out / "beverloo.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
