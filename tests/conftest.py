import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

_REPORT = []


@pytest.fixture
def report():
    """report(name, value, reference, tolerance): a row of the physics table at the end."""
    def add(name, value, reference, rel_tol, relation="="):
        """``relation`` ">": the value must exceed the reference (a one-sided check)."""
        err = abs(value - reference) / abs(reference) if reference else abs(value)
        ok = value > reference if relation == ">" else err <= rel_tol
        _REPORT.append((name, value, reference, err, rel_tol, relation, ok))
    return add


def pytest_terminal_summary(terminalreporter):
    if not _REPORT:
        return
    tr = terminalreporter
    tr.section("physics: measured against reference")
    tr.write_line("error: relative to the reference, or absolute where the reference is 0")
    tr.write_line(f"{'quantity':<52} {'value':>14} {'reference':>14} {'error':>11} {'tol':>8}"
                  f"  result")
    for name, v, ref, err, tol, relation, ok in _REPORT:
        bound = f"{tol:>8.1e}" if relation == "=" else f"{'> ref':>8}"
        tr.write_line(f"{name:<52} {v:>14.7g} {ref:>14.7g} {err:>11.2e} {bound}  "
                      f"{'pass' if ok else 'FAIL'}")


@pytest.fixture
def small_disk(tmp_path):
    """A real file system of 1 MiB (tmpfs) for runs that fill their disk."""
    disk = tmp_path / "disk"
    disk.mkdir()
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(disk)],
                         capture_output=True, text=True)
    if res.returncode != 0:
        pytest.skip(f"a small tmpfs cannot be mounted here (needs root): {res.stderr.strip()}")
    try:
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)
