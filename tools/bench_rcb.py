"""The weighted recursive coordinate bisection alone: one process partitions a lattice and a
uniform random cloud of N points into the heterogeneous run's 7 parts (capacities 0.604,
0.054, 0.060, 0.053, 0.056, 0.055, 0.117: the weighted packing1m run's final weights), as a
rank holding most of the particles does at each repartition while the others wait.

    python tools/bench_rcb.py [--n 1000000] [--repeat 5] [--source DIR] [--out FILE]

``--source`` times the demflow package of another checkout (the same points, the same
process), so that two commits compare in one run; the cuts of both are printed, and they
must be the same. Reports the fastest of ``repeat`` partitions (seconds and points/s).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchinfo import ROOT, command_line, header  # noqa: E402

CAPACITIES = [0.604, 0.054, 0.060, 0.053, 0.056, 0.055, 0.117]

CHILD = """
import json, sys, time
import numpy as np
from mpi4py import MPI
from demflow.parallel.rcb import weighted_rcb
n, repeat, caps = int(sys.argv[1]), int(sys.argv[2]), np.array(json.loads(sys.argv[3]))
caps = caps / caps.sum()
k = round(n ** (1 / 3))
g = np.arange(k, dtype=np.float64)
clouds = {"lattice": np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3),
          "random": np.random.default_rng(1).random((k ** 3, 3)) * k}
gid = np.random.default_rng(2).permutation(k ** 3)
out = {}
for name, x in clouds.items():
    best = None
    for _ in range(repeat):
        t = time.perf_counter()
        p = weighted_rcb(MPI.COMM_SELF, x, np.ones(len(x)), gid, caps, [-1.0] * 3,
                         [k + 1.0] * 3, parts=len(caps))
        dt = time.perf_counter() - t
        best = dt if best is None else min(best, dt)
    out[name] = {"n": len(x), "seconds": best, "cuts": [c[3] for c in p.cuts]}
import demflow
out["package"] = demflow.__file__
print(json.dumps(out))
"""


def time_package(source: Path, n: int, repeat: int) -> dict:
    res = subprocess.run([sys.executable, "-c", CHILD, str(n), str(repeat),
                          json.dumps(CAPACITIES)], cwd=source, capture_output=True, text=True,
                         env={"PYTHONPATH": str(source), "PATH": "/usr/bin:/bin"})
    if res.returncode != 0:
        raise RuntimeError(res.stderr[-3000:])
    return json.loads(res.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--source", help="another checkout's root, timed beside this one")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "rcb.md"))
    args = ap.parse_args()
    runs = {"this checkout": time_package(ROOT, args.n, args.repeat)}
    if args.source:
        runs[f"--source {args.source}"] = time_package(Path(args.source), args.n, args.repeat)
        runs["this checkout (again)"] = time_package(ROOT, args.n, args.repeat)
    lines = ["# Weighted RCB in one process", "", header(command_line()), "",
             " ".join(__doc__.split("\n\n")[0].split()), "",
             "| code | cloud | points | seconds (fastest) | points/s | cuts |",
             "|---|---|---|---|---|---|"]
    for code, r in runs.items():
        lines_pkg = r.pop("package")
        print(f"{code}: {lines_pkg}")
        for cloud, v in r.items():
            lines.append(f"| {code} | {cloud} | {v['n']:,} | {v['seconds']:.3f} | "
                         f"{v['n'] / v['seconds']:.3g} | "
                         f"{', '.join(f'{c:.6g}' for c in v['cuts'])} |")
    same = all(r[c]["cuts"] == runs["this checkout"][c]["cuts"] for r in runs.values()
               for c in r)
    lines += ["", f"The same cuts in every run: {'yes' if same else 'NO'}.", ""]
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
