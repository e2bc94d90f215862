"""describe's memory estimate against the peak resident memory of the run it describes,
measured (the children's ru_maxrss of a process that runs only that), at two sizes of a
touching lattice (about 6 list entries per particle): within 30 %, the issue's bound for an
estimate that a user sizes a machine by."""

import re
import subprocess
import sys

import pytest
import yaml

SCRIPT = """
import resource, subprocess, sys
subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
"""


def scene(cells):
    return {"name": "mem", "domain": {"lo": [0, 0, 0], "hi": [1.0, 1.0, 1.0]},
            "materials": {"m": {"density": 2500.0, "youngs_modulus": 5e6,
                                "poisson_ratio": 0.25}},
            "contact": {"friction": 0.4}, "walls": {"box": True}, "gravity": [0, 0, -9.81],
            "time": {"dt": 1e-6, "steps": 3},
            "particles": [{"lattice": {"region": {"lo": [0, 0, 0], "hi": [1, 1, 1]},
                                       "cells": [cells] * 3, "diameter_fraction": 1.0,
                                       "material": "m"}}]}


@pytest.mark.parametrize("cells", [40, 60])
def test_memory_estimate_within_30_percent_of_the_peak(tmp_path, cells):
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(scene(cells)))
    demflow = [sys.executable, "-m", "demflow"]
    # the estimate is for a run whose kernels are compiled (cached): compiling them costs a
    # first run about 100 MiB more, for a while
    subprocess.run(demflow + ["run", str(path), "--out", str(tmp_path / "warm"), "--quiet",
                              "--steps", "2"], capture_output=True, timeout=600, check=True)
    out = subprocess.run(demflow + ["describe", str(path)], capture_output=True, text=True,
                         timeout=300, check=True).stdout
    estimate = float(re.search(r"memory estimate\s+([\d.]+) MiB", out).group(1))
    peak_kib = int(subprocess.run([sys.executable, "-c", SCRIPT, *demflow, "run", str(path),
                                   "--out", str(tmp_path / "o"), "--quiet"],
                                  capture_output=True, text=True, timeout=300,
                                  check=True).stdout)
    peak = peak_kib / 1024
    print(f"{cells ** 3} particles: estimate {estimate:.1f} MiB, peak {peak:.1f} MiB")
    assert abs(estimate - peak) <= 0.3 * peak, (estimate, peak)
