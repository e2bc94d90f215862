"""The balancer where the load moves, on unequal devices: a hopper discharge of about a
million spheres on one GPU rank beside CPU ranks of unequal thread counts (the paper's
heterogeneous experiment, on a flowing scene), weighted against unweighted repartitioning
against a static partition, beside the GPU alone and one CPU rank of the host's threads.

    python tools/bench_hetero_hopper.py --out DIR [--parts gpu,cpu,mix] [--cells 110]
        [--steps 3000] [--cpu-steps 300] [--threads 2,2,2,2,2,5] [--modes unweighted,
        weighted,static,take] [--pin] [--first-device cuda]

The scene is configs/hopper.yaml's conical silo (configs/geometry/hopper.stl: radius 50 mm,
a 30-degree cone down to an orifice of radius 10 mm at z = 0, lengths in m) and its material
and Hertz-Mindlin law, filled with the spheres of a cubic lattice of ``cells`` per axis in
the box |x|, |y| < 33 mm, z from 42 to 108 mm, that lie in the cylinder of radius 33 mm
(pi/4 of cells^3: 1,045,000 spheres of diameter 0.48 mm, 0.8 of the spacing, at 110 cells),
every sphere started at 1.5 m/s downwards (plus up to 0.1 m/s at random); the neighbour skin
is half a diameter. Within the first thousand steps the outer lower layers land on the cone
and pile up there (0.08 contacts per sphere at step 3,000), while the column moves down
through the RCB cuts that the first partition set (about 8 mm, 16 diameters, in 3,000 steps
of 1.7 us): a partition is soon wrong, which is what the balancer must follow. The spheres
are written as a particle file (positions, radii, velocities) by this script.

Modes, each on the same ranks (rank 0 the GPU, 1 thread; the CPU ranks of ``threads``):
* weighted: repartition by the measured loads, every 1,000 steps or when lambda =
  (L_max - L_avg) / L_max exceeds 0.1 (checked every 100 steps);
* unweighted: the same triggers, equal-count partitions;
* static: the first weighted repartition only (no period, no later check);
* affine: weighted, with the affine cost model (a rank's step time a + b n fitted to its
  last windows: a GPU rank's launch overhead is its a);
* take: weighted, with ``fastest_alone: take`` (the fastest rank is given every particle
  when it alone would be faster than the mix);
* try: weighted, with ``fastest_alone: try`` (the fastest rank is tried alone for a check
  interval where its estimate is below try_factor times the mix's step, and keeps every
  particle only if it measured faster alone);
* period, imbalance, skin: weighted, with one trigger each after the first repartition
  (every 500 steps; lambda > 0.1 only; whenever the neighbour skin is used up).
The ideal gain of weighting, from the rank speeds of the unweighted run (particles x steps
per kernel second): equal shares make a step last max(n_i / s_i), shares by speed N /
sum(s_i). The cost of the repartitions on the GPU rank is its time in their migrations
(``rcb_migrate``: the bisection, the exchange of the particles that move and their upload),
against its loop time; balance.json's ``migrations`` give each one's time on every rank and
the particles that changed rank. Each call adds its modes to DIR/hetero_hopper.json (runs of
the same ranks), so that the modes can be run in several calls.

Writes DIR/hetero_hopper.json, DIR/hetero_hopper.md and DIR/hetero_hopper.png (lambda over
the steps in each mode, the GPU rank's weight, the per-rank loads at each weighted
repartition), and each run's log and balance.json as DIR/logs/<mode>_log.txt and
<mode>_balance.json; the json and the logs are written as each mode ends, so a call cut short
keeps the modes that finished. ``--report-only`` writes the report and the plot again from
the json. ``--from-logs DIR`` reads runs cut short instead (DIR/<mode>_log.txt, and
DIR/unweighted_balance.json for the rank speeds): each mode's rate over the thermo intervals
after the first, its time saved against unweighted, and the ideal gain.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_gpu import (demflow, ideal_gain, parse, rate_after, repartition_of,  # noqa: E402
                       run_parts)
from benchinfo import ROOT, command_line, header  # noqa: E402

from demflow.parallel.migrate import migration_costs  # noqa: E402

HALF = 0.033            # m, the radius of the lattice's cylinder (clear of the cone above
                        # z = 40 mm)
Z_LO, Z_HI = 0.042, 0.108     # m
SPEED = 1.5             # m/s downwards
SKIN_D = 0.5            # the neighbour skin, in diameters
THERMO_EVERY = 100
# the stages of a repartition step that a step without one does not run
REPARTITION_STAGES = ("rcb_migrate",)
MODES = ("unweighted", "weighted", "affine", "static", "take", "try", "period", "imbalance",
         "skin")


def diameter(cells: int) -> float:
    """The spheres' diameter (m): 0.8 of the lattice spacing."""
    return 0.8 * min(2.0 * HALF, Z_HI - Z_LO) / cells


def write_bed(work: Path, cells: int, seed: int = 1) -> Path:
    """The lattice of ``cells``^3 spheres, all falling, as a particle file."""
    import h5py

    spacing = 2.0 * HALF / cells
    axis = -HALF + spacing * (np.arange(cells) + 0.5)
    zs = Z_LO + (Z_HI - Z_LO) / cells * (np.arange(cells) + 0.5)
    x = np.stack(np.meshgrid(axis, axis, zs, indexing="ij"), axis=-1).reshape(-1, 3)
    x = x[np.hypot(x[:, 0], x[:, 1]) < HALF]      # the cylinder that clears the cone
    rng = np.random.default_rng(seed)
    v = 0.1 / math.sqrt(3.0) * rng.uniform(-1.0, 1.0, x.shape)
    v[:, 2] -= SPEED
    path = work / f"hopper-bed-{cells}.h5"
    if path.exists():
        return path
    with h5py.File(path, "w") as f:
        f["x"] = x
        f["radius"] = np.full(len(x), 0.5 * diameter(cells))
        f["v"] = v
        f["omega"] = np.zeros_like(x)
    return path


def scene(work: Path, name: str, cells: int, parallel: dict | None) -> Path:
    d = yaml.safe_load((ROOT / "configs" / "hopper.yaml").read_text())
    d["name"] = name
    d["walls"]["meshes"] = [{"file": str(ROOT / "configs" / "geometry" / "hopper.stl")}]
    d["particles"] = [{"file": {"path": str(write_bed(work, cells)), "material": "beads"}}]
    # the skin scaled to these spheres (hopper.yaml's 1 mm is 0.3 of its 3.3 mm spheres, two
    # diameters of these: hundreds of list entries a sphere)
    d["neighbour"] = {"skin": SKIN_D * diameter(cells)}
    d["output"] = {"thermo": THERMO_EVERY}
    d["time"] = {"dt": "auto", "steps": 1}       # the command line gives the steps
    if parallel:
        d["parallel"] = parallel
    path = work / f"{name}.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path


def part_gpu(work, args):
    path = scene(work, "hopper-gpu", args.cells, None)
    log = demflow(["run", path, "--device", args.first_device, "--steps", args.steps,
                   "--quiet", "--overwrite", "--out", work / "hopper-gpu"])
    keep_log(work.parent, work / "hopper-gpu", "gpu")
    return parse(log)


def part_cpu(work, args):
    path = scene(work, "hopper-cpu", args.cells, None)
    env = {"NUMBA_NUM_THREADS": str(args.cpu_threads)}
    log = demflow(["run", path, "--steps", args.cpu_steps, "--quiet", "--overwrite",
                   "--threads", args.cpu_threads, "--out", work / "hopper-cpu"], env)
    keep_log(work.parent, work / "hopper-cpu", "cpu16")
    return parse(log)


def part_mix(work, args):
    cpu = [int(t) for t in args.threads.split(",")]
    threads, devices = [1] + cpu, [args.first_device] + ["cpu"] * len(cpu)
    out = {"ranks": len(threads), "threads": threads, "devices": devices}
    earlier = work.parent / "hetero_hopper.json"
    if earlier.exists():      # the modes of earlier calls on the same ranks stay
        prev = json.loads(earlier.read_text()).get("mix") or {}
        if all(prev.get(k) == out[k] for k in out):
            out = prev
    env = {"NUMBA_NUM_THREADS": str(max(threads))}
    for mode in args.modes.split(","):
        name = f"hopper-{mode}"
        path = scene(work, name, args.cells, {"threads": threads, "devices": devices,
                                              "repartition": repartition_of(mode),
                                              "pin": args.pin})
        run_dir = work / name
        res = parse(demflow(["run", path, "--steps", args.steps, "--quiet", "--overwrite",
                             "--out", run_dir], env, ranks=len(threads)))
        bal = json.loads((run_dir / "balance.json").read_text())
        res["balance"] = bal
        gpu = bal["seconds_per_stage"][0]
        n_rep = len(bal["repartitions"])
        res["gpu_repartition_s"] = sum(gpu.get(k, 0.0) for k in REPARTITION_STAGES)
        res["repartitions"] = n_rep
        res["migrations"] = migration_costs(bal.get("migrations"))
        advice = bal.get("fastest_alone")
        if advice and advice.get("taken") and advice.get("kept", True):
            res["rate_after_take"] = rate_after(run_dir / "log.txt",
                                                advice["step"] + THERMO_EVERY)
        out[mode] = res
        keep_mode(work.parent, mode, run_dir, out)
    if "unweighted" in out:
        un = out["unweighted"]
        out["rank_speeds"], out["ideal_gain"] = ideal_gain(un["balance"], un["steps"])
        for mode in MODES[1:]:
            if mode in out:
                out[f"gain_{mode}"] = 1.0 - out[mode]["seconds"] / un["seconds"]
    return out


def keep_log(out: Path, run_dir: Path, name: str, *more: str) -> None:
    """A run's log.txt (and the files ``more`` of its folder) as OUT/logs/<name>_<file>."""
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    for f in ("log.txt", *more):
        shutil.copyfile(run_dir / f, logs / f"{name}_{f}")


def keep_mode(out: Path, mode: str, run_dir: Path, mix: dict) -> None:
    """As soon as a mode has run: its log and balance.json into OUT/logs (as ``--from-logs``
    reads them), and the modes so far into OUT/hetero_hopper.json, so that a call cut short
    by its time limit keeps every mode that finished."""
    keep_log(out, run_dir, mode, "balance.json")
    path = out / "hetero_hopper.json"
    res = json.loads(path.read_text()) if path.exists() else {}
    res["mix"] = mix
    path.write_text(json.dumps(res, indent=1))


def plot(mix: dict, path: Path) -> None:
    """Three panels: lambda at each imbalance check of every mode; the GPU rank's (rank 0's)
    weight from each repartition on; the kernel seconds of each rank since the previous
    repartition, at each repartition of the weighted run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    modes = [m for m in MODES if m in mix]
    if not modes:
        return
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    last = 1
    for mode in modes:
        bal = mix[mode]["balance"]
        checks = bal["checks"]
        ax[0].plot([c["step"] for c in checks], [c["lambda"] for c in checks], marker=".",
                   label=mode)
        reps = bal["repartitions"]
        end = max([c["step"] for c in checks] + [r["step"] for r in reps] + [1])
        last = max(last, end)
        steps = [0] + [r["step"] for r in reps] + [end]
        w0 = [1.0 / mix["ranks"]] + [r["weights"][0] for r in reps]
        ax[1].step(steps, w0 + w0[-1:], where="post", label=mode)
    ax[0].set(xlabel="step", ylabel="lambda (1)", title="lambda = (Lmax - Lavg)/Lmax")
    ax[0].legend(fontsize=7)
    ax[1].set(xlabel="step", ylabel="weight (1)", title="the GPU rank's share of the particles")
    ax[1].legend(fontsize=7)
    mode = "weighted" if "weighted" in mix else modes[0]
    reps = mix[mode]["balance"]["repartitions"]
    for r in range(mix["ranks"]):
        ax[2].plot([x["step"] for x in reps], [x["loads"][r] for x in reps], marker="o",
                   label=f"rank {r} ({mix['devices'][r]}, {mix['threads'][r]} thr.)")
    ax[2].set(xlabel="step", ylabel="kernel time since last repartition (s)",
              title=f"per-rank load at each repartition ({mode})")
    ax[2].legend(fontsize=6)
    for a in ax:
        a.set_xlim(0, last)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def report(res, args) -> str:
    # the run's own header and settings, kept in the json, so that --report-only on another
    # machine does not name that machine
    meta = res.setdefault("meta", {"header": header(command_line()),
                                   "first_device": args.first_device,
                                   "cpu_threads": args.cpu_threads, "pin": args.pin})
    args = argparse.Namespace(**{k: v for k, v in meta.items() if k != "header"})
    lines = ["# The balancer where the load moves: a hopper on one GPU rank and CPU ranks", "",
             meta["header"], "", f"GPU: {res.get('card', 'none')}", "",
             " ".join(__doc__.split("\n\n")[2].split()), "",
             __doc__.split("\n\n")[3], ""]
    alone = {}
    if "gpu" in res:
        r = res["gpu"]
        alone["the GPU alone"] = r["rate"]
        lines.append(f"- the GPU alone ({args.first_device}): {r['steps']:,} steps in "
                     f"{r['seconds']:.2f} s, {r['rate']:.3e} particle-steps/s")
    if "cpu" in res:
        r = res["cpu"]
        alone[f"one CPU rank of {args.cpu_threads} threads"] = r["rate"]
        lines.append(f"- one CPU rank of {args.cpu_threads} threads: {r['steps']:,} steps in "
                     f"{r['seconds']:.2f} s, {r['rate']:.3e} particle-steps/s")
    if alone:
        lines.append("")
    if "mix" in res:
        m = res["mix"]
        lines += [f"{m['ranks']} ranks, devices {m['devices']}, threads {m['threads']}; "
                  f"{'pinned to cores of their own' if args.pin else 'not pinned'}.", "",
                  "| mode | loop (s) | particle-steps/s | repartitions | the GPU rank's "
                  "repartition time (s, share of the loop) | final owned |",
                  "|---|---|---|---|---|---|"]
        for mode in MODES:
            if mode not in m:
                continue
            r = m[mode]
            lines.append(f"| {mode} | {r['seconds']:.2f} | {r['rate']:.3e} | "
                         f"{r['repartitions']} | {r['gpu_repartition_s']:.3f} "
                         f"({100 * r['gpu_repartition_s'] / r['seconds']:.1f} %) | "
                         f"{r['balance']['owned']} |")
        if "ideal_gain" in m:
            lines += ["", "Rank speeds (particle-steps per kernel second, unweighted run): "
                      f"{[f'{s:.3g}' for s in m['rank_speeds']]}; ideal gain of weighting "
                      f"{100 * m['ideal_gain']:.1f} %."]
            for mode in MODES[1:]:
                if f"gain_{mode}" in m:
                    g = m[f"gain_{mode}"]
                    lines.append(f"- {mode}: time saved against unweighted "
                                 f"{100 * g:.1f} %, {g / m['ideal_gain']:.2f} of the ideal")
        for mode in MODES:
            if mode in m:
                reps = m[mode]["balance"]["repartitions"]
                lines += ["", f"Repartitions of the {mode} run (step: lambda): " + ("; ".join(
                    f"{r['step']}: {r['lambda']:.3f}" for r in reps) or "none")]
                loop = m[mode]["seconds"]
                costs = m[mode].get("migrations") or []
                if costs:
                    lines.append("each migration (step: particles that changed rank; the GPU "
                                 "rank's time, its share of the loop): " + "; ".join(
                                     f"{c['step']}: {100 * c['moved']:.2g} %; "
                                     f"{c['rank0_s']:.3f} s, {100 * c['rank0_s'] / loop:.2f} %"
                                     for c in costs))
        for mode in ("take", "try"):
            after = m.get(mode, {}).get("rate_after_take")
            if after:
                lines += ["", f"{mode}, after the repartition that took every particle: "
                          f"{after:.3e} particle-steps/s."]
            advice = m.get(mode, {}).get("balance", {}).get("fastest_alone") or {}
            if "trial_step_s" in advice:
                lines.append(f"{mode}: the trial alone from step {advice['step']} took "
                             f"{1e3 * advice['trial_step_s']:.3g} ms a step against the mix's "
                             f"{1e3 * advice['mix_step_s']:.3g} ms; "
                             + ("kept." if advice["kept"] else "the mix restored."))
        if alone:
            best = max(r["rate"] for k, r in m.items() if isinstance(r, dict) and "rate" in r)
            fastest = max(alone.values())
            lines += ["", f"Best mixed run / fastest run alone: {best / fastest:.2f}; ideal "
                      f"from the speeds alone (their sum): {sum(alone.values()):.3e} "
                      "particle-steps/s."]
        lines += ["", "![lambda, the GPU rank's weight and the loads](hetero_hopper.png)"]
    return "\n".join(lines) + "\n"


def from_logs(folder: Path, steps: int) -> str:
    """The modes' rates after their first thermo interval (which holds the set-up's first
    exchanges) from their logs, the gain of each against unweighted and the ideal gain."""
    rates = {m: rate_after(folder / f"{m}_log.txt", THERMO_EVERY) for m in MODES
             if (folder / f"{m}_log.txt").exists()}
    lines = [f"particle-steps/s from step {THERMO_EVERY} on (thermo intervals):"]
    lines += [f"- {m}: {r:.3e}" for m, r in rates.items()]
    bal = folder / "unweighted_balance.json"
    if "unweighted" in rates and bal.exists():
        speeds, ideal = ideal_gain(json.loads(bal.read_text()), steps)
        lines.append(f"rank speeds (unweighted run): {[f'{v:.3g}' for v in speeds]}; ideal "
                     f"gain {100 * ideal:.1f} %")
        for m, r in rates.items():
            if m != "unweighted":
                g = 1.0 - rates["unweighted"] / r
                lines.append(f"- {m}: time saved {100 * g:.1f} %, {g / ideal:.2f} of the ideal")
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out")
    ap.add_argument("--parts", default="gpu,cpu,mix")
    ap.add_argument("--cells", type=int, default=110, help="the lattice's spheres per axis")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--cpu-steps", type=int, default=300)
    ap.add_argument("--cpu-threads", type=int, default=16)
    ap.add_argument("--threads", default="2,2,2,2,2,5", help="the CPU ranks' threads")
    ap.add_argument("--modes", default="unweighted,weighted,static,take")
    ap.add_argument("--pin", action="store_true", help="parallel.pin: each rank its cores")
    ap.add_argument("--first-device", choices=("cuda", "cpu"), default="cuda",
                    help="rank 0's device (cpu: a smoke run on a machine without a GPU)")
    ap.add_argument("--report-only", action="store_true",
                    help="write the report and the plot again from DIR/hetero_hopper.json")
    ap.add_argument("--from-logs", metavar="DIR",
                    help="rates and gains from the logs in DIR (runs cut short)")
    args = ap.parse_args()
    if args.from_logs:
        print(from_logs(Path(args.from_logs), args.steps))
        return
    if not args.out:
        ap.error("--out is required (except with --from-logs)")
    out = Path(args.out)
    if args.report_only:
        res = json.loads((out / "hetero_hopper.json").read_text())
        (out / "hetero_hopper.md").write_text(report(res, args))
    else:
        parts = {"gpu": part_gpu, "cpu": part_cpu, "mix": part_mix}
        res = run_parts(out, "hetero_hopper", parts, args, report)
        (out / "hetero_hopper.json").write_text(json.dumps(res, indent=1))   # with its meta
    if "mix" in res:
        plot(res["mix"], out / "hetero_hopper.png")
    print((out / "hetero_hopper.md").read_text())


if __name__ == "__main__":
    main()
