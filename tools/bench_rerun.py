"""How many ranks write one recording: gathered to rank 0, or a file per rank merged at the end.

Runs the demo scene on P ranks (default 8) with ``output.rerun`` every 10 steps, alternately
with ``ranks: gather`` and ``ranks: merge`` (A B A B ...), and reports for each the time of
the ``rerun_log`` stage (the slowest rank, s), the whole run's wall time including the final
merge (s), and the size of run.rrd. Writes benchmarks/rerun.md.

    python tools/bench_rerun.py [--ranks 8] [--steps 400] [--pairs 2]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchinfo import ROOT, command_line, header  # noqa: E402


def run(mode, ranks, steps, work):
    d = yaml.safe_load((ROOT / "configs" / "demo.yaml").read_text())
    d["output"] = {"rerun": {"every": 10, "ranks": mode}}
    d["time"] = {"rayleigh_fraction": 0.2, "steps": steps}
    d["parallel"] = {"load_clock": "cpu"}
    path = work / f"{mode}.yaml"
    path.write_text(yaml.safe_dump(d))
    out = work / mode
    shutil.rmtree(out, ignore_errors=True)
    mpi = os.environ.get("DEMFLOW_MPIEXEC") or str(Path(sys.executable).parent / "mpiexec")
    cmd = [mpi, *os.environ.get("DEMFLOW_MPIEXEC_ARGS", "").split(), "-n", str(ranks),
           sys.executable, "-m", "demflow", "run", str(path), "--quiet", "--threads", "1",
           "--out", str(out)]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT,
                         env=dict(os.environ, NUMBA_NUM_THREADS="1"))
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise RuntimeError(res.stderr[-3000:])
    bal = json.loads((out / "balance.json").read_text())
    stage = max(s.get("rerun_log", 0.0) for s in bal["seconds_per_stage"])
    return {"stage": stage, "wall": wall, "bytes": (out / "run.rrd").stat().st_size}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ranks", type=int, default=8)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--pairs", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "rerun.md"))
    args = ap.parse_args()
    work = Path(os.environ.get("TMPDIR", "/tmp")) / "demflow-bench-rerun"
    work.mkdir(parents=True, exist_ok=True)
    run("gather", args.ranks, 10, work)         # compile and warm the cache
    res = {"gather": [], "merge": []}
    for i in range(args.pairs):
        for mode in ("gather", "merge"):
            r = run(mode, args.ranks, args.steps, work)
            res[mode].append(r)
            print(f"pair {i + 1} {mode}: rerun_log {r['stage']:.3f} s, run {r['wall']:.2f} s",
                  flush=True)
    med = {m: {k: statistics.median(r[k] for r in v) for k in ("stage", "wall", "bytes")}
           for m, v in res.items()}
    lines = [header(command_line()), "",
             f"Demo scene (3,072 spheres), {args.ranks} ranks x 1 thread, {args.steps} steps, "
             f"a log every 10 steps; {args.pairs} alternating pairs; medians.", "",
             "| mode | rerun_log stage, slowest rank (s) | whole run incl. merge (s) | "
             "run.rrd (bytes) |", "|---|---|---|---|"]
    for m in ("gather", "merge"):
        lines.append(f"| {m} | {med[m]['stage']:.3f} | {med[m]['wall']:.2f} | "
                     f"{int(med[m]['bytes']):,} |")
    cheaper = min(med, key=lambda m: med[m]["wall"])
    lines += ["", f"Cheaper over the whole run: **{cheaper}** "
              f"({med['gather']['wall'] / med['merge']['wall']:.2f} = gather / merge)."]
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
