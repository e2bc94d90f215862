"""Parallel speed on this machine: 2 ranks against 1, and weighted against unweighted
repartitioning with emulated unequal ranks. Writes benchmarks/balance.md and PNG plots.

* speedup: the dense 256k bed (tools/prepare_dense.py), 1 rank x 1 thread against 2 ranks x
  1 thread, alternating, particle-steps/s of the time loop.
* unequal ranks: 4 ranks slowed by (1, 1, 2, 4) (speeds 1, 1, 0.5, 0.25) with the
  ``parallel.slow`` test aid, then 2 ranks of speeds (1, 0.5) (one core per rank on a
  2-core machine); wall time weighted against unweighted, alternating, beside the
  ideal gain from the speeds: unweighted, equal shares make the step last as long as the
  slowest rank's share, N/P / s_min; weighted, N / sum(s). The load clock is the kernels' CPU
  time. Where the ranks outnumber the cores, a slowed rank spins instead of sleeping
  (``parallel.slow_wait``, ``--slow-wait auto``): asleep, it would lend its core to the
  others and make them faster than their speeds.

    python tools/bench_balance.py [--pairs 2] [--steps 100] [--sections unequal4 ...]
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
from benchinfo import ROOT, command_line, header, loop_rate  # noqa: E402

BIN = Path(sys.executable).parent
WORK = ROOT / "out" / "balance"
SPEEDS = (1.0, 1.0, 0.5, 0.25)
SPEEDS_2 = (1.0, 0.5)


def scene(steps, weighted=True, slow=None, period=0, slow_wait="sleep"):
    bed = ROOT / "out" / "beds" / "dense256k.h5"
    if not bed.exists():
        sys.exit(f"{bed} is missing: run python tools/prepare_dense.py dense256k first")
    return {
        "name": "balance",
        "domain": {"lo": [0, 0, 0], "hi": [1, 1, 1]},
        "materials": {"p": {"density": 2500.0, "youngs_modulus": 5.0e6, "poisson_ratio": 0.25}},
        "contact": {"restitution": 0.3, "friction": 0.3},
        "walls": {"box": True, "material": "p"},
        "time": {"dt": 1.0e-5, "steps": steps},
        "checks": {"max_initial_overlap": 0.2},
        "particles": [{"file": {"path": str(bed), "material": "p"}}],
        "parallel": {"repartition": {"weighted": weighted, "period": period, "check_every": 20,
                                     "imbalance_threshold": 0.1, "hysteresis": 0.05},
                     "slow": slow or {}, "slow_wait": slow_wait, "load_clock": "cpu"},
    }


def run(ranks, d, tag):
    WORK.mkdir(parents=True, exist_ok=True)
    path = WORK / f"{tag}.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    mpiexec = shutil.which("mpiexec", path=str(BIN)) or shutil.which("mpiexec")
    cmd = [mpiexec, "-n", str(ranks), sys.executable, "-m", "demflow", "run", str(path),
           "--quiet", "--overwrite", "--out", str(WORK / tag), "--threads", "1"]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-3000:])
    seconds, rate = loop_rate(out.stderr)
    balance = WORK / tag / "balance.json"
    return seconds, rate, json.loads(balance.read_text()) if balance.exists() else None


def slow_wait_for(ranks, choice):
    """sleep or spin: ``auto`` spins where the ranks outnumber the cores."""
    if choice != "auto":
        return choice
    return "spin" if ranks > (os.cpu_count() or 1) else "sleep"


def unequal(speeds, steps, pairs, suffix, wait):
    """Weighted against unweighted runs (alternating) of ranks with the given speeds."""
    slow = {i: 1.0 / s for i, s in enumerate(speeds) if s < 1.0}
    tw, tu, logs, when = [], [], {}, []
    for _ in range(pairs):
        t, _, logs["weighted"] = run(len(speeds), scene(steps, True, slow, slow_wait=wait),
                                     "weighted" + suffix)
        tw.append(t)
        when.append([r["step"] for r in logs["weighted"]["repartitions"]])
        t, _, logs["unweighted"] = run(len(speeds), scene(steps, False, slow, slow_wait=wait),
                                       "unweighted" + suffix)
        tu.append(t)
        print(f"speeds {speeds}: weighted {tw[-1]:.2f} s, unweighted {tu[-1]:.2f} s", flush=True)
    return tw, tu, logs, when


def ideal_gain(speeds):
    """Equal shares make a step last N/P / s_min; shares by speed, N / sum(s)."""
    return 1.0 - (1.0 / sum(speeds)) / (1.0 / len(speeds) / min(speeds))


def plot(data, path, title="4 emulated ranks of speeds (1, 1, 0.5, 0.25), dense 256k bed"):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    for label, d in data.items():
        ax[0].plot([c["step"] for c in d["checks"]], [c["lambda"] for c in d["checks"]],
                   marker="o", label=label)
    ax[0].set(xlabel="step", ylabel="imbalance lambda (1)", title="lambda = (Lmax - Lavg)/Lmax")
    ax[0].legend()
    w = data["weighted"]
    # the weights hold from each repartition to the next, the last ones to the last check
    steps = [0] + [r["step"] for r in w["repartitions"]] + [w["checks"][-1]["step"]]
    weights = [[0.25] * 4] + [r["weights"] for r in w["repartitions"]]
    weights.append(weights[-1])
    for r in range(4):
        ax[1].step(steps, [x[r] for x in weights], where="post", label=f"rank {r} "
                   f"(speed {SPEEDS[r]:g})")
        ax[2].plot([x["step"] for x in w["repartitions"]],
                   [x["loads"][r] for x in w["repartitions"]], marker="o", label=f"rank {r}")
    ax[1].set(xlabel="step", ylabel="weight (1)", title="weights (weighted run)")
    ax[1].legend(fontsize=7)
    ax[2].set(xlabel="step", ylabel="kernel time since last repartition (s)",
              title="per-rank load at each repartition")
    for a in ax:                 # every panel spans the whole run
        a.set_xlim(0, steps[-1])
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


SECTIONS = ("speedup", "unequal4", "unequal2")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=2)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--sections", nargs="+", choices=SECTIONS, default=list(SECTIONS),
                    help="speedup: 2 ranks against 1; unequal4, unequal2: the emulated "
                         "unequal ranks")
    ap.add_argument("--slow-wait", choices=("auto", "sleep", "spin"), default="auto",
                    help="how the slowed ranks wait (auto: spin where ranks outnumber cores)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks"))
    args = ap.parse_args()
    dest = Path(args.out)
    dest.mkdir(parents=True, exist_ok=True)
    steps = 3 * args.steps
    runs = {}
    lines = ["# Parallel speed and resource-aware balancing on this machine", "",
             header(command_line()), ""]
    if "speedup" in args.sections:
        one, two = [], []
        for _ in range(args.pairs):
            one.append(run(1, scene(args.steps), "one")[1])
            two.append(run(2, scene(args.steps), "two")[1])
            print(f"1 rank {one[-1]:.4g}, 2 ranks {two[-1]:.4g} particle-steps/s", flush=True)
        runs.update(one=one, two=two)
        speedups = [b / a for a, b in zip(one, two)]
        lines += ["## 2 ranks against 1 (dense 256k bed, 1 thread per rank)", "",
                  f"particle-steps/s: 1 rank median {statistics.median(one):.4g}, 2 ranks "
                  f"median {statistics.median(two):.4g}; speedup median "
                  f"{statistics.median(speedups):.2f} (min {min(speedups):.2f}, max "
                  f"{max(speedups):.2f}; target 1.8)", "",
                  # on a shared machine each mode's best run is the least disturbed one
                  # (as timeit reports the minimum): their ratio, beside the pairs' median
                  f"best rates: 1 rank {max(one):.4g}, 2 ranks {max(two):.4g}, ratio "
                  f"{max(two) / max(one):.2f}; per pair: "
                  + ", ".join(f"{x:.2f}" for x in speedups), ""]
    logs = None
    if "unequal4" in args.sections:
        wait = slow_wait_for(len(SPEEDS), args.slow_wait)
        tw, tu, logs, when = unequal(SPEEDS, steps, args.pairs, "", wait)
        runs.update(weighted_s=tw, unweighted_s=tu, logs=logs, slow_wait=wait,
                    repartition_steps=when)
        lines += [f"## Emulated unequal ranks: speeds (1, 1, 0.5, 0.25), 4 ranks on "
                  f"{os.cpu_count()} cores", "",
                  f"{steps} steps of the dense 256k bed; imbalance checked at every step from "
                  "5 steps after the start until the first repartition, then every 20.", ""]
        lines += _comparison(tw, tu, SPEEDS)
        lines += ["steps of the repartitions in each weighted run: "
                  + "; ".join(", ".join(map(str, s)) for s in when), ""]
        lines += [_wait_note(len(SPEEDS), wait), ""]
    if "unequal2" in args.sections:
        # the same with one core per rank on any machine of two cores or more
        wait2 = slow_wait_for(len(SPEEDS_2), args.slow_wait)
        tw2, tu2, _, _ = unequal(SPEEDS_2, steps, args.pairs, "_2", wait2)
        runs.update(two_ranks_weighted_s=tw2, two_ranks_unweighted_s=tu2,
                    two_ranks_slow_wait=wait2)
        lines += ["## Emulated unequal ranks: speeds (1, 0.5), 2 ranks", "",
                  f"{steps} steps of the same bed; one core per rank wherever there are two.",
                  ""]
        lines += _comparison(tw2, tu2, SPEEDS_2)
        lines += [_wait_note(len(SPEEDS_2), wait2), ""]
    (dest / "balance_runs.json").write_text(json.dumps(runs, indent=1))
    if logs is not None:
        png = dest / "balance.png"
        try:
            plot(logs, png)
            lines += ["![lambda, weights and loads](balance.png)", ""]
        except ImportError:  # a machine without matplotlib: plot balance_runs.json elsewhere
            print("matplotlib is not installed: no balance.png", file=sys.stderr)
        lines += ["weighted run, repartitions (step, lambda, weights):", ""]
        for r in logs["weighted"]["repartitions"]:
            lines.append(f"- {r['step']}: lambda {r['lambda']:.3f}, weights "
                         f"{[round(w, 3) for w in r['weights']]}")
    text = "\n".join(lines) + "\n"
    (dest / "balance.md").write_text(text)
    print(text)


def _wait_note(ranks, wait, cores=None):
    cores = cores or os.cpu_count() or 1
    where = (f"{ranks} single-threaded ranks share {cores} cores here" if ranks > cores else
             "one core per rank")
    how = ("slowed ranks spin (`slow_wait: spin`): they hold their core as a slower rank "
           "would, and every rank gets the same share of the cores (the ranks that wait for "
           "others poll)" if wait == "spin" else
           "slowed ranks sleep (`slow_wait: sleep`)")
    return f"{where.capitalize()}; {how}."


def _comparison(tw, tu, speeds):
    """Table and gain of weighted against unweighted wall times, beside the ideal gain."""
    ideal, gain = ideal_gain(speeds), 1.0 - statistics.median(tw) / statistics.median(tu)
    return ["| mode | wall time (median) | runs |", "|---|---|---|",
            f"| unweighted | {statistics.median(tu):.2f} s | {', '.join(f'{t:.2f}' for t in tu)} |",
            f"| weighted | {statistics.median(tw):.2f} s | {', '.join(f'{t:.2f}' for t in tw)} |",
            "", f"time saved by weighting: {100 * gain:.1f} %; ideal from the speeds "
            f"{100 * ideal:.1f} % (equal shares: N/P / s_min; weighted: N / sum s); achieved / "
            f"ideal = {gain / ideal:.2f} (target 0.9)", "",
            "achieved / ideal of each pair (a weighted run and the unweighted run after it): "
            + ", ".join(f"{(1.0 - w / u) / ideal:.2f}" for w, u in zip(tw, tu)), ""]


if __name__ == "__main__":
    main()
