"""Particles read from a file: HDF5 (datasets ``x``, ``radius``, optional ``v``, ``omega``)
or CSV (columns x, y, z, radius, optional vx, vy, vz, wx, wy, wz). SI units."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ConfigError


def _column(g, name: str, shape_tail: tuple, path: Path, where: str, n: int | None):
    """Dataset ``name`` of group ``g`` as float64 of shape (n,) + shape_tail, checked."""
    import h5py

    obj = g.get(name, getlink=True)
    if not isinstance(obj, h5py.HardLink):
        raise ConfigError(f"{where}: '{path}': '{name}' is a {type(obj).__name__}; expected a "
                          f"dataset stored in the file")
    ds = g[name]
    if not isinstance(ds, h5py.Dataset):
        raise ConfigError(f"{where}: '{path}': '{name}' is a group; expected a dataset")
    if ds.dtype.kind not in "fiu" or ds.dtype.names is not None:
        raise ConfigError(f"{where}: '{path}': dataset '{name}' has type {ds.dtype}; expected "
                          f"numbers (float or int)")
    want = (n if n is not None else (ds.shape[0] if ds.ndim else -1),) + shape_tail
    if ds.shape != want:
        shown = "(N, 3)" if shape_tail else "(N,)"
        raise ConfigError(f"{where}: '{path}': dataset '{name}' has shape {ds.shape}; expected "
                          f"{shown}" + (f" with N = {n}" if n is not None else ""))
    return np.asarray(ds[()], dtype=np.float64)


def _hdf5(path: Path, group: str | None, where: str):
    import h5py

    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise ConfigError(f"{where}: cannot open '{path}' as HDF5: {exc}") from None
    with f:
        if group is None and "particles" in f and "x" not in f:
            group = "particles"
        if group and (group not in f or not isinstance(f[group], h5py.Group)):
            raise ConfigError(f"{where}: '{path}' has no group '{group}'")
        g = f[group] if group else f
        missing = [k for k in ("x", "radius") if k not in g]
        if missing:
            raise ConfigError(f"{where}: '{path}' lacks dataset(s) {', '.join(missing)} "
                              f"(expected x (N, 3) in m, radius (N,) in m)")
        r = _column(g, "radius", (), path, where, None)
        n = r.shape[0]
        x = _column(g, "x", (3,), path, where, n)
        v = _column(g, "v", (3,), path, where, n) if "v" in g else np.zeros((n, 3))
        w = _column(g, "omega", (3,), path, where, n) if "omega" in g else np.zeros((n, 3))
    return x, v, w, r


_CSV_REQUIRED = ("x", "y", "z", "radius")
_CSV_OPTIONAL = ("vx", "vy", "vz", "wx", "wy", "wz")


def _csv(path: Path, where: str):
    try:
        with open(path, encoding="utf-8") as fh:
            header = fh.readline()
    except UnicodeDecodeError:
        raise ConfigError(f"{where}: '{path}' is not UTF-8 text") from None
    except OSError as exc:
        raise ConfigError(f"{where}: cannot read '{path}': {exc.strerror}") from None
    names = [h.strip() for h in header.strip().split(",")] if header.strip() else []
    if not names:
        raise ConfigError(f"{where}: '{path}' is empty; expected a header x,y,z,radius"
                          f"[,vx,vy,vz,wx,wy,wz] and one row per particle")
    twice = sorted({c for c in names if names.count(c) > 1})
    if twice:
        raise ConfigError(f"{where}: '{path}': column(s) {', '.join(twice)} appear more than once "
                          f"in the header")
    missing = [c for c in _CSV_REQUIRED if c not in names]
    if missing:
        raise ConfigError(f"{where}: '{path}' lacks column(s) {', '.join(missing)}; "
                          f"expected a header with x,y,z,radius[,vx,vy,vz,wx,wy,wz]")
    unknown = [c for c in names if c not in _CSV_REQUIRED + _CSV_OPTIONAL]
    if unknown:
        raise ConfigError(f"{where}: '{path}': unknown column(s) {', '.join(unknown)}; expected "
                          f"x,y,z,radius[,vx,vy,vz,wx,wy,wz]")
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")      # "input contained no data": refused below
            data = np.loadtxt(path, delimiter=",", skiprows=1, dtype=np.float64, ndmin=2,
                              encoding="utf-8")
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{where}: cannot read '{path}' as CSV of numbers: {exc}") from None
    if data.shape[0] == 0:
        raise ConfigError(f"{where}: '{path}' has a header but no particle rows")
    if data.shape[1] != len(names):
        raise ConfigError(f"{where}: '{path}': rows have {data.shape[1]} values, the header "
                          f"names {len(names)} columns")
    col = {c: data[:, k] for k, c in enumerate(names)}

    def cols(*keys):
        return np.stack([col[k] if k in col else np.zeros(data.shape[0]) for k in keys], axis=1)

    return cols("x", "y", "z"), cols("vx", "vy", "vz"), cols("wx", "wy", "wz"), col["radius"].copy()


def read_particle_file(path: str, group: str | None, base: Path, where: str):
    """Return x, v, omega (N, 3) and radius (N,) from a particle file."""
    p = Path(path)
    if not p.is_absolute():
        p = base / p
    if not p.exists():
        raise ConfigError(f"{where}: particle file '{p}' not found")
    if p.suffix.lower() in (".h5", ".hdf5", ".hdf"):
        x, v, w, r = _hdf5(p, group, where)
    elif p.suffix.lower() == ".csv":
        x, v, w, r = _csv(p, where)
    else:
        raise ConfigError(f"{where}: particle file '{p}' must end in .h5, .hdf5 or .csv")
    n = r.shape[0]
    for name, arr in (("x", x), ("v", v), ("omega", w)):
        if arr.shape != (n, 3):
            raise ConfigError(f"{where}: '{p}': {name} has shape {arr.shape}, expected ({n}, 3)")
    return x, v, w, r
