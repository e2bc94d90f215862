"""Machine, versions and commit for benchmark reports."""

from __future__ import annotations

import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def commit() -> str:
    if os.environ.get("DEMFLOW_COMMIT"):    # a copy of the tree on another machine
        return os.environ["DEMFLOW_COMMIT"]
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True,
                             capture_output=True, check=True).stdout.strip()
        # the results a benchmark has just written under benchmarks/ do not make the
        # code it measured uncommitted
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                                ".", ":!benchmarks"],
                               cwd=ROOT, text=True, capture_output=True).stdout.strip()
        return rev + ("+uncommitted" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def header(command: str) -> str:
    import numba
    import numpy

    import demflow

    return "\n".join([
        f"- machine: {cpu_model()}, {os.cpu_count()} cores, {platform.system()} {platform.release()}",
        f"- versions: demflow {demflow.__version__}, Python {platform.python_version()}, "
        f"numpy {numpy.__version__}, numba {numba.__version__}",
        f"- commit: {commit()}",
        f"- command: `{command}`",
    ])


def command_line() -> str:
    return "python " + " ".join([os.path.relpath(sys.argv[0], ROOT)] + sys.argv[1:])


def loop_rate(log: str) -> tuple[float, float]:
    """(seconds, particle-steps/s) of the time loop, from the ``done:`` line of a run's log."""
    m = re.search(r"done: [\d,]+ steps in ([\d.]+) s \(([\d.e+]+) particle-steps/s", log)
    if m is None:
        raise RuntimeError("no 'done:' line in the run's log:\n" + log[-2000:])
    return float(m.group(1)), float(m.group(2))


def stage_seconds(log: str) -> dict:
    """{stage: seconds} of the first ``time per stage in the time loop:`` table of a run's
    log (rank 0's where several ranks ran), longest first as the log lists them."""
    table = log[log.index("time per stage in the time loop:"):].split("\n")[1:]
    stages = {}
    for line in table:
        m = re.match(r"^\s+(\w[\w ]*?)\s+([\d.]+) s", line)
        if not m:
            break
        stages[m.group(1)] = float(m.group(2))
    return stages



def fastest(fn, repeat: int, warm: bool = True):
    """(the shortest of ``repeat`` timed calls of fn (s), the last call's result); with
    ``warm`` a first untimed call compiles."""
    if warm:
        fn()
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out
