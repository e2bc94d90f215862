"""Size distributions: the sample moments of the drawn radii against the analytic moments of
each distribution (its truncated pdf integrated on a fine grid, 1e-9 relative), within 3
standard errors of the sample statistic (sigma/sqrt(n) for the mean, sqrt((mu4 - sigma^4)/n)
for the variance): a correct sampler fails this in about 0.3 % of seeds, a wrong one (a
clamp instead of a truncation, a mistaken lognormal parameter) by many errors. Discrete
classes: number fractions within 3 binomial standard errors, mass fractions converted by
r^3. And the same radii on 1 and 3 MPI ranks, bit for bit."""

import math

import numpy as np
import pytest

from demflow.config.schema import SizeDistribution
from demflow.scenes.distributions import sample_radii

N = 200_000


def pdf_moments(pdf, lo, hi):
    """Mean, variance and fourth central moment of the pdf on [lo, hi] (normalised here)."""
    r = np.linspace(lo, hi, 2_000_001)
    w = pdf(r)
    z = np.trapezoid(w, r)
    mean = np.trapezoid(r * w, r) / z
    var = np.trapezoid((r - mean) ** 2 * w, r) / z
    mu4 = np.trapezoid((r - mean) ** 4 * w, r) / z
    return mean, var, mu4


def normal_pdf(m, s):
    return lambda r: np.exp(-0.5 * ((r - m) / s) ** 2)


def lognormal_pdf(mean, std):
    s2 = math.log(1 + (std / mean) ** 2)        # sigma^2 of ln r for the radius's mean, std
    mu = math.log(mean) - s2 / 2
    return lambda r: np.exp(-((np.log(r) - mu) ** 2) / (2 * s2)) / r


CASES = {
    "uniform": ({"kind": "uniform", "min": 1e-3, "max": 3e-3}, lambda r: np.ones_like(r)),
    "normal": ({"kind": "normal", "mean": 2e-3, "std": 5e-4, "min": 1.2e-3, "max": 3.5e-3},
               normal_pdf(2e-3, 5e-4)),
    "lognormal": ({"kind": "lognormal", "mean": 3e-3, "std": 1e-3, "min": 1.5e-3,
                   "max": 6e-3}, lognormal_pdf(3e-3, 1e-3)),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_sample_moments_match_the_distribution(case, report):
    spec_d, pdf = CASES[case]
    spec = SizeDistribution(**spec_d)
    r = sample_radii(spec, N, seed=11)
    assert r.min() >= spec.min and r.max() <= spec.max
    mean, var, mu4 = pdf_moments(pdf, spec.min, spec.max)
    se_mean = math.sqrt(var / N)
    se_var = math.sqrt((mu4 - var ** 2) / N)
    report(f"{case} radius: sample mean (m)", r.mean(), mean, 3 * se_mean / mean)
    report(f"{case} radius: sample variance (m^2)", r.var(), var, 3 * se_var / var)
    assert abs(r.mean() - mean) <= 3 * se_mean
    assert abs(r.var() - var) <= 3 * se_var


@pytest.mark.parametrize("by", ["number", "mass"])
def test_discrete_fractions(by, report):
    values, fractions = [1e-3, 2e-3, 4e-3], [0.5, 0.3, 0.2]
    spec = SizeDistribution(kind="discrete", values=values, fractions=fractions, by=by)
    r = sample_radii(spec, N, seed=5)
    f = np.array(fractions)
    target = f if by == "number" else (f / np.array(values) ** 3) / (f / np.array(values) ** 3).sum()
    for k, v in enumerate(values):
        got = float(np.mean(r == v))
        se = math.sqrt(target[k] * (1 - target[k]) / N)
        report(f"discrete by {by}: number fraction of r = {v:g} m", got, target[k],
               3 * se / target[k])
        assert abs(got - target[k]) <= 3 * se
    if by == "mass":
        mass = np.array([np.sum(r[r == v] ** 3) for v in values])
        assert np.allclose(mass / mass.sum(), f, rtol=0.05)    # the mass view, loosely


def test_a_distribution_that_cannot_fit_its_cells_is_refused():
    from demflow.config import parse_scene
    from demflow.errors import ConfigError
    from helpers import scene_dict
    import yaml

    d = scene_dict(particles=[{"lattice": {
        "region": {"lo": [0, 0, 0], "hi": [0.1, 0.1, 0.1]}, "cells": [10, 10, 10],
        "radius": {"kind": "uniform", "min": 0.001, "max": 0.006}, "material": "m"}}])
    with pytest.raises(ConfigError, match="do not fit cells of edge 0.01 m"):
        parse_scene(yaml.safe_dump(d), "<test>")
    d["particles"][0]["lattice"]["radius"] = {"kind": "normal", "mean": 0.002, "min": 0.001,
                                               "max": 0.003}
    with pytest.raises(ConfigError, match="takes exactly max, mean, min, std"):
        parse_scene(yaml.safe_dump(d), "<test>")


def test_the_same_radii_on_one_and_three_ranks(tmp_path):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "mpi"))
    from mpirun import last_snapshot, mpiexec, write_scene

    scene = {"name": "poly", "domain": {"lo": [0, 0, 0], "hi": [0.06, 0.06, 0.06]},
             "materials": {"m": {"density": 2500.0, "youngs_modulus": 5e6,
                                 "poisson_ratio": 0.25}},
             "contact": {"friction": 0.4}, "walls": {"box": True},
             "time": {"dt": "auto", "steps": 60}, "output": {"snapshots": {"every": 60}},
             "particles": [{"lattice": {
                 "region": {"lo": [0, 0, 0], "hi": [0.06, 0.06, 0.04]}, "cells": [10, 10, 6],
                 "radius": {"kind": "lognormal", "mean": 0.0022, "std": 0.0006,
                            "min": 0.0012, "max": 0.003},
                 "speed": [0.1, 0.3], "seed": 9, "material": "m"}}]}
    path = write_scene(tmp_path / "s.yaml", scene)
    got = {}
    for n in (1, 3):
        res = mpiexec(n, "run", path, "--out", tmp_path / f"r{n}", "--quiet")
        assert res.returncode == 0, res.stderr[-2000:]
        got[n] = last_snapshot(tmp_path / f"r{n}")[0]
    assert np.unique(got[1]["radius"]).shape[0] > 500, "polydisperse"
    for k in ("radius", "x", "v", "omega"):
        assert got[1][k].tobytes() == got[3][k].tobytes(), k
