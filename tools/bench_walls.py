"""The walls stage against another checkout of demflow (A/B), and on a mesh hopper.

A: this checkout; B: the tree given by --against (for example the commit before the one wall
row: `git worktree add /tmp/before <commit>`). Both run the same dense box of touching
spheres (tools/bench_kernels.py's scene), alternately (A B A B ...), each in a process of its
own; the script reports particle-steps/s of the time loop and the walls stage's seconds per
particle-step, their ratios; then the same box with its walls as a mesh of 12 triangles
against the planes (this checkout: the cost of mesh contacts); and writes
benchmarks/walls.md. With --hopper it also times
configs/hopper.yaml (this checkout only: a triangle mesh of 1,920 triangles).

    python tools/bench_walls.py --against /tmp/before [--cells 32 32 32] [--steps 200]
                                [--pairs 3] [--threads N] [--hopper 3000] [--ab-walls mesh]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchinfo import ROOT, command_line, header  # noqa: E402


def worker(tree: str, what: str, cells, steps: int, threads: int) -> dict:
    """Run in a child process whose demflow is imported from ``tree``."""
    sys.path.insert(0, tree)
    import numba

    if threads:
        numba.set_num_threads(threads)
    import yaml

    import demflow
    from demflow.build import build
    from demflow.config import load_scene, parse_scene

    if not Path(demflow.__file__).resolve().is_relative_to(Path(tree).resolve()):
        raise SystemExit(f"demflow came from {demflow.__file__}, not from {tree}")

    if what in ("box", "box-mesh"):
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from bench_kernels import dense_scene

        scene, text = dense_scene(cells, "two_pass", steps)
        path = "<bench>"
        if what == "box-mesh":       # the same six walls as a mesh of 12 triangles
            import tempfile

            d = yaml.safe_load(text)
            d["walls"] = {"meshes": [{"file": box_stl(Path(tempfile.mkdtemp()),
                                                       d["domain"]["lo"], d["domain"]["hi"])}]}
            text = yaml.safe_dump(d)
            scene = parse_scene(text, path)
    else:
        path = str(Path(tree) / "configs" / "hopper.yaml")
        scene, text = load_scene(path)
        d = yaml.safe_load(text)
        d["output"] = {}
        text = yaml.safe_dump(d)
        scene = parse_scene(text, path)
    for n in (5, steps):                     # compile and warm up, then the timed run
        sim = build(scene, text, path)
        sim.start(n)
        sim.run(n)
    t = sim.ctx.timers.seconds
    n_part = sim.state.particles.n_owned
    return {"rate": n_part * steps / t["loop"], "walls": t.get("walls", 0.0) / (n_part * steps),
            "share": t.get("walls", 0.0) / t["loop"], "particles": n_part,
            "threads": numba.get_num_threads()}


def box_stl(folder: Path, lo, hi) -> str:
    """The faces of the box [lo, hi] as 12 triangles, written as binary STL."""
    import numpy as np
    from stl import mesh as stl_mesh

    tri = []
    for axis in range(3):
        u, w = [a for a in range(3) if a != axis]
        for side in (lo[axis], hi[axis]):
            quad = []
            for cu, cw in ((lo[u], lo[w]), (hi[u], lo[w]), (hi[u], hi[w]), (lo[u], hi[w])):
                p = [0.0, 0.0, 0.0]
                p[axis], p[u], p[w] = side, cu, cw
                quad.append(p)
            tri += [[quad[0], quad[1], quad[2]], [quad[0], quad[2], quad[3]]]
    m = stl_mesh.Mesh(np.zeros(len(tri), dtype=stl_mesh.Mesh.dtype))
    m.vectors[:] = np.asarray(tri)
    path = folder / "box.stl"
    m.save(str(path))
    return str(path)


def child(tree, what, cells, steps, threads):
    cmd = [sys.executable, __file__, "--worker", tree, what, *map(str, cells), str(steps),
           str(threads or 0)]
    res = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ),
                         timeout=3600)
    if res.returncode != 0:
        raise SystemExit(f"{tree} {what}: {res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main():
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        tree, what, cx, cy, cz, steps, threads = sys.argv[2:9]
        out = worker(tree, what, (int(cx), int(cy), int(cz)), int(steps), int(threads))
        print(json.dumps(out))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", required=True, help="the other checkout (B)")
    ap.add_argument("--cells", type=int, nargs=3, default=[32, 32, 32])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--hopper", type=int, default=0, help="steps of configs/hopper.yaml")
    ap.add_argument("--ab-walls", choices=("planes", "mesh"), default="planes",
                    help="the box's walls in the A/B runs: six planes or a mesh of 12 "
                         "triangles")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "walls.md"))
    args = ap.parse_args()
    trees = {"A (this checkout)": str(ROOT), f"B ({args.against})": str(Path(args.against))}
    runs = {k: [] for k in trees}
    for _ in range(args.pairs):
        for label, tree in trees.items():
            r = child(tree, "box" if args.ab_walls == "planes" else "box-mesh", args.cells,
                      args.steps, args.threads)
            runs[label].append(r)
            print(f"{label:28s} {r['rate']:.4g} particle-steps/s, walls "
                  f"{1e9 * r['walls']:.3g} ns per particle-step ({100 * r['share']:.1f} %)",
                  flush=True)
    a, b = (runs[k] for k in trees)
    rate_ratio = [x["rate"] / y["rate"] for x, y in zip(a, b)]
    wall_ratio = [x["walls"] / y["walls"] for x, y in zip(a, b)]
    n = a[0]["particles"]
    lines = ["# The walls stage: this checkout (A) against another (B)", "",
             header(command_line()), f"- threads: {a[0]['threads']}",
             f"- scene: {n:,} touching spheres on a {args.cells} lattice in a box ("
             f"{'six planes' if args.ab_walls == 'planes' else 'a mesh of 12 triangles'}), "
             f"gravity, Hertz-Mindlin with history; {args.steps} steps per run, {args.pairs} "
             f"alternating pairs, each run in its own process after a warm-up", "",
             "| tree | particle-steps/s (median) | walls, ns per particle-step (median) | "
             "walls share |", "|---|---|---|---|"]
    for label, rs in runs.items():
        lines.append(f"| {label} | {statistics.median(r['rate'] for r in rs):.4g} | "
                     f"{1e9 * statistics.median(r['walls'] for r in rs):.3g} | "
                     f"{100 * statistics.median(r['share'] for r in rs):.1f} % |")
    lines += ["", f"A / B, whole step: median {statistics.median(rate_ratio):.3f} (min "
              f"{min(rate_ratio):.3f}, max {max(rate_ratio):.3f}); walls stage time: median "
              f"{statistics.median(wall_ratio):.3f} (min {min(wall_ratio):.3f}, max "
              f"{max(wall_ratio):.3f})"]
    # the cost of mesh contacts: the same box as planes and as a mesh, this checkout
    flat = {"planes": [], "mesh": []}
    for _ in range(args.pairs):
        for label, what in (("planes", "box"), ("mesh", "box-mesh")):
            r = child(str(ROOT), what, args.cells, args.steps, args.threads)
            flat[label].append(r)
            print(f"box as {label:7s} {r['rate']:.4g} particle-steps/s, walls "
                  f"{1e9 * r['walls']:.3g} ns per particle-step", flush=True)
    mesh_ratio = [m["rate"] / p["rate"] for p, m in zip(flat["planes"], flat["mesh"])]
    wall_ratio_m = [m["walls"] / p["walls"] for p, m in zip(flat["planes"], flat["mesh"])]
    lines += ["", "The same box as six planes and as a mesh of 12 triangles (this checkout, "
              "alternating):", "", "| walls | particle-steps/s (median) | walls, ns per "
              "particle-step (median) |", "|---|---|---|"]
    for label, rs in flat.items():
        lines.append(f"| {label} | {statistics.median(r['rate'] for r in rs):.4g} | "
                     f"{1e9 * statistics.median(r['walls'] for r in rs):.3g} |")
    lines += ["", f"mesh / planes, whole step: median {statistics.median(mesh_ratio):.3f}; "
              f"walls stage time: median {statistics.median(wall_ratio_m):.2f}"]
    if args.hopper:
        r = child(str(ROOT), "hopper", args.cells, args.hopper, args.threads)
        lines += ["", f"configs/hopper.yaml (a 1,920-triangle mesh and the box), "
                  f"{r['particles']:,} particles, the first {args.hopper} steps (settling "
                  f"from the lattice): {r['rate']:.4g} particle-steps/s, walls "
                  f"{1e9 * r['walls']:.3g} ns per particle-step ({100 * r['share']:.1f} % "
                  f"of the step)"]
    text = "\n".join(lines) + "\n"
    Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
