"""demflow against LIGGGHTS 3.8 on the same scenes, physics, dt, skin and cores.

Builds one initial state per scene, writes it for both codes (a demflow scene that loads an
HDF5 particle file; a LIGGGHTS input and data file with ``pair_style gran model hertz
tangential history``, ``fix wall/gran`` planes for the box, ``fix nve/sphere``, ``fix
gravity``, the same skin), runs the two alternately (A B A B ...) and reports for each
particle-steps/s of the time loop (set-up and compilation excluded), the ratio
demflow/LIGGGHTS (min, median, max), contacts per particle, peak resident memory per
particle, and the per-stage breakdown next to LIGGGHTS' Pair/Neigh/Modify shares.

Scenes: ``seed32k``/``seed256k`` (the reference packing on 40x40x20 and 80x80x40 lattices,
dt 1e-8 s) and ``dense32k``/``dense256k`` (a poured, settled bed, prepared once by
tools/prepare_dense.py and loaded by both codes from the same file).

Physics: demflow runs with ``clip_attraction: false`` and ``coulomb_cap: elastic`` and walls of
the particle material, which is what LIGGGHTS' defaults compute.

    python tools/bench_peers.py [--scenes seed32k dense32k ...] [--pairs 3] [--threads 1]
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import h5py
import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchinfo import ROOT, command_line, header  # noqa: E402

WORK = ROOT / "out" / "peers"
VENV_BIN = Path(sys.executable).parent

MATERIAL = {"density": 2500.0, "youngs_modulus": 5.0e6, "poisson_ratio": 0.25}
GLASS = {"density": 2500.0, "youngs_modulus": 6.3e10, "poisson_ratio": 0.22}


def seed_state(cells):
    from demflow.scenes.lattice import lattice_packing

    x, v, r = lattice_packing((0, 0, 0), (1, 1, 0.5), cells, 0.9, (0.0, 0.1), 2023)
    return x, v, np.zeros_like(x), r


SCENES = {
    "seed32k": dict(kind="seed", cells=(40, 40, 20), material=GLASS, dt=1e-8, steps=1000,
                    friction=0.5, restitution=0.5),
    "seed256k": dict(kind="seed", cells=(80, 80, 40), material=GLASS, dt=1e-8, steps=200,
                     friction=0.5, restitution=0.5),
    "dense32k": dict(kind="dense", bed="dense32k", material=MATERIAL, dt=2.0e-5, steps=500,
                     friction=0.3, restitution=0.3),
    "dense256k": dict(kind="dense", bed="dense256k", material=MATERIAL, dt=1.0e-5, steps=100,
                      friction=0.3, restitution=0.3),
}


def state_of(spec):
    if spec["kind"] == "seed":
        return seed_state(spec["cells"])
    path = ROOT / "out" / "beds" / f"{spec['bed']}.h5"
    if not path.exists():
        sys.exit(f"{path} is missing: run python tools/prepare_dense.py {spec['bed']} first")
    with h5py.File(path) as f:
        return (f["x"][:], f["v"][:], f["omega"][:], f["radius"][:])


def liggghts_material(m, restitution, friction, skin, dt) -> str:
    """The lines of a LIGGGHTS input from read_data to the time step: the particles of
    data.lmp, the skin, one material and ``pair_style gran model hertz tangential history``."""
    hard = "hard_particles yes\n" if m["youngs_modulus"] > 1e9 else ""
    return f"""{hard}read_data data.lmp
neighbor {skin!r} bin
neigh_modify delay 0
fix m1 all property/global youngsModulus peratomtype {m['youngs_modulus']!r}
fix m2 all property/global poissonsRatio peratomtype {m['poisson_ratio']!r}
fix m3 all property/global coefficientRestitution peratomtypepair 1 {restitution!r}
fix m4 all property/global coefficientFriction peratomtypepair 1 {friction!r}
pair_style gran model hertz tangential history
pair_coeff * *
timestep {dt!r}
"""


# the head of every LIGGGHTS input of these benchmarks: granular spheres in SI units, a
# closed box, velocities in the ghosts' messages
LIGGGHTS_HEAD = """atom_style granular
atom_modify map array
boundary f f f
newton off
communicate single vel yes
units si
"""


def liggghts_box_walls(lo, hi) -> str:
    """The six faces of the box [lo, hi] (m) as LIGGGHTS wall/gran planes (Hertz with
    history, the particles' material), as demflow's ``walls.box``."""
    return "".join(
        f"fix w{axis}{k} all wall/gran model hertz tangential history primitive type 1 "
        f"{axis}plane {pos!r}\n"
        for a, axis in enumerate("xyz") for k, pos in ((0, float(lo[a])), (1, float(hi[a]))))


def alternate(folder, n, pairs, threads):
    """``pairs`` runs of each code on the inputs in ``folder``, demflow then LIGGGHTS in
    turn; (demflow's results, LIGGGHTS' results)."""
    d_runs, l_runs = [], []
    for k in range(pairs):
        d_runs.append(run_demflow(folder, threads))
        l_runs.append(run_liggghts(folder, n))
        print(f"pair {k + 1}: demflow {d_runs[-1]['rate']:.4g}, LIGGGHTS "
              f"{l_runs[-1]['rate']:.4g} particle-steps/s", flush=True)
    return d_runs, l_runs


def write_liggghts_data(path: Path, x, v, w, r, density, lo=(0.0, 0.0, 0.0),
                        hi=(1.0, 1.0, 1.0)) -> None:
    """data.lmp: one atom type, diameters, densities, positions and velocities (SI)."""
    n = r.shape[0]
    rows = np.column_stack([np.arange(1, n + 1), np.ones(n), 2 * r, np.full(n, density), x])
    vel = np.column_stack([np.arange(1, n + 1), v, w])
    with open(path, "w") as f:
        f.write(f"LIGGGHTS data file from demflow\n\n{n} atoms\n1 atom types\n\n"
                f"{lo[0]} {hi[0]} xlo xhi\n{lo[1]} {hi[1]} ylo yhi\n{lo[2]} {hi[2]} zlo zhi\n\n"
                "Atoms\n\n")
        np.savetxt(f, rows, fmt=["%d", "%d", "%.17g", "%.17g", "%.17g", "%.17g", "%.17g"])
        f.write("\nVelocities\n\n")
        np.savetxt(f, vel, fmt=["%d"] + ["%.17g"] * 6)


def write_inputs(name, spec, folder: Path):
    folder.mkdir(parents=True, exist_ok=True)
    x, v, w, r = state_of(spec)
    n = r.shape[0]
    with h5py.File(folder / "particles.h5", "w") as f:
        f["x"], f["v"], f["omega"], f["radius"] = x, v, w, r
    skin = float(0.1 * 2 * r.max())
    scene = {
        "name": name,
        "domain": {"lo": [0, 0, 0], "hi": [1, 1, 1]},
        "materials": {"p": spec["material"]},
        "contact": {"law": "hertz_mindlin", "restitution": spec["restitution"],
                    "friction": spec["friction"], "clip_attraction": False,
                    "coulomb_cap": "elastic"},
        "walls": {"box": True, "material": "p"},
        "gravity": [0, 0, -9.81],
        "time": {"dt": spec["dt"], "steps": spec["steps"]},
        "neighbour": {"skin": skin},
        "checks": {"max_initial_overlap": 0.2},
        "particles": [{"file": {"path": "particles.h5", "material": "p"}}],
    }
    (folder / "scene.yaml").write_text(yaml.safe_dump(scene, sort_keys=False))
    m = spec["material"]
    walls = liggghts_box_walls((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    (folder / "in.liggghts").write_text(f"""# generated by tools/bench_peers.py
{LIGGGHTS_HEAD}{liggghts_material(m, spec['restitution'], spec['friction'], skin, spec['dt'])}fix gravi all gravity 9.81 vector 0.0 0.0 -1.0
{walls}fix integr all nve/sphere
thermo_style custom step atoms ke
thermo {spec['steps']}
run {spec['steps']}
""")
    write_liggghts_data(folder / "data.lmp", x, v, w, r, m["density"])
    return n


def timed(cmd, cwd, env):
    """Run under /usr/bin/time -v; return (stdout+stderr, peak RSS in bytes)."""
    out = subprocess.run(["/usr/bin/time", "-v"] + cmd, cwd=cwd, env=env, text=True,
                         capture_output=True)
    text = out.stdout + out.stderr
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{text[-3000:]}")
    rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", text).group(1)) * 1024
    return text, rss


def run_demflow(folder, threads, cache_dir=None):
    env = dict(os.environ, NUMBA_NUM_THREADS=str(max(threads, 1)))
    if cache_dir:
        env["DEMFLOW_CACHE_DIR"] = cache_dir
    text, rss = timed([str(VENV_BIN / "demflow"), "run", "scene.yaml", "--quiet",
                       "--threads", str(threads), "--out", "demflow-out", "--overwrite"],
                      folder, env)
    m = re.search(r"done: ([\d,]+) steps in ([\d.]+) s \(([\d.e+]+) particle-steps/s; set-up "
                  r"and compilation ([\d.]+) s; (\d+) neighbour-list builds; ([\d.]+) contacts",
                  text)
    stages = {k: float(p) for k, p in re.findall(r"^  (\w[\w ]*?)\s+[\d.]+ s\s+([\d.]+) %", text,
                                                   re.M)}
    return dict(rate=float(m.group(3)), loop=float(m.group(2)), setup=float(m.group(4)),
                builds=int(m.group(5)), contacts=float(m.group(6)), rss=rss, stages=stages)


def run_liggghts(folder, n):
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMP_NUM_THREADS="1")
    text, rss = timed(["liggghts", "-in", "in.liggghts", "-log", "log.liggghts"], folder, env)
    m = re.search(r"Loop time of ([\d.e+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms",
                  text)
    loop, steps = float(m.group(1)), int(m.group(3))
    shares = {k: float(p) for k, p in re.findall(r"^(\w+)\s+time \(%\) = \S+ \(([\d.e+-]+)\)",
                                                   text, re.M)}
    builds = int(re.search(r"Neighbor list builds = (\d+)", text).group(1))
    return dict(rate=n * steps / loop, loop=loop, rss=rss, stages=shares, builds=builds)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=list(SCENES))
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "peers.md"))
    args = ap.parse_args()
    results = {}
    for name in args.scenes:
        spec = SCENES[name]
        folder = WORK / name
        n = write_inputs(name, spec, folder)
        with tempfile.TemporaryDirectory() as cache:     # compilation measured on its own
            cold = run_demflow(folder, args.threads, cache_dir=cache)
        # fills the default kernel cache, so that no timed run compiles (its peak memory
        # would be the compiler's)
        run_demflow(folder, args.threads)
        d_runs, l_runs = [], []
        for k in range(args.pairs):
            d_runs.append(run_demflow(folder, args.threads))
            l_runs.append(run_liggghts(folder, n))
            print(f"{name} pair {k + 1}: demflow {d_runs[-1]['rate']:.4g}, "
                  f"LIGGGHTS {l_runs[-1]['rate']:.4g} particle-steps/s", flush=True)
        results[name] = dict(n=n, spec=spec, cold=cold, demflow=d_runs, liggghts=l_runs)
    report(results, args)


def report(results, args):
    lines = ["# demflow against LIGGGHTS 3.8", "", header(command_line()),
             f"- cores: demflow {args.threads} numba thread(s); LIGGGHTS 1 MPI process "
             "(Debian liggghts 3.8, no OpenMP)",
             "- physics: Hertz-Mindlin, tangential history, restitution damping, box walls of "
             "the particle material, gravity; demflow with `clip_attraction: false`, "
             "`coulomb_cap: elastic` (LIGGGHTS' defaults)",
             f"- runs alternate demflow, LIGGGHTS ({args.pairs} pairs); particle-steps/s of the "
             "time loop only (set-up and compilation excluded)", "",
             "| scene | particles | steps | dt (s) | contacts/particle | demflow (median) | "
             "LIGGGHTS (median) | ratio min | ratio median | ratio max | demflow B/particle | "
             "LIGGGHTS B/particle | demflow compile (s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in results.items():
        d = [x["rate"] for x in r["demflow"]]
        g = [x["rate"] for x in r["liggghts"]]
        ratios = [a / b for a, b in zip(d, g)]
        n = r["n"]
        lines.append(
            f"| {name} | {n:,} | {r['spec']['steps']} | {r['spec']['dt']:g} | "
            f"{r['demflow'][-1]['contacts']:.2f} | {statistics.median(d):.3g} | "
            f"{statistics.median(g):.3g} | {min(ratios):.2f} | {statistics.median(ratios):.2f} | "
            f"{max(ratios):.2f} | {max(x['rss'] for x in r['demflow']) / n:.0f} | "
            f"{max(x['rss'] for x in r['liggghts']) / n:.0f} | {r['cold']['setup']:.1f} |")
    lines += ["", "Peak resident memory is that of the whole process divided by the particle "
              "count (the Python interpreter, numba and LLVM account for ~150 MB of demflow's)."]
    names = list(results)
    for a, b in (("seed32k", "seed256k"), ("dense32k", "dense256k")):
        if a in results and b in results:
            ra, rb = results[a], results[b]
            per = (max(x["rss"] for x in rb["demflow"]) - max(x["rss"] for x in ra["demflow"])) \
                / (rb["n"] - ra["n"])
            lig = (max(x["rss"] for x in rb["liggghts"]) - max(x["rss"] for x in ra["liggghts"])) \
                / (rb["n"] - ra["n"])
            lines.append(f"- marginal memory {a} -> {b}: demflow {per:.0f} B/particle, "
                         f"LIGGGHTS {lig:.0f} B/particle")
    lines += ["", "## Where the time goes (last run of each scene)", ""]
    for name in names:
        r = results[name]
        ds, ls = r["demflow"][-1]["stages"], r["liggghts"][-1]["stages"]
        lines += [f"### {name}", "", "| demflow stage | share | | LIGGGHTS | share |",
                  "|---|---|---|---|---|"]
        dl = sorted(ds.items(), key=lambda kv: -kv[1])
        ll = list(ls.items())
        for i in range(max(len(dl), len(ll))):
            a = f"{dl[i][0]} | {dl[i][1]:.1f} %" if i < len(dl) else " | "
            b = f"{ll[i][0]} | {ll[i][1]:.1f} %" if i < len(ll) else " | "
            lines.append(f"| {a} | | {b} |")
        lines += ["", f"neighbour-list builds: demflow {r['demflow'][-1]['builds']}, LIGGGHTS "
                  f"{r['liggghts'][-1]['builds']}", ""]
    text = "\n".join(lines) + "\n"
    Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
