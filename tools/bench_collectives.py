"""Where the per-step collectives' time goes: tools/bench_balance_flows.py's silo discharge
on P ranks, every stage of a window of steps timed on every rank with one clock (Linux's
monotonic clock is the same for every process of a machine).

For each stage that waits for the other ranks (the rebuild decision's reduction, the ghost
refresh's ``Alltoallv``, the guards' reduction), per step: the spread of the ranks' arrival
times (how unequal their work before it was) and the time from the last rank's arrival to
the last rank's exit (the collective's own latency, with every rank already there). Where
the ranks outnumber the cores, that latency is the time for the scheduler to run the rank
each message waits for; with a core per rank it is the transfer.

    python tools/bench_collectives.py [--layouts 2:none 4:slow] [--steps 3000] [--window 400]

A layout is ``ranks:none`` (every rank at full speed) or ``ranks:slow`` (the ranks slowed
by (1, 1, 2, 4), as bench_balance_flows.py does, weighted).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_balance  # noqa: E402
import bench_balance_flows  # noqa: E402
import bench_beverloo  # noqa: E402
from benchinfo import ROOT, command_line, header, loop_rate  # noqa: E402

WORK = ROOT / "out" / "collectives"
BIN = Path(sys.executable).parent
COLLECTIVES = ("rebuild_check", "ghost_exchange", "guards")

# the child: demflow's CLI with every stage's (step, key, start, end) kept for a window
CHILD = """
import json, sys, time
from mpi4py import MPI
from demflow import pipeline
first, last, out = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
rec = []
run_stage = pipeline.Pipeline.run_stage
def timed(s, state, ctx):
    t0 = time.perf_counter()
    run_stage(s, state, ctx)
    if first <= state.step < last:
        rec.append((state.step, s.key, t0, time.perf_counter()))
pipeline.Pipeline.run_stage = staticmethod(timed)
from demflow.cli import main
sys.argv = ["demflow"] + sys.argv[4:]
try:
    main()
except SystemExit as e:
    if e.code:
        raise
with open(f"{out}.{MPI.COMM_WORLD.rank}.json", "w") as f:
    json.dump(rec, f)
"""


def run_layout(ranks: int, slowed: bool, steps: int, window: int) -> dict:
    WORK.mkdir(parents=True, exist_ok=True)
    bed = bench_balance_flows.settle(8.5)
    speeds = bench_balance.SPEEDS if slowed else (1.0,) * ranks
    slow = {i: 1.0 / s for i, s in enumerate(speeds[:ranks]) if s < 1.0}
    wait = bench_balance.slow_wait_for(ranks, "auto")
    d = bench_balance_flows.discharge(8.5, bed, steps * bench_beverloo.DT, "weighted", slow,
                                      wait)
    tag = f"{ranks}_{'slow' if slowed else 'none'}"
    path = WORK / f"{tag}.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    trace = WORK / tag
    first = steps // 2
    mpiexec = shutil.which("mpiexec", path=str(BIN)) or shutil.which("mpiexec")
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    res = subprocess.run([mpiexec, "-n", str(ranks), sys.executable, "-c", CHILD, str(first),
                          str(first + window), str(trace), "run", str(path), "--quiet",
                          "--overwrite", "--threads", "1", "--out", str(WORK / f"{tag}_out")],
                         env=env, capture_output=True, text=True, cwd=ROOT)
    if res.returncode != 0:
        raise SystemExit(res.stderr[-3000:])
    seconds, _ = loop_rate(res.stderr)
    recs = [json.loads(Path(f"{trace}.{r}.json").read_text()) for r in range(ranks)]
    return {"ranks": ranks, "slowed": slowed, "wait": wait, "loop_s": seconds, "steps": steps,
            "window": [first, first + window], "stages": summarize(recs, ranks)}


def summarize(recs: list, ranks: int) -> dict:
    """Per collective stage: median arrival spread and median latency after the last
    arrival (ms), over the window's steps that every rank ran it in; and every stage's mean
    time per step on each rank."""
    events = {}
    for r, rec in enumerate(recs):
        for step, key, t0, t1 in rec:
            events.setdefault((step, key), {})[r] = (t0, t1)
    steps = sorted({s for s, _ in events})
    out = {}
    for key in COLLECTIVES:
        spread, after = [], []
        for s in steps:
            e = events.get((s, key))
            if not e or len(e) < ranks:
                continue
            t0 = [e[r][0] for r in range(ranks)]
            t1 = [e[r][1] for r in range(ranks)]
            spread.append(max(t0) - min(t0))
            after.append(max(t1) - max(t0))
        if after:
            out[key] = {"steps": len(after), "spread_ms": 1e3 * statistics.median(spread),
                        "after_last_ms": 1e3 * statistics.median(after)}
    per_step = {}
    for r, rec in enumerate(recs):
        for _, key, t0, t1 in rec:
            per_step.setdefault(key, [0.0] * ranks)[r] += t1 - t0
    n = max(len(steps), 1)
    out["per_step_ms"] = {k: [1e3 * v / n for v in vals] for k, vals in per_step.items()}
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--layouts", nargs="+", default=["2:none", "4:none", "4:slow"])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--window", type=int, default=400)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "collectives.md"))
    args = ap.parse_args()
    results = []
    for layout in args.layouts:
        ranks, kind = layout.split(":")
        results.append(run_layout(int(ranks), kind == "slow", args.steps, args.window))
        print(json.dumps(results[-1]["stages"], indent=1), flush=True)
    lines = ["# The per-step collectives on this machine", "", header(command_line()), "",
             " ".join(" ".join(__doc__.split("\n\n")[:2]).split()), "",
             f"{os.cpu_count()} cores; steps {results[0]['window'][0]:,} to "
             f"{results[0]['window'][1]:,} of {args.steps:,} timed; medians over those steps.",
             "", "| ranks | speeds | loop (s) | stage | arrival spread (ms) | after the last "
             "arrival (ms) |", "|---|---|---|---|---|---|"]
    for res in results:
        speeds = "1, 1, 0.5, 0.25" if res["slowed"] else "all 1"
        for key in COLLECTIVES:
            v = res["stages"].get(key)
            if v:
                lines.append(f"| {res['ranks']} | {speeds} | {res['loop_s']:.2f} | {key} | "
                             f"{v['spread_ms']:.3f} | {v['after_last_ms']:.3f} |")
    lines += ["", "Mean time per step of every stage on each rank (ms):", ""]
    for res in results:
        how = f"slowed ({res['wait']})" if res["slowed"] else "full speed"
        lines.append(f"- {res['ranks']} ranks, {how}: " + "; ".join(
                         f"{k} " + ", ".join(f"{t:.3f}" for t in v)
                         for k, v in sorted(res["stages"]["per_step_ms"].items(),
                                            key=lambda kv: -max(kv[1]))[:8]))
    lines.append("")
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
