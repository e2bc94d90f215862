"""The reliability report: every class of failure tried, how many cases, and the outcomes.

    python tools/reliability.py [--fuzz N] [--snapshots N] [--out benchmarks/reliability.md]

1. runs the failure tests (tests/test_reliability.py, tests/test_checkpoint_files.py,
   tests/mpi/test_failures.py) under pytest and counts the cases of each class;
2. runs the seeded fuzzer (tests/fuzzing.py) with N mutated scenes and N damaged
   checkpoints, and tallies the statuses (a traceback, a crash, a status other than 0, 2
   or 3, or a file written on status 2 is a failure);
3. measures a long run's cost and memory per snapshot: the demo scene with a snapshot at
   every step, the time of the snapshot stage and the resident memory every 500 snapshots;
and writes the Markdown report with the machine, the versions and the commit.
"""

from __future__ import annotations

import argparse
import collections
import json
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))

# test-name fragments -> the class of the audit (issue text numbering)
CLASSES = [
    ("1 a run owns its folder", ("used_folder", "overwrite_replaces", "pruning_never",
                                 "in_use_by")),
    ("2 one rank's config error under MPI", ("config_error_on_one_rank",)),
    ("3 YAML bombs and nesting", ("alias_bombs", "bomb_in_a_checkpoint")),
    ("4 unstable time steps", ("unstable_step", "warns_when_dt")),
    ("5 resume trusts nothing", ("damaged_checkpoint", "bad_checkpoint_is_rejected",
                                 "untouched_checkpoint", "missing_checkpoint")),
    ("6 oversized scenes", ("cannot_fit_in_memory",)),
    ("7 I/O failures", ("is_a_file_or", "cannot_be_created", "full_disk", "temporary_files")),
    ("8 MPI physics errors reach the terminal", ("physics_error_always",)),
    ("9 accepted nonsense", ("nonsense", "not_utf8", "bad_particle_files")),
    ("10 paths", ("planted_symlink", "kernel_cache_is_private", "only_into_the_checkpoints")),
    ("11 resume at a snapshot step", ("after_a_resume_equal",)),
    ("12 long runs", ("one_grid_to_the_xdmf",)),
]


def run_tests(tmp: Path) -> dict:
    xml = tmp / "junit.xml"
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
           f"--junitxml={xml}", "tests/test_reliability.py", "tests/test_checkpoint_files.py",
           "tests/mpi/test_failures.py"]
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    rows = collections.defaultdict(lambda: {"cases": 0, "passed": 0, "failed": [],
                                            "skipped": 0})
    for case in ET.parse(xml).getroot().iter("testcase"):
        name = case.get("name")
        cls = next((c for c, keys in CLASSES if any(k in name for k in keys)), "other")
        row = rows[cls]
        row["cases"] += 1
        if case.find("failure") is not None or case.find("error") is not None:
            row["failed"].append(name)
        elif case.find("skipped") is not None:
            row["skipped"] += 1
        else:
            row["passed"] += 1
    return {"rows": dict(rows), "seconds": seconds, "command": " ".join(cmd[1:])}


def run_fuzz(tmp: Path, n: int, seed: int) -> dict:
    cmd = [sys.executable, str(ROOT / "tests" / "fuzzing.py"), str(seed), str(n), str(n),
           str(tmp / "fuzz")]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    lines = [json.loads(x) for x in proc.stdout.splitlines() if x.startswith("{")]
    done = [r for r in lines if "status" in r]
    tally = collections.Counter((r["kind"], r["status"]) for r in done)
    bad = [r for r in done if r["traceback"] or r["status"] not in (0, 2, 3)
           or (r["status"] == 2 and r["wrote"]) or (r["status"] != 0 and not r["message"])]
    return {"tally": tally, "bad": bad, "returncode": proc.returncode, "n": n, "seed": seed,
            "seconds": time.perf_counter() - t0, "cases": len(done),
            "last": lines[-1] if lines else None}


def long_run(n_snapshots: int, every: int = 1) -> list:
    """(steps, seconds of the snapshot stage over the last 500 steps, RSS KiB) of the demo
    scene with a snapshot every ``every`` steps (a huge ``every``: none, the control)."""
    from demflow.build import build
    from demflow.config import parse_scene

    text = (ROOT / "configs" / "demo.yaml").read_text()
    text = text.replace("snapshots: {every: 500}", f"snapshots: {{every: {every}}}")
    text = text.replace("  checkpoints: {every: 2000, keep: 2}\n", "")
    text = text.replace("  rerun: {every: 500}\n", "")
    scene = parse_scene(text, "demo")
    sim = build(scene, text, str(ROOT / "configs" / "demo.yaml"), out_dir=tempfile.mkdtemp())
    sim.start(n_snapshots)
    rows, last = [], 0.0
    for k in range(n_snapshots):
        sim.pipeline.step(sim.state, sim.ctx)
        if k % 500 == 499:
            rss = int(open("/proc/self/statm").read().split()[1]) * 4096 // 1024
            spent = sim.ctx.timers.seconds.get("snapshots", 0.0)
            rows.append((k + 1, spent - last, rss))
            last = spent
    sim.close()
    return rows


def long_run_pair(n: int) -> list:
    """The long run with snapshots and its control without, each in a fresh process."""
    out = []
    for every in (1, 10**9):
        code = (f"import sys, json; sys.path.insert(0, {str(ROOT / 'tools')!r}); "
                f"from reliability import long_run; print(json.dumps(long_run({n}, {every})))")
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             check=True, cwd=ROOT)
        out.append(json.loads(res.stdout.strip().splitlines()[-1]))
    return list(zip(*out))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fuzz", type=int, default=300, help="mutated scenes and checkpoints each")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--snapshots", type=int, default=3000)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "reliability.md"))
    args = ap.parse_args()
    from benchinfo import command_line, header

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        tests = run_tests(tmp)
        print(f"failure tests: {tests['seconds']:.0f} s", flush=True)
        fuzz = run_fuzz(tmp, args.fuzz, args.seed)
        print(f"fuzz: {fuzz['cases']} cases in {fuzz['seconds']:.0f} s", flush=True)
    snaps = long_run_pair(args.snapshots)
    lines = ["# Reliability: every class of failure a clear error", "",
             header(command_line()), "",
             "## The classes (tests that each failed before their fix)", "",
             f"`{tests['command']}` ({tests['seconds']:.0f} s)", "",
             "| class | cases | passed | skipped | failed |", "|---|---|---|---|---|"]
    for cls, _ in CLASSES + [("other", ())]:
        row = tests["rows"].get(cls)
        if row:
            lines.append(f"| {cls} | {row['cases']} | {row['passed']} | {row['skipped']} | "
                         f"{', '.join(row['failed']) or 0} |")
    lines += ["", f"## Fuzzing: {fuzz['cases']} cases (seed {fuzz['seed']}, "
              f"{fuzz['seconds']:.0f} s)", "",
              "Mutated scenes (a value's type, sign or presence at a random key, truncation, a "
              "changed byte) and damaged checkpoints (flipped bits, truncation, an attribute or "
              "a dataset changed: NaN, a row fewer, negated, one column, emptied).", "",
              "| input | status 0 | status 2 | status 3 | other |", "|---|---|---|---|---|"]
    for kind in ("scene", "checkpoint"):
        t = fuzz["tally"]
        other = sum(v for (k, s), v in t.items() if k == kind and s not in (0, 2, 3))
        lines.append(f"| {kind} | {t[(kind, 0)]} | {t[(kind, 2)]} | {t[(kind, 3)]} | {other} |")
    lines += ["", f"Tracebacks, crashes or files written on status 2: {len(fuzz['bad'])}"
              + ("" if fuzz["returncode"] == 0 else
                 f"; the fuzzing process ended with {fuzz['returncode']} at {fuzz['last']}"),
              ""]
    for r in fuzz["bad"][:10]:
        lines.append(f"- {r['kind']} {r['case']} ({r['label']}): status {r['status']}")
    lines += ["## A long run: cost and memory per snapshot", "",
              f"The demo scene (3,072 particles) for {args.snapshots:,} steps, with a snapshot at "
              "every step and, as the control, with none (the bed settles: its neighbour list "
              "grows by itself), each in a fresh process. The snapshot stage's time per 500 "
              "snapshots stays flat (the XDMF grows by one grid a snapshot); the memory per "
              "snapshot is the difference of the two runs' growth.", "",
              "| steps | snapshot stage, last 500 (s) | RSS with snapshots (MiB) | RSS without "
              "(MiB) | growth per snapshot over the last 500, less the control's (KiB) |",
              "|---|---|---|---|---|"]
    prev = None
    for (n, sec, rss), (_, _, control) in snaps:
        # over the last 500 steps: the growth with snapshots less the control's
        growth = "" if prev is None else f"{((rss - prev[0]) - (control - prev[1])) / 500:.2f}"
        prev = (rss, control)
        lines.append(f"| {n:,} | {sec:.3f} | {rss / 1024:.1f} | {control / 1024:.1f} | "
                     f"{growth} |")
    Path(args.out).write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
