"""numba's CPU threading layers against each other: the launch cost of a parallel kernel and
the process's exit after many launches, and demflow's loop on small scenes, with each layer.

    python tools/bench_threading_layer.py [--layers omp tbb workqueue] [--threads 2]
        [--calls 18000] [--scenes configs/chute.yaml configs/demo.yaml] [--steps 5000]
        [--pairs 3] [--out benchmarks/threading_layer.md]

* calls: a child process runs one prange loop over 20,000 doubles ``calls`` times, then
  exits; reported are the loop's seconds (the launches: the work is a few microseconds) and
  the seconds from the loop's end to the process's end (the layer's finalisation).
* scenes: ``demflow run SCENE --threads T --steps S`` with NUMBA_THREADING_LAYER set; the
  loop's particle-steps/s from the run's report, and the seconds from the report's last
  line to the process's end.
The layers alternate within each repetition (a shared machine drifts), and each figure is
the median over ``pairs`` repetitions. Layers that do not load here are reported as such.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchinfo import ROOT, command_line, header, loop_rate  # noqa: E402

CALLS = """
import sys, time
import numpy as np
import numba
from numba import njit, prange

@njit(parallel=True)
def step(a):
    for i in prange(a.size):
        a[i] = np.sqrt(a[i] + 1.0)

a = np.ones(20000)
step(a)                                   # compiles and starts the layer
t0 = time.perf_counter()
for _ in range(int(sys.argv[1])):
    step(a)
print(time.perf_counter() - t0, numba.threading_layer(), flush=True)
"""


def timed(cmd, env, cwd=None) -> tuple[str, float]:
    """(the output, seconds from the last output line to the process's exit)."""
    p = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
    lines, last = [], time.perf_counter()
    for line in p.stdout:
        lines.append(line)
        last = time.perf_counter()
    p.wait()
    exit_s = time.perf_counter() - last
    text = "".join(lines)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, cmd))} failed:\n{text[-3000:]}")
    return text, exit_s


def layer_env(layer: str, threads: int) -> dict:
    env = dict(os.environ, NUMBA_THREADING_LAYER=layer, NUMBA_NUM_THREADS=str(threads))
    env.pop("NUMBA_THREADING_LAYER_PRIORITY", None)
    return env


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--layers", nargs="+", default=["omp", "tbb", "workqueue"])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--calls", type=int, default=18000)
    ap.add_argument("--scenes", nargs="+", default=["configs/chute.yaml", "configs/demo.yaml"])
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "threading_layer.md"))
    args = ap.parse_args()
    work = ROOT / "out" / "bench_threading_layer"
    work.mkdir(parents=True, exist_ok=True)
    script = work / "calls.py"
    script.write_text(CALLS)

    usable, calls = [], {}
    for layer in args.layers:
        try:
            timed([sys.executable, str(script), "10"], layer_env(layer, args.threads))
            usable.append(layer)
        except RuntimeError as exc:
            print(f"layer {layer} does not load here: {str(exc).splitlines()[-1]}", flush=True)
    scenes = {s: {layer: [] for layer in usable} for s in args.scenes}
    for rep in range(args.pairs):
        for layer in usable:
            out, exit_s = timed([sys.executable, str(script), str(args.calls)],
                                   layer_env(layer, args.threads))
            calls.setdefault(layer, []).append((float(out.split()[0]), exit_s))
            print(f"calls {layer}: loop {calls[layer][-1][0]:.2f} s, exit {exit_s:.2f} s",
                  flush=True)
        for scene in args.scenes:
            for layer in usable:
                cmd = [sys.executable, "-m", "demflow", "run", str(ROOT / scene), "--quiet",
                       "--threads", str(args.threads), "--steps", str(args.steps), "--out",
                       str(work / f"run-{layer}"), "--overwrite"]
                out, exit_s = timed(cmd, layer_env(layer, args.threads))
                rate = loop_rate(out)[1]
                scenes[scene][layer].append((rate, exit_s))
                print(f"{scene} {layer}: {rate:.3e} particle-steps/s, exit {exit_s:.2f} s",
                      flush=True)

    med = statistics.median
    lines = ["# numba's threading layers: kernel launches, exit, and demflow's loop", "",
             header(command_line()), "", f"{args.threads} threads; medians of {args.pairs} "
             "repetitions, the layers alternating within each.", "",
             " ".join(__doc__.split("\n\n")[2].split()), "",
             f"## {args.calls:,} calls of a prange loop over 20,000 doubles", "",
             "| layer | loop (s) | per call (us) | exit after the loop (s) |",
             "|---|---|---|---|"]
    for layer in usable:
        loop = med(c[0] for c in calls[layer])
        lines.append(f"| {layer} | {loop:.2f} | {1e6 * loop / args.calls:.1f} | "
                     f"{med(c[1] for c in calls[layer]):.2f} |")
    for scene in args.scenes:
        lines += ["", f"## {scene}, {args.steps:,} steps", "",
                  "| layer | particle-steps/s | exit after the report (s) |", "|---|---|---|"]
        for layer in usable:
            r = scenes[scene][layer]
            lines.append(f"| {layer} | {med(x[0] for x in r):.3e} | "
                         f"{med(x[1] for x in r):.2f} |")
    missing = [layer for layer in args.layers if layer not in usable]
    if missing:
        lines += ["", f"Not loadable here: {', '.join(missing)}."]
    text = "\n".join(lines) + "\n"
    Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
