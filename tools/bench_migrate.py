"""A migration alone, as a rank that takes most particles meets it: 2 ranks, rank 0 holds
``--n`` rows and receives ``--share`` of them again from rank 1, which keeps the rest; every
row carries ``--springs`` stored springs (distinct partners, ascending within a row, as a
list holds them). Rank 0's time is the GPU rank's host side at its first repartition in the
hopper (440,000 rows, 220,000 arriving, about 6 contacts each), less the device copies.

    python tools/bench_migrate.py [--n 440000] [--share 0.5] [--springs 6] [--repeat 5]
                                  [--walls 0] [--mesh-slots 0] [--touching 0.01]
                                  [--source DIR] [--out FILE]

``--walls`` and ``--mesh-slots`` give the rows the hopper's layout (``--walls 6
--mesh-slots 6``: 82 columns, 60 of them the walls' and meshes' contact state), of which
``--touching`` of the rows hold a non-zero state (the rest zero, as spheres that touch no
wall).

``--source`` times the demflow package of another checkout on the same rows, in turn with
this one, so that two commits compare in one run; both must give the same new owned ids
and list. Reports the fastest of ``repeat`` migrations per rank (seconds, and rows handled
per second: the rows owned after it plus the entries of its list).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchinfo import ROOT, command_line, header  # noqa: E402

BIN = Path(sys.executable).parent

CHILD = """
import hashlib, json, sys, time
import numpy as np
from mpi4py import MPI
from demflow.parallel.migrate import migrate
from demflow.state import Particles
n0, share, per, repeat = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
walls, slots, touching = int(sys.argv[5]), int(sys.argv[6]), float(sys.argv[7])
comm = MPI.COMM_WORLD
rank = comm.rank
sent = int(round(share * n0))
n = n0 if rank == 0 else 2 * sent
base = 0 if rank == 0 else n0
rng = np.random.default_rng(rank)
x = rng.random((n, 3))
# distinct partners, ascending within each row
partner = (np.sort(rng.integers(0, n0 + 2 * sent, (n, per)), axis=1) + np.arange(per)).ravel()
owner = np.repeat(np.arange(n), per)
spring = rng.random((n * per, 3))
dest = np.zeros(n, np.int64) if rank == 0 else (np.arange(n) >= sent).astype(np.int64)
touched = rng.random(n) < touching
t_spring = rng.random((int(touched.sum()), walls, 3))
t_hist = rng.random((int(touched.sum()), slots, 6))
best = None
for _ in range(repeat):
    p = Particles(n, n_walls=walls, wall_history=walls > 0, mesh_slots=slots)
    p.gid[:n] = base + np.arange(n)
    p.x[:n] = x
    p.wall_spring[touched] = t_spring
    p.mesh_hist[touched] = t_hist
    p.mesh_tag[touched] = 1
    comm.Barrier()
    t = time.perf_counter()
    nl = migrate(comm, p, (owner, partner, spring), dest, True, 0, 1e-4)
    dt = time.perf_counter() - t
    best = dt if best is None else min(best, dt)
digest = hashlib.sha256()
for a in (p.gid[:p.n_owned], nl.offsets, nl.nbr_gid, nl.spring, p.wall_spring[:p.n_owned],
          p.mesh_hist[:p.n_owned], p.mesh_tag[:p.n_owned]):
    digest.update(np.ascontiguousarray(a).tobytes())
out = {"seconds": best, "owned": int(p.n_owned), "entries": int(nl.offsets[-1]),
       "digest": digest.hexdigest()[:16]}
got = comm.gather(out)
if rank == 0:
    import demflow
    print(json.dumps({"ranks": got, "package": demflow.__file__}))
"""


def time_package(source: Path, args) -> dict:
    mpiexec = shutil.which("mpiexec", path=str(BIN)) or shutil.which("mpiexec")
    res = subprocess.run([mpiexec, "-n", "2", sys.executable, "-c", CHILD, str(args.n),
                          str(args.share), str(args.springs), str(args.repeat),
                          str(args.walls), str(args.mesh_slots), str(args.touching)], cwd=source,
                         capture_output=True, text=True,
                         env={"PYTHONPATH": str(source), "PATH": f"{BIN}:/usr/bin:/bin",
                              "NUMBA_NUM_THREADS": "1"})
    if res.returncode != 0:
        raise RuntimeError(res.stderr[-3000:])
    return json.loads(res.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=440_000, help="rank 0's rows before (1)")
    ap.add_argument("--share", type=float, default=0.5,
                    help="rows rank 0 receives, as a share of --n (1)")
    ap.add_argument("--springs", type=int, default=6, help="stored springs per row (1)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--walls", type=int, default=0, help="walls with a spring per row (1)")
    ap.add_argument("--mesh-slots", type=int, default=0, help="mesh contact slots per row (1)")
    ap.add_argument("--touching", type=float, default=0.01,
                    help="share of the rows with a non-zero contact state (1)")
    ap.add_argument("--source", help="another checkout's root, timed beside this one")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "migrate.md"))
    args = ap.parse_args()
    runs = {"this checkout": time_package(ROOT, args)}
    if args.source:
        runs[f"--source {args.source}"] = time_package(Path(args.source), args)
        runs["this checkout (again)"] = time_package(ROOT, args)
    lines = ["# A migration alone, 2 ranks", "", header(command_line()), "",
             " ".join(__doc__.split("\n\n")[0].split()), "",
             "| code | rank | rows owned after | list entries | seconds (fastest) | "
             "rows + entries per s | result digest |", "|---|---|---|---|---|---|---|"]
    for code, r in runs.items():
        print(f"{code}: {r['package']}")
        for rank, v in enumerate(r["ranks"]):
            lines.append(f"| {code} | {rank} | {v['owned']:,} | {v['entries']:,} | "
                         f"{v['seconds']:.3f} | {(v['owned'] + v['entries']) / v['seconds']:.3g}"
                         f" | {v['digest']} |")
    first = [v["digest"] for v in runs["this checkout"]["ranks"]]
    same = all([v["digest"] for v in r["ranks"]] == first for r in runs.values())
    lines += ["", f"The same owned ids, lists and contact states in every run: {'yes' if same else 'NO'}.", ""]
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
