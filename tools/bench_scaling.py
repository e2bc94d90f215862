"""Strong scaling over MPI ranks on one many-core node, homogeneous and heterogeneous.

Runs ``configs/packing1m.yaml`` (the reference gravity packing, 1,000,188 particles) for
2000 of its 10,000 steps, repartitioning every 1000 steps as the reference benchmark does
and checking the imbalance every 100, with 1, 2, 4, 8 and 16 ranks of one thread each, then
heterogeneous mixes of ranks with unequal thread counts (the analogue of unequal
containers), weighted against unweighted repartitioning. All kernels are compiled before
the timed loop (warm runs fill the cache, and each run compiles in its set-up). Reports particle-steps/s of the time loop, speedup and efficiency
against one rank, and lambda; writes a markdown report and a PNG.

    python tools/bench_scaling.py [--steps 2000] [--ranks 1 2 4 8 16] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchinfo import ROOT, command_line, header, loop_rate  # noqa: E402

# heterogeneous mixes: threads per rank (sums to 16 cores)
MIXES = {"8 ranks, threads 4,4,2,2,1,1,1,1": [4, 4, 2, 2, 1, 1, 1, 1],
         "5 ranks, threads 8,4,2,1,1": [8, 4, 2, 1, 1]}


def mpiexec_path():
    found = shutil.which("mpiexec", path=str(Path(sys.executable).parent)) or shutil.which("mpiexec")
    if not found:
        sys.exit("no mpiexec found")
    return found


def run(ranks, steps, work, tag, threads=None, weighted=True, period=1000):
    scene = yaml.safe_load((ROOT / "configs" / "packing1m.yaml").read_text())
    scene["parallel"] = {"repartition": {"weighted": weighted, "period": period,
                                         "check_every": 100, "imbalance_threshold": 0.1,
                                         "hysteresis": 0.05}}
    if threads:
        scene["parallel"]["threads"] = threads
    path = work / f"{tag}.yaml"
    path.write_text(yaml.safe_dump(scene, sort_keys=False))
    env = dict(os.environ, NUMBA_NUM_THREADS=str(max(threads) if threads else 1))
    cmd = [mpiexec_path(), "-n", str(ranks), sys.executable, "-m", "demflow", "run", str(path),
           "--steps", str(steps), "--quiet", "--out", str(work / tag)]
    if not threads:
        cmd += ["--threads", "1"]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}\n{out.stderr[-3000:]}")
    seconds, rate = loop_rate(out.stderr)
    bal = work / tag / "balance.json"
    data = json.loads(bal.read_text()) if bal.exists() else {}
    lam = data["checks"][-1]["lambda"] if data.get("checks") else 0.0
    return {"seconds": seconds, "rate": rate, "lambda": lam,
            "weights": data.get("weights"), "owned": data.get("owned"), "log": out.stderr}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--ranks", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    ap.add_argument("--out", default=str(ROOT / "benchmarks"))
    ap.add_argument("--name", default="scaling")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    work = Path(os.environ.get("TMPDIR", "/tmp")) / "demflow-scaling"
    work.mkdir(parents=True, exist_ok=True)
    # compile once into the shared cache, serial and parallel kernels both, before timing
    run(1, 5, work, "warm")
    run(1, 5, work, "warm4", threads=[4])
    probe = run(2, 2, work, "probe", period=1)     # and the migration's, at a repartition
    if probe["owned"] is None or len(probe["owned"]) != 2:
        sys.exit("mpiexec did not start one MPI job of 2 ranks (mismatched MPI libraries?):\n"
                 + probe["log"][-2000:])
    homo = {}
    for r in args.ranks:
        homo[r] = run(r, args.steps, work, f"homo{r}")
        print(f"{r} ranks: {homo[r]['rate']:.4g} particle-steps/s", flush=True)
    mixes = {}
    for name, threads in MIXES.items():
        w = run(len(threads), args.steps, work, f"mixw{len(threads)}", threads, True)
        u = run(len(threads), args.steps, work, f"mixu{len(threads)}", threads, False)
        mixes[name] = (w, u)
        print(f"{name}: weighted {w['seconds']:.2f} s, unweighted {u['seconds']:.2f} s", flush=True)
    base = homo[args.ranks[0]]["rate"] / args.ranks[0]
    lines = [f"# Strong scaling on {os.cpu_count()} cores: packing1m, {args.steps} steps", "",
             header(command_line()), "",
             "## Homogeneous: ranks of one thread each", "",
             "| ranks | particle-steps/s | speedup | efficiency | lambda (last check) |",
             "|---|---|---|---|---|"]
    for r, d in homo.items():
        s = d["rate"] / base
        lines.append(f"| {r} | {d['rate']:.4g} | {s:.2f} | {100 * s / r:.0f} % | "
                     f"{d['lambda']:.3f} |")
    lines += ["", "## Heterogeneous: ranks of unequal thread counts (16 cores in all)", "",
              "| ranks | weighted time (s) | unweighted time (s) | time saved | lambda w / u | "
              "final weights (weighted) |", "|---|---|---|---|---|---|"]
    for name, (w, u) in mixes.items():
        lines.append(f"| {name} | {w['seconds']:.2f} | {u['seconds']:.2f} | "
                     f"{100 * (1 - w['seconds'] / u['seconds']):.1f} % | {w['lambda']:.3f} / "
                     f"{u['lambda']:.3f} | {[round(x, 3) for x in w['weights'] or []]} |")
    text = "\n".join(lines) + "\n"
    (out / f"{args.name}.md").write_text(text)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.6))
        rs = list(homo)
        ax.plot(rs, [homo[r]["rate"] / base for r in rs], "o-", label="measured")
        ax.plot(rs, rs, "k--", label="ideal")
        ax.set(xlabel="ranks (1 thread each)", ylabel="speedup", xscale="log", yscale="log",
               title="packing1m strong scaling")
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / f"{args.name}.png", dpi=110)
    except ImportError:
        pass
    print(text)


if __name__ == "__main__":
    main()
