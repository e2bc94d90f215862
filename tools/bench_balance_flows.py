"""The balancer where the load moves: a silo discharge (or a pour) on 4 emulated ranks of
speeds (1, 1, 0.5, 0.25), weighted against unweighted repartitioning against a static
partition, beside one rank alone. Writes benchmarks/balance_flows.md, balance_flows.png and
balance_flows_runs.json (with ``--scene pour``: balance_flows_pour.*).

    python tools/bench_balance_flows.py [--pairs 2] [--time 0.4] [--ratio 8.5] [--pin]
                                        [--scene silo|pour]

``--scene pour``: the run starts empty; 8,000 spheres of the silo's beads (2.4-3.0 mm) are
poured at 20,000 spheres/s (2 m/s downwards) through a cylinder of radius 15 mm above the
left quarter of an 80 x 40 mm box, and build a heap there that spreads: the load grows, and
grows where the heap is. ``--time`` is the run's length (the pour takes its first 0.4 s).

The scene is tools/bench_beverloo.py's flat-bottomed silo (about 7,800 spheres of 2.4-3.0 mm,
an orifice of ``ratio`` mean diameters). It settles once on one rank with the shutter closed;
the settled spheres (positions, velocities, spins) then start each timed run, in which the
shutter opens at t = 0 and the silo discharges for ``time`` seconds: the particles move from
the silo down through the orifice onto the floor, and a partition made at the start is soon
wrong.

The modes, each on the same 4 ranks (the ``parallel.slow`` test aid makes rank r
(1, 1, 2, 4) times slower; where ranks outnumber the cores a slowed rank spins as
tools/bench_balance.py explains; with ``--pin``, ``parallel.pin`` gives each rank a core of
its own, where the machine has a core per rank):

* weighted: repartition by the measured loads, every 1,000 steps or when the imbalance
  lambda = (L_max - L_avg) / L_max exceeds 0.1 (checked every 100 steps);
* unweighted: the same triggers, equal-count partitions;
* static: one weighted repartition from the first measured loads, none after.

The ideal gain of weighting, from the speeds: equal shares make a step last N/P / s_min, shares
by speed N / sum(s); the rank speeds measured in the weighted run's first repartition (the
particles each held over their kernel time) are shown beside the nominal ones. The time of
one rank alone (1 thread, not slowed) is the fastest rank's: a mixed run should beat it.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

import h5py
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_balance  # noqa: E402
import bench_beverloo  # noqa: E402
from bench_gpu import repartition_of  # noqa: E402
from benchinfo import ROOT, command_line, header, loop_rate  # noqa: E402

WORK = ROOT / "out" / "balance_flows"
SPEEDS = bench_balance.SPEEDS
MODES = ("weighted", "affine", "unweighted", "static")
# with --triggers: weighted, one trigger each (bench_gpu.repartition_of), after the first
# repartition every mode makes from the first checks
TRIGGERS = ("period", "imbalance", "skin")


def settle(ratio: float) -> Path:
    """The silo settled with the shutter closed (one rank), as a particle file."""
    sys.path.insert(0, str(ROOT / "tests" / "geometry"))
    from meshes import write_stl

    WORK.mkdir(parents=True, exist_ok=True)
    write_stl(WORK / "plate.stl", bench_beverloo.plate(0.5 * ratio * bench_beverloo.D_MEAN))
    d = bench_beverloo.scene(ratio, "plate.stl")
    d["name"] = "silo-settle"
    d["time"] = {"dt": bench_beverloo.DT, "end_time": bench_beverloo.T_OPEN}
    d["output"] = {"checkpoints": {"every": 0, "keep": 1}}
    path = WORK / "settle.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    bed = WORK / "settled.h5"
    if bed.exists():
        return bed
    env = dict(os.environ, NUMBA_NUM_THREADS=str(os.cpu_count() or 1))
    res = subprocess.run([sys.executable, "-m", "demflow", "run", str(path), "--quiet",
                          "--overwrite", "--out", str(WORK / "settle")], env=env,
                         capture_output=True, text=True, cwd=ROOT)
    if res.returncode != 0:
        raise SystemExit(res.stderr[-3000:])
    ckpt = sorted((WORK / "settle" / "ckpt").glob("*.h5"))[-1]
    with h5py.File(ckpt) as f, h5py.File(bed, "w") as g:
        for k in ("x", "v", "omega", "radius"):
            g[k] = f[f"particles/{k}"][:]
    return bed


def discharge(ratio, bed, seconds, mode=None, slow=None, wait="sleep", pin=False) -> dict:
    d = bench_beverloo.scene(ratio, str(WORK / "plate.stl"))
    d["name"] = "silo-discharge"
    d["walls"]["planes"][0]["motion"].update(start=0.0, stop=0.09)
    d["time"] = {"dt": bench_beverloo.DT, "end_time": seconds}
    # the settled bed rests on overlaps of a few percent of a radius
    d["checks"] = {"max_initial_overlap": 0.2}
    d["particles"] = [{"file": {"path": str(bed), "material": "beads"}}]
    d["output"] = {}
    if mode is not None:
        d["parallel"] = _parallel(mode, slow, wait, pin)
    return d


def pour(seconds, mode=None, slow=None, wait="sleep", pin=False) -> dict:
    """The pour: 8,000 spheres through a cylinder over the left quarter of a box, for
    ``seconds``."""
    d = {
        "name": "pour-heap",
        "domain": {"lo": [0.0, 0.0, 0.0], "hi": [0.08, 0.04, 0.08]},
        "materials": {"beads": {"density": bench_beverloo.RHO, "youngs_modulus": 5.0e6,
                                "poisson_ratio": 0.25}},
        "contact": {"law": "hertz_mindlin", "restitution": 0.5, "friction": 0.5,
                    "rolling_friction": 0.02},
        "walls": {"box": True}, "gravity": [0.0, 0.0, -9.81],
        "time": {"dt": bench_beverloo.DT, "end_time": seconds},
        "neighbour": {"skin": 0.0006},
        "particles": [{"insert": {
            "region": {"cylinder": {"point": [0.02, 0.02, 0.05], "axis": [0.0, 0.0, 1.0],
                                    "radius": 0.015, "length": [0.0, 0.03]}},
            "rate": 20000.0, "count": 8000, "interval": 0.002, "velocity": [0.0, 0.0, -2.0],
            "radius": {"kind": "uniform", "min": 0.0012, "max": 0.0015},
            "material": "beads", "seed": 1}}],
        "output": {},
    }
    if mode is not None:
        d["parallel"] = _parallel(mode, slow, wait, pin)
    return d


def _parallel(mode, slow, wait, pin) -> dict:
    """The parallel keys of a mode (MODES and TRIGGERS: bench_gpu.repartition_of)."""
    return {"repartition": repartition_of(mode), "slow": slow or {}, "slow_wait": wait,
            "load_clock": "cpu", "pin": pin}


def alone(d) -> float:
    """Loop seconds of one rank, one thread, not slowed."""
    path = WORK / "alone.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    res = subprocess.run([sys.executable, "-m", "demflow", "run", str(path), "--quiet",
                          "--overwrite", "--threads", "1", "--out", str(WORK / "alone")],
                         env=env, capture_output=True, text=True, cwd=ROOT)
    if res.returncode != 0:
        raise SystemExit(res.stderr[-3000:])
    return loop_rate(res.stderr)[0]


def measured_speeds(balance: dict, n: int) -> list:
    """Rank speeds relative to the fastest, from the first repartition's loads: until then
    every rank held N/P particles (an equal-count start)."""
    if not balance["repartitions"]:
        return []
    loads = balance["repartitions"][0]["loads"]
    s = [(n / len(loads)) / x if x > 0 else 0.0 for x in loads]
    return [v / max(s) for v in s]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=2)
    ap.add_argument("--time", type=float, default=0.4, help="discharge time (s)")
    ap.add_argument("--ratio", type=float, default=8.5, help="orifice / mean diameter")
    ap.add_argument("--out", default=str(ROOT / "benchmarks"))
    ap.add_argument("--pin", action="store_true",
                    help="parallel.pin: each rank a core of its own")
    ap.add_argument("--scene", choices=("silo", "pour"), default="silo")
    ap.add_argument("--triggers", action="store_true",
                    help="also the weighted runs with one repartition trigger each: "
                         + ", ".join(TRIGGERS))
    ap.add_argument("--from-json", metavar="RUNS",
                    help="write the report and plot of an earlier run's balance_flows_runs.json "
                         "(measured on another machine, say) instead of running")
    args = ap.parse_args()
    dest = Path(args.out)
    dest.mkdir(parents=True, exist_ok=True)
    stem = "balance_flows" + ("_pour" if args.scene == "pour" else "")
    if args.from_json:
        runs = json.loads(Path(args.from_json).read_text())
    else:
        runs = measure(args, dest / f"{stem}_runs.json")
        (dest / f"{stem}_runs.json").write_text(json.dumps(runs, indent=1))
    report(runs, dest, stem)


def measure(args, keep: Path) -> dict:
    """Every mode's runs, ``--pairs`` times in turn, and one rank alone after each round;
    after each run, the runs so far into ``keep`` (marked partial), so that a call cut short
    by its time limit keeps them (``--from-json`` reports what they hold)."""
    if args.scene == "pour":
        def make(mode=None, slow=None, wait="sleep", pin=False):
            return pour(args.time, mode, slow, wait, pin)
        n = 8000
    else:
        bed = settle(args.ratio)
        with h5py.File(bed) as f:
            n = int(f["radius"].shape[0])

        def make(mode=None, slow=None, wait="sleep", pin=False):
            return discharge(args.ratio, bed, args.time, mode, slow, wait, pin)
    slow = {i: 1.0 / s for i, s in enumerate(SPEEDS) if s < 1.0}
    wait = bench_balance.slow_wait_for(len(SPEEDS), "auto")
    modes = MODES + (TRIGGERS if args.triggers else ())
    times = {m: [] for m in modes}
    logs = {}
    t_alone = []
    head = header(command_line())

    def runs(partial: bool) -> dict:
        return {"header": head, "cores": os.cpu_count(), "scene": args.scene,
                "ratio": args.ratio, "time_s": args.time, "times": times, "alone": t_alone,
                "logs": logs, "particles": n, "steps": int(round(args.time / bench_beverloo.DT)),
                "slow_wait": wait, "pin": args.pin, "partial": partial,
                # (the pour's count grows: the first repartition's loads are no N/P each)
                "measured_speeds": measured_speeds(logs["weighted"], n)
                if "weighted" in logs and args.scene == "silo" else []}

    for _ in range(args.pairs):
        for m in modes:
            d = make(m, slow, wait, args.pin)
            t, _, logs[m] = bench_balance.run(len(SPEEDS), d, f"flows_{args.scene}_{m}")
            times[m].append(t)
            print(f"{m}: {t:.2f} s", flush=True)
            keep.write_text(json.dumps(runs(True), indent=1))
        t_alone.append(alone(make()))
        print(f"one rank alone: {t_alone[-1]:.2f} s", flush=True)
        keep.write_text(json.dumps(runs(True), indent=1))
    return runs(False)


def report(runs: dict, dest: Path, stem: str = "balance_flows") -> None:
    """<stem>.md (and the plot, where matplotlib is installed) from the runs; of runs cut
    short before every mode and one rank alone had run, the times they hold."""
    times, logs, n = runs["times"], runs["logs"], runs["particles"]
    is_pour = runs.get("scene") == "pour"
    what = "a pour" if is_pour else "silo discharge"
    if any(not times.get(m) for m in MODES) or not runs.get("alone"):
        lines = [f"# The balancer where the load moves: {what} on unequal ranks "
                 "(cut short)", "", runs["header"], "",
                 "The runs ended before every mode and one rank alone had run; the times "
                 "(s) of those that finished:", ""]
        lines += [f"- {m}: " + ", ".join(f"{t:.2f}" for t in v) for m, v in times.items() if v]
        if runs.get("alone"):
            lines.append("- one rank alone: " + ", ".join(f"{t:.2f}" for t in runs["alone"]))
        (dest / f"{stem}.md").write_text("\n".join(lines + [""]))
        print("\n".join(lines))
        return
    wait = runs["slow_wait"]
    # the runs' own machine (files written before these keys: this script's defaults)
    runs.setdefault("ratio", 8.5)
    runs.setdefault("time_s", runs["steps"] * bench_beverloo.DT)
    runs.setdefault("cores", os.cpu_count())
    runs.setdefault("header", "- machine: not recorded")
    med = {m: statistics.median(v) for m, v in times.items()}
    ideal = bench_balance.ideal_gain(SPEEDS)
    achieved = 1.0 - med["weighted"] / med["unweighted"]
    affine = 1.0 - med["affine"] / med["unweighted"]
    runs.update(ideal_gain=ideal, achieved_gain=achieved, affine_gain=affine)
    try:
        label = (f"a pour of {n:,} spheres" if is_pour
                 else f"silo discharge (D = {runs['ratio']:g} d, {n:,} spheres)")
        bench_balance.plot({m: logs[m] for m in ("weighted", "affine", "unweighted")},
                           dest / f"{stem}.png",
                           title=f"{label}, 4 emulated ranks of speeds (1, 1, 0.5, 0.25)")
        figure = [f"![lambda, weights and loads]({stem}.png)"]
    except ImportError:      # a machine without matplotlib: plot with --from-json elsewhere
        print("matplotlib is not installed: no balance_flows.png", file=sys.stderr)
        figure = []
    paragraphs = __doc__.split("\n\n")
    lines = [f"# The balancer where the load moves: {what} on unequal ranks", "",
             runs["header"], "",
             " ".join(" ".join([paragraphs[2 if is_pour else 3]] + paragraphs[4:7]).split()),
             "",
             f"{n:,} spheres" + (" poured" if is_pour else "")
             + f", {runs['steps']:,} steps ({runs['time_s']:g} s"
             + ("" if is_pour else " of discharge") + "), 4 "
             f"ranks of 1 thread on {runs['cores']} cores"
             + (", each pinned to a core of its own" if runs.get("pin") else "")
             + f", slowed ranks {wait}.", "",
             "| mode | loop time (median) | runs |", "|---|---|---|"]
    for m in MODES:
        lines.append(f"| {m} | {med[m]:.2f} s | "
                     + ", ".join(f"{t:.2f}" for t in times[m]) + " |")
    for m in TRIGGERS:
        if times.get(m):
            n_rep = len(logs[m]["repartitions"]) if m in logs else 0
            lines.append(f"| weighted, {m} trigger only ({n_rep} repartitions) | "
                         f"{statistics.median(times[m]):.2f} s | "
                         + ", ".join(f"{t:.2f}" for t in times[m]) + " |")
    lines.append(f"| one rank alone (speed 1, own core) | {statistics.median(runs['alone']):.2f}"
                 " s | " + ", ".join(f"{t:.2f}" for t in runs["alone"]) + " |")
    lines += ["", f"Time saved by weighting: {100 * achieved:.1f} %; ideal from the speeds "
              f"{100 * ideal:.1f} %; achieved / ideal = {achieved / ideal:.2f} (target 0.9); "
              f"with the affine cost model {100 * affine:.1f} %, achieved / ideal = "
              f"{affine / ideal:.2f}. "
              f"Static partition against weighted: {med['static'] / med['weighted']:.2f}x the "
              "time.", "",
              ("Rank speeds measured at the first repartition (relative to the fastest): "
               + ", ".join(f"{s:.2f}" for s in runs["measured_speeds"])
               + f" (nominal {SPEEDS})." if runs["measured_speeds"] else
               f"Rank speeds: nominal {SPEEDS} (not measured: the particle count grows)."),
              "",
              "Repartitions of the weighted run (step: lambda):"
              + "".join(f" {r['step']}: {r['lambda']:.3f};" for r in
                        logs["weighted"]["repartitions"]), "",
              "Repartitions of the affine run (step: lambda, slowest rank's weight):"
              + "".join(f" {r['step']}: {r['lambda']:.3f}, {r['weights'][-1]:.3f};" for r in
                        logs["affine"]["repartitions"]), "",
              bench_balance._wait_note(len(SPEEDS), wait, runs["cores"]), ""] + figure + [""]
    (dest / f"{stem}.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
