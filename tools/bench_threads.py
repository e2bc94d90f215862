"""Thread scaling of one rank: the scenes of tools/bench_peers.py with 1 numba thread and with
more, alternating (1, T, 1, T, ...), on the same machine in one run.

Reports particle-steps/s of the time loop (set-up and compilation excluded) for each thread
count, and the speedup against one thread (min, median, max over the pairs); writes a
markdown report. demflow alone: it needs no LIGGGHTS, so it runs on any machine with more
cores than this one.

    python tools/bench_threads.py [--scenes seed256k dense256k] [--threads 2 4] [--pairs 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_peers import SCENES, WORK, write_inputs  # noqa: E402
from benchinfo import ROOT, command_line, header, loop_rate  # noqa: E402


def run(folder: Path, threads: int) -> float:
    """particle-steps/s of one run of the scene in ``folder``."""
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads))
    cmd = [sys.executable, "-m", "demflow", "run", "scene.yaml", "--quiet", "--threads",
           str(threads), "--out", "demflow-out"]
    out = subprocess.run(cmd, cwd=folder, env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{out.stderr[-3000:]}")
    return loop_rate(out.stderr)[1]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["seed256k", "dense256k"])
    ap.add_argument("--threads", type=int, nargs="+", default=[2])
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "threads.md"))
    args = ap.parse_args()
    lines = ["# Thread scaling of one rank", "", header(command_line()), "",
             "particle-steps/s of the time loop; speedup = rate with T threads / rate with 1 "
             "thread in the same pair (runs alternate 1, T, 1, T, ...)", "",
             "| scene | particles | threads | particle-steps/s (median) | speedup min | "
             "median | max |", "|---|---|---|---|---|---|---|"]
    for name in args.scenes:
        folder = WORK / name
        n = write_inputs(name, SCENES[name], folder)
        run(folder, max(args.threads))          # fills the cache: serial and parallel kernels
        run(folder, 1)
        for t in args.threads:
            one, many = [], []
            for k in range(args.pairs):
                one.append(run(folder, 1))
                many.append(run(folder, t))
                print(f"{name} pair {k + 1}: 1 thread {one[-1]:.4g}, {t} threads "
                      f"{many[-1]:.4g} particle-steps/s", flush=True)
            s = [b / a for a, b in zip(one, many)]
            if t == args.threads[0]:
                lines.append(f"| {name} | {n:,} | 1 | {statistics.median(one):.4g} | | | |")
            lines.append(f"| {name} | {n:,} | {t} | {statistics.median(many):.4g} | "
                         f"{min(s):.2f} | {statistics.median(s):.2f} | {max(s):.2f} |")
    text = "\n".join(lines) + "\n"
    dest = Path(args.out)
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
