"""Fuzzing (seeded, bounded): mutated scenes and damaged checkpoints end with status 0, 2 or 3
and a message, never a traceback or a crash, and nothing is written on status 2.

The cases (tests/fuzzing.py) change a value's type, sign or presence anywhere in a valid
scene, truncate it or change a byte; and flip bits in, truncate, or change an attribute or a
dataset (NaN, a row fewer, negated, one column, emptied) of a valid checkpoint. They run in a
subprocess, so that a crash in a native library fails the test naming its case."""

import json
import subprocess
import sys
from pathlib import Path

SEED = 20261217
N_SCENES = 60
N_CHECKPOINTS = 60


def test_mutated_scenes_and_checkpoints_fail_cleanly(tmp_path):
    script = Path(__file__).with_name("fuzzing.py")
    proc = subprocess.run([sys.executable, str(script), str(SEED), str(N_SCENES),
                           str(N_CHECKPOINTS), str(tmp_path / "work")],
                          capture_output=True, text=True, timeout=900)
    lines = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    done = [r for r in lines if "status" in r]
    if proc.returncode != 0:
        last = lines[-1] if lines else None
        raise AssertionError(f"the fuzzing process ended with {proc.returncode} during {last}:"
                             f"\n{proc.stderr[-3000:]}")
    assert len(done) == N_SCENES + N_CHECKPOINTS
    bad = [r for r in done if r["traceback"] or r["status"] not in (0, 2, 3)
           or (r["status"] != 0 and not r["message"])
           or (r["status"] == 2 and r["wrote"])]
    assert not bad, "\n".join(f"{r['kind']} {r['case']} ({r['label']}): status {r['status']}, "
                              f"wrote {r['wrote']}\n{r['traceback'] or r['message']}"
                              for r in bad[:5])
    statuses = {r["status"] for r in done}
    assert 2 in statuses and 0 in statuses, "the mutations must reach both outcomes"
