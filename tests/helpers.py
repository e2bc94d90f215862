"""Scene builders shared by the tests (SI units)."""

from __future__ import annotations

import copy

import numpy as np
import yaml

from demflow.build import build
from demflow.config import parse_scene

BASE = {
    "name": "test",
    "domain": {"lo": [-1.0, -1.0, -1.0], "hi": [1.0, 1.0, 1.0]},
    "materials": {"m": {"density": 2500.0, "youngs_modulus": 1.0e7, "poisson_ratio": 0.3}},
    "contact": {"law": "hertz_mindlin", "restitution": 1.0, "friction": 0.0},
    "gravity": [0.0, 0.0, 0.0],
    "time": {"dt": 1.0e-6, "steps": 10},
}


def merge(base, over):
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def scene_dict(**over):
    return merge(BASE, over)


def make_sim(d, **kw):
    text = yaml.safe_dump(d)
    scene = parse_scene(text, "<test>")
    return build(scene, text, "<test>", **kw)


def particle(position, radius, velocity=(0.0, 0.0, 0.0), angular_velocity=(0.0, 0.0, 0.0),
             material="m"):
    return {"position": [float(c) for c in position], "radius": float(radius),
            "velocity": [float(c) for c in velocity],
            "angular_velocity": [float(c) for c in angular_velocity], "material": material}


def steps(sim, n, record=None):
    """Advance n steps one at a time, calling record(sim) after each."""
    if not sim.started:
        sim.start(n)
    out = []
    for _ in range(n):
        sim.pipeline.step(sim.state, sim.ctx)
        if record is not None:
            out.append(record(sim))
    return out


def by_gid(sim, name):
    p = sim.state.particles
    n = p.n_owned
    order = np.argsort(p.gid[:n])
    return getattr(p, name)[:n][order].copy()


def reseal_attributes(f):
    """Recompute a checkpoint's attributes checksum after a test changed an attribute on
    purpose (as a crafted file would), so that the change itself is what gets judged."""
    from demflow.io.checkpoint import attributes_checksum

    a = f.attrs
    a["attributes_checksum"] = np.uint64(attributes_checksum(
        a["run_id"], a["step"], a["time"], a["dt"], a["scene"], a["weights"], a["n_ranks"]))
