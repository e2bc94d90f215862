import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

_REPORT = []


@pytest.fixture
def report():
    """report(name, value, reference, tolerance): a row of the physics table at the end."""
    def add(name, value, reference, rel_tol):
        err = abs(value - reference) / abs(reference) if reference else abs(value)
        _REPORT.append((name, value, reference, err, rel_tol))
    return add


def pytest_terminal_summary(terminalreporter):
    if not _REPORT:
        return
    tr = terminalreporter
    tr.section("physics: measured against reference")
    tr.write_line(f"{'quantity':<52} {'value':>14} {'reference':>14} {'rel. error':>11} {'tol':>8}")
    for name, v, ref, err, tol in _REPORT:
        tr.write_line(f"{name:<52} {v:>14.7g} {ref:>14.7g} {err:>11.2e} {tol:>8.1e}")
