"""Strong scaling over GPU ranks, and GPU ranks beside CPU ranks, on one GPU node.

    python tools/bench_multigpu.py --out DIR [--ranks 1,2,4] [--steps 1000]
        [--scene packing4m.yaml] [--mixed-threads 5,5,5] [--pairs 1]

Part ``scaling``: ``mpiexec -n G demflow run SCENE --device cuda`` for each G of ``--ranks``,
one rank per GPU. Rank i takes GPU i modulo the node's GPU count, so where the node has fewer
GPUs than ranks, ranks share a GPU; the report says how many GPUs each run used, and the
speedup over one rank is then a measure of the decomposition's overhead, not of scaling.
Part ``mixed``: the node's GPUs, one rank each, plus CPU ranks of ``--mixed-threads`` threads,
weighted against unweighted repartitioning (alternating, ``--pairs`` pairs).

Each run's particle-steps/s (time loop only; set-up and JIT compilation reported on their
own), per-rank kernel, communication (ghost exchange and migration) and wait (collective
decisions) seconds, lambda, and its ``timings.h5`` (per-rank series over time, for
``demflow plot``) go to DIR/multigpu.json, DIR/multigpu.md and DIR/timings-<run>.h5.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_gpu import KERNEL_STAGES, demflow, parse, scene_file  # noqa: E402
from benchinfo import command_line, header  # noqa: E402

COMM_STAGES = ("ghost_exchange", "rcb_migrate")
WAIT_STAGES = ("measure_load", "decide_repartition", "rebuild_check")


def gpus() -> list[str]:
    smi = shutil.which("nvidia-smi")
    if not smi:
        return []
    out = subprocess.run([smi, "-L"], capture_output=True, text=True).stdout
    return [line for line in out.splitlines() if line.startswith("GPU")]


def per_rank(bal: dict) -> list[dict]:
    rows = []
    for owned, dev, sec in zip(bal["owned"], bal["devices"], bal["seconds_per_stage"]):
        rows.append({"device": dev, "owned": owned,
                     "kernels": sum(sec.get(k, 0.0) for k in KERNEL_STAGES),
                     "comm": sum(sec.get(k, 0.0) for k in COMM_STAGES),
                     "wait": sum(sec.get(k, 0.0) for k in WAIT_STAGES)})
    return rows


def one_run(work: Path, out: Path, tag: str, args, devices, threads, weighted=True):
    ranks = len(devices)
    parallel = {"devices": devices, "threads": threads,
                "repartition": {"weighted": weighted, "period": 1000, "check_every": 100,
                                "imbalance_threshold": 0.1, "hysteresis": 0.05}}
    path = scene_file(work, tag, args.scene, parallel=parallel,
                      output={"rerun": {"every": 100, "recording": False}})
    run_dir = work / tag
    env = {"NUMBA_NUM_THREADS": str(max(threads))}
    cmd = ["run", path, "--steps", args.steps, "--quiet", "--out", run_dir]
    if ranks == 1:      # the per-rank lists apply under MPI only
        cmd += ["--device", devices[0], "--threads", threads[0]]
    res = parse(demflow(cmd, env, ranks=ranks if ranks > 1 else None))
    bal_path = run_dir / "balance.json"
    if bal_path.exists():
        bal = json.loads(bal_path.read_text())
        res["ranks"] = per_rank(bal)
        res["lambda"] = [c["lambda"] for c in bal["checks"]]
        res["repartitions"] = len(bal["repartitions"])
    if (run_dir / "timings.h5").exists():
        shutil.copy(run_dir / "timings.h5", out / f"timings-{tag}.h5")
    return res


def part_scaling(work, out, args, n_gpus):
    res = {}
    for g in [int(r) for r in args.ranks.split(",")]:
        r = one_run(work, out, f"scaling-{g}", args, ["cuda"] * g, [1] * g)
        r["gpus_used"] = min(g, n_gpus)
        res[str(g)] = r
    return res


def part_mixed(work, out, args, n_gpus):
    cpu = [int(t) for t in args.mixed_threads.split(",")]
    devices = ["cuda"] * n_gpus + ["cpu"] * len(cpu)
    threads = [1] * n_gpus + cpu
    res = {"devices": devices, "threads": threads}
    for weighted in (False, True) * args.pairs:
        tag = "weighted" if weighted else "unweighted"
        res.setdefault(tag, []).append(
            one_run(work, out, f"mixed-{tag}", args, devices, threads, weighted))
    return res


def rank_table(r) -> list[str]:
    lines = ["| rank | device | owned at the end | kernels (s) | communication (s) | wait (s) |",
             "|---|---|---|---|---|---|"]
    for i, k in enumerate(r.get("ranks", [])):
        lines.append(f"| {i} | {k['device']} | {k['owned']:,} | {k['kernels']:.2f} | "
                     f"{k['comm']:.2f} | {k['wait']:.2f} |")
    return lines


def report(res, args) -> str:
    lines = [header(command_line()), "", f"GPUs: {'; '.join(res['gpus']) or 'none'}", ""]
    if "scaling" in res:
        sc = res["scaling"]
        base = sc[min(sc, key=int)]["seconds"]
        lines += [f"## Strong scaling, {Path(args.scene).name}, {args.steps} steps", "",
                  "| ranks | GPUs used | loop (s) | particle-steps/s | speedup | efficiency "
                  "per GPU | last lambda | set-up + JIT (s) |", "|---|---|---|---|---|---|---|---|"]
        for g, r in sorted(sc.items(), key=lambda kv: int(kv[0])):
            speedup = base / r["seconds"]
            lam = r["lambda"][-1] if r.get("lambda") else 0.0
            lines.append(f"| {g} | {r['gpus_used']} | {r['seconds']:.2f} | {r['rate']:.3e} | "
                         f"{speedup:.2f} | {speedup / r['gpus_used']:.2f} | {lam:.3f} | "
                         f"{r['setup_s']:.1f} |")
        for g, r in sorted(sc.items(), key=lambda kv: int(kv[0])):
            if int(g) > 1:
                lines += ["", f"Per rank, {g} ranks:", ""] + rank_table(r)
        lines.append("")
    if "mixed" in res:
        m = res["mixed"]
        lines += [f"## GPU ranks beside CPU ranks, {Path(args.scene).name}, {args.steps} steps", "",
                  f"devices {m['devices']}, threads {m['threads']}", "",
                  "| mode | loop (s), each run | lambda at the end | repartitions |",
                  "|---|---|---|---|"]
        for tag in ("unweighted", "weighted"):
            runs = m[tag]
            times = ", ".join(f"{r['seconds']:.2f}" for r in runs)
            lam = runs[-1]["lambda"][-1] if runs[-1].get("lambda") else 0.0
            lines.append(f"| {tag} | {times} | {lam:.3f} | {runs[-1].get('repartitions')} |")
        tw = min(r["seconds"] for r in m["weighted"])
        tu = min(r["seconds"] for r in m["unweighted"])
        lines += ["", f"Weighting saves {100 * (1 - tw / tu):.1f} % of the time loop.", ""]
        for tag in ("unweighted", "weighted"):
            lines += [f"Per rank, {tag}:", ""] + rank_table(m[tag][-1]) + [""]
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--parts", default="scaling,mixed")
    ap.add_argument("--scene", default="packing4m.yaml")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--ranks", default="1,2,4")
    ap.add_argument("--mixed-threads", default="5,5,5")
    ap.add_argument("--pairs", type=int, default=1)
    args = ap.parse_args()
    out = Path(args.out)
    work = out / "work"
    work.mkdir(parents=True, exist_ok=True)
    res_path = out / "multigpu.json"
    res = json.loads(res_path.read_text()) if res_path.exists() else {}
    res["gpus"] = gpus()
    n_gpus = max(1, len(res["gpus"]))
    for part in args.parts.split(","):
        res[part] = globals()[f"part_{part}"](work, out, args, n_gpus)
        res_path.write_text(json.dumps(res, indent=1))
    (out / "multigpu.md").write_text(report(res, args) + "\n")
    print((out / "multigpu.md").read_text())


if __name__ == "__main__":
    main()
