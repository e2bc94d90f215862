"""Prepare the settled beds of the dense peer benchmark (out/beds/<name>.h5), once.

A lattice filling the whole 1 m box (every cell holds a sphere of 0.9 cell edges) is dropped
with random velocities under gravity and left to settle with a large time step (0.15 of the
Rayleigh time; strong damping e = 0.2; low friction mu = 0.1 so that the bed packs densely,
with more than 5 contacts per particle). The final state is saved for both codes.

    python tools/prepare_dense.py dense32k dense256k
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import h5py
import numpy as np
import yaml

ROOT = Path(__file__).resolve().parent.parent

BEDS = {"dense32k": ((40, 40, 20), 0.8), "dense256k": ((80, 80, 40), 0.6)}


def prepare(name):
    from demflow.build import build
    from demflow.config import parse_scene
    from demflow.diagnostics import totals

    cells, seconds = BEDS[name]
    scene = {
        "name": name,
        "domain": {"lo": [0, 0, 0], "hi": [1, 1, 1]},
        "materials": {"p": {"density": 2500.0, "youngs_modulus": 5.0e6, "poisson_ratio": 0.25}},
        "contact": {"restitution": 0.2, "friction": 0.1},
        "walls": {"box": True, "material": "p"},
        "time": {"rayleigh_fraction": 0.15, "end_time": seconds},
        # the large settling step lets the drop's first impacts overlap by up to ~25 % of a
        # radius; the state that is kept is the settled one, checked by its contacts and
        # kinetic energy below
        "guards": {"max_overlap": 0.5},
        "particles": [{"lattice": {"region": {"lo": [0, 0, 0], "hi": [1, 1, 1]},
                                   "cells": list(cells), "diameter_fraction": 0.9,
                                   "speed": [0.0, 0.5], "seed": 7, "material": "p"}}],
    }
    text = yaml.safe_dump(scene)
    sim = build(parse_scene(text, name), text, name)
    t0 = time.perf_counter()
    sim.run(progress=None)
    t = totals(sim.state, sim.ctx)
    n = sim.state.particles.n_owned
    out = sim.owned_sorted()
    radius = sim.state.particles.radius[:n][np.argsort(sim.state.particles.gid[:n])]
    path = ROOT / "out" / "beds" / f"{name}.h5"
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        f["x"], f["v"], f["omega"], f["radius"] = out["x"], out["v"], out["omega"], radius
        f.attrs["scene"] = text
    print(f"{name}: {n:,} particles, {sim.steps:,} steps in {time.perf_counter() - t0:.0f} s; "
          f"{2 * t['contacts'] / n:.2f} contacts per particle; kinetic energy "
          f"{t['ke_trans']:.3g} J -> {path}", flush=True)


if __name__ == "__main__":
    for name in sys.argv[1:] or list(BEDS):
        prepare(name)
