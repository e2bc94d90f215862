"""Seeded mutations of a valid scene and of a valid checkpoint, run through the CLI.

Run as a script (``python tests/fuzzing.py SEED N_SCENES N_CHECKPOINTS WORKDIR``) it prints
one JSON line per case before running it and one after, so that a crash of the process
itself names the case that caused it. ``tests/test_fuzz.py`` runs it in a subprocess and
judges the outcomes; ``tools/reliability.py`` runs it for the report.
"""

from __future__ import annotations

import copy
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import yaml

SCENE = {
    "name": "fuzz",
    "domain": {"lo": [0.0, 0.0, 0.0], "hi": [0.04, 0.04, 0.04]},
    "materials": {"m": {"density": 2500.0, "youngs_modulus": 5.0e6, "poisson_ratio": 0.25}},
    "contact": {"law": "hertz_mindlin", "restitution": 0.5, "friction": 0.4,
                "rolling_friction": 0.01},
    "walls": {"box": True},
    "gravity": [0.0, 0.0, -9.81],
    "time": {"dt": 2.0e-5, "steps": 4},
    "neighbour": {"skin": 0.0005},
    "particles": [{"lattice": {"region": {"lo": [0.0, 0.0, 0.0], "hi": [0.04, 0.04, 0.01]},
                               "cells": [4, 4, 1], "diameter_fraction": 1.0,
                               "speed": [0.1, 0.2], "seed": 1, "material": "m"}},
                  {"list": [{"position": [0.02, 0.02, 0.03], "radius": 0.004,
                             "velocity": [0.0, 0.0, -0.5], "material": "m"}]}],
    "guards": {"every": 2},
    "output": {"snapshots": {"every": 2}, "checkpoints": {"every": 2, "keep": 2}},
}

ALLOWED = {0, 2, 3}


def _paths(d, prefix=()):
    """Every key path of a nested dict/list."""
    out = []
    if isinstance(d, dict):
        for k, v in d.items():
            out.append(prefix + (k,))
            out += _paths(v, prefix + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            out.append(prefix + (i,))
            out += _paths(v, prefix + (i,))
    return out


def _get(d, path):
    for p in path:
        d = d[p]
    return d


def _set(d, path, value):
    for p in path[:-1]:
        d = d[p]
    d[path[-1]] = value


def _delete(d, path):
    for p in path[:-1]:
        d = d[p]
    del d[path[-1]]


VALUES = [None, True, False, 0, -1, 1, 2**63, -1e308, 1e308, float("nan"), float("inf"),
          float("-inf"), 1e-300, "", "x", "100", [], [1], [1, 2, 3, 4], {}, {"a": 1}]


def scene_cases(seed: int, n: int):
    """(label, scene text) for n mutated scenes."""
    rng = np.random.default_rng(seed)
    paths = _paths(SCENE)
    text0 = yaml.safe_dump(SCENE, sort_keys=False)
    for k in range(n):
        kind = ["value", "sign", "delete", "truncate", "byte"][k % 5]
        d = copy.deepcopy(SCENE)
        if kind in ("value", "sign", "delete"):
            path = paths[int(rng.integers(len(paths)))]
            label = f"{kind} {'.'.join(map(str, path))}"
            if kind == "value":
                v = VALUES[int(rng.integers(len(VALUES)))]
                _set(d, path, v)
                label += f" = {v!r}"
            elif kind == "sign":
                v = _get(d, path)
                _set(d, path, -v if isinstance(v, (int, float)) and not isinstance(v, bool)
                     else [-c if isinstance(c, (int, float)) else c for c in v]
                     if isinstance(v, list) else v)
            else:
                _delete(d, path)
            text = yaml.safe_dump(d, sort_keys=False)
        elif kind == "truncate":
            cut = int(rng.integers(len(text0)))
            text, label = text0[:cut], f"truncated at byte {cut}"
        else:
            raw = bytearray(text0.encode())
            at = int(rng.integers(len(raw)))
            raw[at] = int(rng.integers(256))
            text, label = raw.decode("latin-1"), f"byte {at} -> {raw[at]}"
        yield label, text


def checkpoint_cases(seed: int, n: int, good: Path, work: Path):
    """(label, path) for n damaged copies of the checkpoint ``good``."""
    import h5py

    rng = np.random.default_rng(seed + 1)
    raw = good.read_bytes()
    names = []
    with h5py.File(good) as f:
        f.visititems(lambda name, obj: names.append(name) if isinstance(obj, h5py.Dataset) else None)
        attrs = list(f.attrs)
    for k in range(n):
        kind = ["bits", "truncate", "attr", "dataset", "bits"][k % 5]
        path = work / f"ck{k}.h5"
        if kind == "bits":
            data = bytearray(raw)
            flips = int(rng.integers(1, 4))
            where = [int(rng.integers(len(data))) for _ in range(flips)]
            for at in where:
                data[at] ^= 1 << int(rng.integers(8))
            path.write_bytes(bytes(data))
            label = f"bits flipped at {where}"
        elif kind == "truncate":
            cut = int(rng.integers(len(raw)))
            path.write_bytes(raw[:cut])
            label = f"truncated at byte {cut}"
        else:
            shutil.copy(good, path)
            with h5py.File(path, "a") as f:
                if kind == "attr":
                    name = attrs[int(rng.integers(len(attrs)))]
                    v = [np.nan, -1, 1.5, "text", np.inf, 0, np.array([1, 2]), 2**62][
                        int(rng.integers(8))]
                    f.attrs[name] = v
                    label = f"attribute {name} = {v!r}"
                else:
                    name = names[int(rng.integers(len(names)))]
                    a = f[name][()]
                    choice = int(rng.integers(5))
                    if choice == 0 and a.size:
                        a = a.astype(np.float64)
                        a.reshape(-1)[int(rng.integers(a.size))] = np.nan
                        what = "a NaN"
                    elif choice == 1:
                        a = a[: max(a.shape[0] - 1, 0)] if a.ndim else a
                        what = "a row fewer"
                    elif choice == 2:
                        a = -a if a.dtype.kind in "fi" else a
                        what = "negated"
                    elif choice == 3:
                        a = a.reshape(a.shape[0], -1)[:, :1] if a.ndim else a
                        what = "one column"
                    else:
                        a = np.zeros((0,) + a.shape[1:], a.dtype)
                        what = "emptied"
                    del f[name]
                    f[name] = a
                    label = f"dataset {name} {what}"
        yield label, path


def run_cli(args):
    """(status, output, traceback or None) of one CLI call, in this process."""
    from click.testing import CliRunner

    from demflow.cli import cli

    res = CliRunner().invoke(cli, [str(a) for a in args])
    tb = None
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        import traceback

        tb = "".join(traceback.format_exception(type(res.exception), res.exception,
                                                res.exception.__traceback__))
    return res.exit_code, res.output, tb


def main(seed: int, n_scenes: int, n_checkpoints: int, work: Path) -> None:
    work.mkdir(parents=True, exist_ok=True)
    scene = work / "good.yaml"
    scene.write_text(yaml.safe_dump(SCENE, sort_keys=False))
    status, output, tb = run_cli(["run", scene, "--out", work / "good", "--quiet"])
    if status != 0:
        raise SystemExit(f"the unmutated scene failed ({status}): {output}{tb or ''}")
    good = work / "good" / "ckpt" / "step_0000000004.h5"

    def case(kind, k, label, args, out):
        print(json.dumps({"kind": kind, "case": k, "label": label, "start": True}), flush=True)
        status, output, tb = run_cli(list(args) + ["--out", out, "--quiet"])
        wrote = out.exists()
        print(json.dumps({"kind": kind, "case": k, "label": label, "status": status,
                          "message": output.strip().splitlines()[-1:] if output.strip() else [],
                          "traceback": tb, "wrote": wrote}), flush=True)

    for k, (label, text) in enumerate(scene_cases(seed, n_scenes)):
        path = work / f"s{k}.yaml"
        path.write_bytes(text.encode("latin-1", "replace") if isinstance(text, str) else text)
        case("scene", k, label, ["run", path, "--steps", "4"], work / f"out-s{k}")
    for k, (label, path) in enumerate(checkpoint_cases(seed, n_checkpoints, good, work)):
        case("checkpoint", k, label, ["resume", path, "--steps", "2"], work / f"out-c{k}")


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), Path(sys.argv[4]))
