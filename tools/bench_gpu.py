"""GPU ranks, measured on a GPU machine: one GPU on the reference packing, against one CPU rank
of many threads, and the paper's heterogeneous run (one GPU rank beside CPU ranks of unequal
thread counts) with weighted against unweighted repartitioning.

    python tools/bench_gpu.py --out DIR [--parts single,big,cpu,hetero]
        [--steps-1m 10000] [--steps-4m 300] [--cpu-steps 200] [--hetero-steps 2000]
        [--cpu-threads 16] [--hetero-threads 2,2,2,2,2,5] [--modes unweighted,weighted] [--pin] [--rerun]

Each part runs ``demflow run`` in a child process and reads its report: particle-steps/s of
the time loop (set-up and JIT compilation excluded, reported on their own), the device memory
the state holds per particle, and for the MPI runs ``balance.json`` and ``timings.h5``.
Writes DIR/gpu.json, DIR/gpu.md and, for the heterogeneous runs, DIR/hetero-*/plots/*.png.
The ideal gain of weighting comes from the rank speeds measured in the unweighted run:
unweighted, the step lasts max_i(n_i / s_i); weighted at best N / sum(s_i).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchinfo import ROOT, command_line, header  # noqa: E402

KERNEL_STAGES = ("integrate_first", "contact_search", "history_remap", "contact_forces",
                 "walls", "gravity", "integrate_final")


def scene_file(work: Path, name: str, base: str, **over) -> Path:
    d = yaml.safe_load((ROOT / "configs" / base).read_text())
    for k, v in over.items():
        if isinstance(v, dict):
            d.setdefault(k, {}).update(v)
        else:
            d[k] = v
    path = work / f"{name}.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path


def parse(log: str) -> dict:
    m = re.search(r"done: ([\d,]+) steps in ([\d.]+) s \(([\d.e+]+) particle-steps/s; set-up "
                  r"and compilation ([\d.]+) s", log)
    if not m:
        raise RuntimeError("no report in the log:\n" + log[-3000:])
    out = {"steps": int(m.group(1).replace(",", "")), "seconds": float(m.group(2)),
           "rate": float(m.group(3)), "setup_s": float(m.group(4))}
    d = re.search(r"state (\d+) B/particle .*?device memory in use (\d+) of (\d+) MiB", log)
    if d:
        out.update(state_bytes_per_particle=int(d.group(1)), device_used_mib=int(d.group(2)),
                   device_total_mib=int(d.group(3)))
    # the run's time per stage (s), rank 0's where several ranks ran
    table = log[log.find("time per stage in the time loop:"):]
    out["stages"] = {k: float(v) for k, v in
                     re.findall(r"^  (\w[\w ]*?)\s+([\d.]+) s", table, re.M)[:20]}
    b = re.search(r"([\d,]+) neighbour-list builds", log)
    if b:
        out["builds"] = int(b.group(1).replace(",", ""))
    return out


def demflow(args, env=None, ranks=None):
    cmd = [sys.executable, "-m", "demflow", *map(str, args)]
    if ranks:
        mpi = (os.environ.get("DEMFLOW_MPIEXEC")          # the environment's own first
               or shutil.which("mpiexec", path=str(Path(sys.executable).parent))
               or shutil.which("mpiexec"))
        cmd = [mpi, *os.environ.get("DEMFLOW_MPIEXEC_ARGS", "").split(), "-n", str(ranks)] + cmd
    t0 = time.perf_counter()
    res = subprocess.run(cmd, env=dict(os.environ, **(env or {})), capture_output=True,
                         text=True, cwd=ROOT)
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{res.stderr[-4000:]}")
    # the process's whole time (start, set-up, loop, output and exit), beside the run's own
    print(res.stderr[-1500:] + f"process wall time: {time.perf_counter() - t0:.1f} s", flush=True)
    return res.stderr


def part_single(work, args):
    out = {}
    for precision in ("float64", "float32"):
        path = scene_file(work, f"p1m-{precision}", "packing1m.yaml", precision=precision)
        log = demflow(["run", path, "--device", "cuda", "--steps", args.steps_1m, "--quiet",
                       "--out", work / f"p1m-{precision}"])
        out[precision] = parse(log)
    return out


def part_big(work, args):
    path = scene_file(work, "p4m", "packing4m.yaml")
    return parse(demflow(["run", path, "--device", "cuda", "--steps", args.steps_4m, "--quiet",
                          "--out", work / "p4m"]))


def part_cpu(work, args):
    path = scene_file(work, "p1m-cpu", "packing1m.yaml")
    env = {"NUMBA_NUM_THREADS": str(args.cpu_threads)}
    demflow(["run", path, "--steps", 5, "--quiet", "--threads", args.cpu_threads, "--out",
             work / "p1m-cpu-warm"], env)                 # compiles the parallel kernels
    return parse(demflow(["run", path, "--steps", args.cpu_steps, "--quiet", "--threads",
                          args.cpu_threads, "--out", work / "p1m-cpu"], env))


def out_dir_of(work: Path) -> Path:
    return work.parent


def part_hetero(work, args):
    cpu = [int(t) for t in args.hetero_threads.split(",")]
    ranks = len(cpu) + 1
    threads = [1] + cpu
    devices = ["cuda"] + ["cpu"] * len(cpu)
    out = {"ranks": ranks, "threads": threads, "devices": devices}
    env = {"NUMBA_NUM_THREADS": str(max(threads))}
    modes = args.modes.split(",")
    for tag in modes * args.pairs:       # alternating
        repartition = repartition_of(tag)
        output = {"thermo": THERMO_EVERY}
        if args.rerun:
            output["rerun"] = {"every": 100, "recording": False}
        path = scene_file(work, f"hetero-{tag}", "packing1m.yaml", parallel={
            "threads": threads, "devices": devices, "repartition": repartition,
            "pin": args.pin}, output=output)
        run_dir = work / f"hetero-{tag}"
        log = demflow(["run", path, "--steps", args.hetero_steps, "--quiet", "--out", run_dir],
                      env, ranks=ranks)
        res = parse(log)
        bal = json.loads((run_dir / "balance.json").read_text())
        res["balance"] = bal
        advice = bal.get("fastest_alone")
        if advice and advice.get("taken"):
            # from the thermo interval after the one of the repartition that took every
            # particle: the run's steady rate once the mix is left
            res["rate_after_take"] = rate_after(run_dir / "log.txt",
                                                advice["step"] + THERMO_EVERY)
        if args.rerun:      # the per-rank series (no rerun-sdk needed), plotted by demflow plot
            shutil.copy(run_dir / "timings.h5", out_dir_of(work) / f"timings-{tag}.h5")
        out.setdefault(tag, []).append(res)
    if "unweighted" not in out or "weighted" not in out:
        return out          # the gain of weighting needs both
    # rank speeds (particles x steps per kernel second) from the unweighted runs
    steps = out["unweighted"][-1]["steps"]
    out["rank_speeds"], out["ideal_gain"] = ideal_gain(out["unweighted"][-1]["balance"], steps)
    tw = min(r["seconds"] for r in out["weighted"])
    tu = min(r["seconds"] for r in out["unweighted"])
    out["achieved_gain"] = 1.0 - tw / tu
    out["steps"] = steps
    return out


THERMO_EVERY = 100


def repartition_of(mode: str) -> dict:
    """parallel.repartition of a heterogeneous mode: every 1,000 steps or when lambda > 0.1
    (checked every 100); unweighted: equal shares; affine: the affine cost model; static:
    the first repartition only (no period, no later check); take: weighted, the fastest
    rank alone when it would be faster; try: weighted, the fastest rank tried alone for a
    check interval where its estimate is within try_factor of the mix's step, kept alone
    only if it measured faster. One trigger each, weighted, after the first
    repartition that every mode makes from the first checks: period: every 500 steps, no
    imbalance check; imbalance: lambda > 0.1 only; skin: whenever the neighbour skin is
    used up (``on_rebuild``), nothing else."""
    rep = {"weighted": mode != "unweighted", "period": 1000, "check_every": 100,
           "imbalance_threshold": 0.1, "hysteresis": 0.05}
    if mode == "affine":
        rep["cost_model"] = "affine"
    if mode == "static":
        rep.update(period=0, check_every=10 ** 9)
    if mode in ("take", "try"):
        rep["fastest_alone"] = mode
    if mode == "period":
        rep.update(period=500, check_every=10 ** 9)
    if mode == "imbalance":
        rep["period"] = 0
    if mode == "skin":
        rep.update(period=0, check_every=10 ** 9, on_rebuild=True)
    return rep


def ideal_gain(balance: dict, steps: int) -> tuple[list, float]:
    """(rank speeds, ideal gain of weighting) from an unweighted run's balance.json: each
    rank's particles x steps per kernel second; equal shares make a step last
    max(n_i / s_i), shares by speed N / sum(s_i)."""
    speeds = []
    for owned, sec in zip(balance["owned"], balance["seconds_per_stage"]):
        kernel = sum(sec.get(k, 0.0) for k in KERNEL_STAGES)
        speeds.append(owned * steps / kernel if kernel > 0 else 0.0)
    t_un = max(o / v for o, v in zip(balance["owned"], speeds) if v > 0)
    return speeds, 1.0 - (sum(balance["owned"]) / sum(speeds)) / t_un


def rate_after(log: Path, step: int) -> float | None:
    """Particle-steps/s over the thermo intervals that end after ``step`` (from log.txt's
    thermo lines: step first, the interval's particle-steps/s last), the particle count
    constant: total steps over the summed interval times."""
    rows = []
    for line in log.read_text().splitlines():
        f = line.split()
        if len(f) > 2 and f[0] == "thermo:" and f[1].replace(",", "").isdigit():
            rows.append((int(f[1].replace(",", "")), float(f[-1])))
    steps = seconds = 0.0
    for (s0, _), (s1, rate) in zip(rows, rows[1:]):
        if s0 >= step and rate > 0:
            steps += s1 - s0
            seconds += (s1 - s0) / rate
    return steps / seconds if seconds else None


def throughput(r) -> str:
    return f"{r['steps']:,} steps in {r['seconds']:.2f} s: {r['rate']:.3e} particle-steps/s"


def report(res, args) -> str:
    lines = [header(command_line()), "", f"GPU: {res.get('card', 'unknown')}", ""]
    if "single" in res:
        lines += ["## One GPU, configs/packing1m.yaml (1,000,188 particles)", "",
                  "| precision | steps | loop (s) | particle-steps/s | set-up + JIT (s) | "
                  "state B/particle | device MiB in use |", "|---|---|---|---|---|---|---|"]
        for p, r in res["single"].items():
            lines.append(f"| {p} | {r['steps']:,} | {r['seconds']:.2f} | {r['rate']:.3e} | "
                         f"{r['setup_s']:.1f} | {r.get('state_bytes_per_particle', '')} | "
                         f"{r.get('device_used_mib', '')} |")
        lines.append("")
    if "big" in res:
        r = res["big"]
        lines += ["## One GPU, configs/packing4m.yaml", "",
                  f"{throughput(r)}; the state holds {r.get('state_bytes_per_particle')} "
                  f"B/particle on the device; {r.get('device_used_mib')} of "
                  f"{r.get('device_total_mib')} MiB in use.", ""]
    if "cpu" in res:
        r = res["cpu"]
        lines += [f"## One CPU rank, {args.cpu_threads} threads, configs/packing1m.yaml", "",
                  f"{throughput(r)}."]
        if "single" in res:
            lines.append(f"GPU (float64) / CPU rank: "
                         f"{res['single']['float64']['rate'] / r['rate']:.1f}x.")
        lines.append("")
    if "hetero" in res:
        h = res["hetero"]
        lines += ["## Heterogeneous run: one GPU rank and CPU ranks of unequal threads", "",
                  f"{h['ranks']} ranks, devices {h['devices']}, threads {h['threads']}; "
                  f"configs/packing1m.yaml, {args.hetero_steps} steps; repartition every 1000 "
                  "steps or when lambda > 0.1 (checked every 100); ranks "
                  f"{'pinned to cores of their own' if args.pin else 'not pinned'}.", "",
                  "| mode | loop (s), each run | last lambda | final owned | final weights | "
                  "fastest rank alone (step: rank, its ms a step alone / the mix's) |",
                  "|---|---|---|---|---|---|"]
        for tag in ("unweighted", "weighted", "affine", "take"):
            if tag not in h:
                continue
            runs = h[tag]
            b = runs[-1]["balance"]
            lam = b["checks"][-1]["lambda"] if b["checks"] else 0.0
            times = ", ".join(f"{r['seconds']:.2f}" for r in runs)
            a = b.get("fastest_alone")
            advice = "not found" if not a else (
                f"{a['step']}: rank {a['rank']}, {1e3 * a['alone_step_s']:.3g} / "
                f"{1e3 * a['mix_step_s']:.3g}{', taken' if a['taken'] else ''}")
            lines.append(f"| {tag} | {times} | "
                         f"{lam:.3f} | {b['owned']} | "
                         f"{[round(w, 3) for w in b['weights']]} | {advice} |")
        after = [r for r in h.get("take", []) if r.get("rate_after_take")]
        if after:
            lines += ["", "take, after the repartition that left the mix (from the thermo "
                      "intervals): " + ", ".join(f"{r['rate_after_take']:.3e}" for r in after)
                      + " particle-steps/s (particles x steps a second of the whole run's "
                      "step, all ranks still stepping)."]
        if "ideal_gain" in h:
            lines += [
                "", f"Rank speeds (particle-steps per kernel second, unweighted run): "
                f"{[f'{s:.3g}' for s in h['rank_speeds']]}.",
                f"Ideal gain of weighting from these speeds: {100 * h['ideal_gain']:.1f} %; "
                f"achieved (best weighted against best unweighted): "
                f"{100 * h['achieved_gain']:.1f} %."]
        lines += ["", "Per-rank load, weights, lambda, communication and wait time over "
                  "time: `demflow plot` of `timings-*.h5` (with --rerun).", ""]
        lines += hetero_against_alone(res, h)
    return "\n".join(lines)


def hetero_against_alone(res, h) -> list[str]:
    """The mixed run beside its fastest rank alone: the GPU by itself (part single, float64)
    and one CPU rank of the host's threads (part cpu), on the same packing; the ideal of the
    mix from the speeds alone is their sum."""
    alone = {}
    if "single" in res:
        alone["the GPU alone (float64)"] = res["single"]["float64"]["rate"]
    if "cpu" in res:
        alone["one CPU rank of the host's threads"] = res["cpu"]["rate"]
    if not alone:
        return []
    lines = ["| run | particle-steps/s |", "|---|---|"]
    lines += [f"| {k} | {v:.3e} |" for k, v in alone.items()]
    best = {tag: max(r["rate"] for r in h[tag])
            for tag in ("unweighted", "weighted", "affine", "take") if tag in h}
    after = [r["rate_after_take"] for r in h.get("take", []) if r.get("rate_after_take")]
    if after:
        best["take, after the repartition that took every particle"] = max(after)
    lines += [f"| mixed, {tag} (best run) | {v:.3e} |" for tag, v in best.items()]
    fastest = max(alone.values())
    mixed = max(best.values())
    lines += ["", f"Best mixed run / fastest run alone: {mixed / fastest:.2f} "
              f"(the mix {'beats' if mixed > fastest else 'does not beat'} its fastest rank "
              f"alone); ideal from the speeds alone: {sum(alone.values()):.3e} "
              "particle-steps/s.", ""]
    return lines


def run_parts(out: Path, name: str, parts: dict, args, report) -> dict:
    """Run the parts named in ``args.parts`` (each ``parts[name](work, args)``) in order,
    keeping the results, with the GPU's name (key card), in OUT/name.json (results of earlier calls
    stay) and ``report(results, args)`` in OUT/name.md after each part."""
    work = out / "work"
    work.mkdir(parents=True, exist_ok=True)
    res_path = out / f"{name}.json"
    res = json.loads(res_path.read_text()) if res_path.exists() else {}
    smi = shutil.which("nvidia-smi")
    if smi:
        res["card"] = subprocess.run([smi, "-L"], capture_output=True, text=True).stdout.strip()
    for part in args.parts.split(","):
        res[part] = parts[part](work, args)
        res_path.write_text(json.dumps(res, indent=1))
        (out / f"{name}.md").write_text(report(res, args).rstrip("\n") + "\n")
    return res


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--parts", default="single,big,cpu,hetero")
    ap.add_argument("--steps-1m", type=int, default=10000)
    ap.add_argument("--steps-4m", type=int, default=300)
    ap.add_argument("--cpu-steps", type=int, default=200)
    ap.add_argument("--cpu-threads", type=int, default=16)
    ap.add_argument("--hetero-steps", type=int, default=2000)
    ap.add_argument("--hetero-threads", default="2,2,2,2,2,5")
    ap.add_argument("--pairs", type=int, default=2, help="weighted/unweighted pairs")
    ap.add_argument("--pin", action="store_true",
                    help="heterogeneous runs with parallel.pin (each rank on its own cores)")
    ap.add_argument("--modes", default="unweighted,weighted",
                    help="heterogeneous modes, of unweighted, weighted, affine (the affine "
                         "cost model) and take (weighted, fastest_alone: take)")
    ap.add_argument("--rerun", action="store_true",
                    help="write the heterogeneous runs' per-rank series (timings-*.h5, for "
                         "demflow plot)")
    args = ap.parse_args()
    parts = {k[len("part_"):]: v for k, v in globals().items() if k.startswith("part_")}
    run_parts(Path(args.out), "gpu", parts, args, report)
    print((Path(args.out) / "gpu.md").read_text())


if __name__ == "__main__":
    main()
