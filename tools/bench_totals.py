"""The end-of-run totals (energies and contact counts) in a mesh hopper, as a GPU rank meets
them: its host list holds no mesh candidates (they live on the device), so the totals find
each sphere's triangles themselves.

    python tools/bench_totals.py [--cells 60] [--steps 1200] [--repeat 3]
                                 [--out benchmarks/totals.md]

The scene is tools/bench_hetero_hopper.py's (configs/hopper.yaml's cone of 1,920 triangles,
pi/4 cells^3 spheres falling into it), on one rank, one thread, after ``steps`` steps (by step
1,000 the lowest spheres have landed on the cone). Three ways, each the fastest of ``repeat``:
* the list's candidates (a CPU rank after a list build);
* no candidates on the host: the meshes' search grids (what a GPU rank does now);
* every triangle tested against every sphere (what a GPU rank did before).
All three must give the same totals, to the bit.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_hetero_hopper  # noqa: E402
from benchinfo import ROOT, command_line, fastest, header  # noqa: E402


def mesh_part(state, ctx, tri_off, tri_list) -> tuple[float, int]:
    """(mesh elastic energy (J), mesh contacts) with each row's candidates
    tri_list[tri_off[i]:tri_off[i + 1]]."""
    from demflow.kernels import cpu

    p, m = state.particles, ctx.walls.mesh
    return cpu.mesh_energy(p.n_owned, p.x, p.radius, p.material, ctx.tables.e_wall,
                           ctx.scene.contact.law == "linear", float(ctx.tables.prm[cpu.P_KN]),
                           m.tri_f, m.tri_i, m.verts, m.vert_off, m.vert_adj, tri_off, tri_list,
                           np.zeros(0, dtype=np.int64))


def every_triangle(n: int, t: int) -> tuple[np.ndarray, np.ndarray]:
    """Every one of t triangles a candidate of each of n rows."""
    return np.arange(n + 1, dtype=np.int64) * t, np.tile(np.arange(t, dtype=np.int64), n)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=60)
    ap.add_argument("--steps", type=int, default=1200)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "totals.md"))
    args = ap.parse_args()

    from demflow.build import build
    from demflow.config.load import parse_scene
    from demflow.diagnostics import _mesh, totals

    work = ROOT / "out" / "bench_totals"
    work.mkdir(parents=True, exist_ok=True)
    path = bench_hetero_hopper.scene(work, "totals", args.cells, None)
    text = path.read_text()
    sim = build(parse_scene(text, str(path)), text, str(path))
    sim.start(args.steps)
    for _ in range(args.steps):
        sim.pipeline.step(sim.state, sim.ctx)
    state, ctx = sim.state, sim.ctx
    nl = state.neighbours
    n = state.particles.n_owned
    totals(state, ctx)                      # compile
    t_list, with_list = fastest(lambda: totals(state, ctx), args.repeat, warm=False)
    nl.tri_off, nl.tri_list = np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    t_grid, searched = fastest(lambda: totals(state, ctx), args.repeat, warm=False)
    # (totals has compiled the mesh kernel for these argument types)
    every = every_triangle(n, ctx.walls.mesh.n_triangles)
    t_every, (e_every, c_every) = fastest(lambda: mesh_part(state, ctx, *every), args.repeat,
                                          warm=False)
    e_grid, c_grid = mesh_part(state, ctx, *_mesh(state, ctx)[5:])
    same = with_list == searched and (e_grid, c_grid) == (e_every, c_every)
    if not same:
        raise SystemExit(f"the totals differ: {with_list} / {searched}; mesh "
                         f"{(e_grid, c_grid)} against every triangle {(e_every, c_every)}")
    lines = ["# The end-of-run totals in a mesh hopper, without the list's candidates", "",
             header(command_line()), "", " ".join(__doc__.split("\n\n")[2].split()), "",
             f"{n:,} spheres, {ctx.walls.mesh.n_triangles:,} triangles, "
             f"{searched['wall_contacts']:,} wall contacts at step {state.step:,}; one "
             "thread.", "",
             "| candidates | seconds (fastest of {}) |".format(args.repeat), "|---|---|",
             f"| the list's | {t_list:.4f} |",
             f"| none on the host: the meshes' grids | {t_grid:.4f} |",
             f"| every triangle (the mesh part alone) | {t_every:.3f} |", "",
             "The same totals and mesh energy in every way: yes.", ""]
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
