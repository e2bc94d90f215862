"""Particles read from a file: HDF5 (datasets ``x``, ``radius``, optional ``v``, ``omega``)
or CSV (columns x, y, z, radius, optional vx, vy, vz, wx, wy, wz). SI units."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ConfigError


def _hdf5(path: Path, group: str | None, where: str):
    import h5py

    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise ConfigError(f"{where}: cannot open '{path}' as HDF5: {exc}") from None
    with f:
        if group is None and "particles" in f and "x" not in f:
            group = "particles"
        g = f[group] if group else f
        if group and group not in f:
            raise ConfigError(f"{where}: '{path}' has no group '{group}'")
        missing = [k for k in ("x", "radius") if k not in g]
        if missing:
            raise ConfigError(f"{where}: '{path}' lacks dataset(s) {', '.join(missing)} "
                              f"(expected x (N, 3) in m, radius (N,) in m)")
        x = np.asarray(g["x"], dtype=np.float64)
        r = np.asarray(g["radius"], dtype=np.float64)
        n = r.shape[0]
        v = np.asarray(g["v"], dtype=np.float64) if "v" in g else np.zeros((n, 3))
        w = np.asarray(g["omega"], dtype=np.float64) if "omega" in g else np.zeros((n, 3))
    return x, v, w, r


_CSV_REQUIRED = ("x", "y", "z", "radius")


def _csv(path: Path, where: str):
    try:
        data = np.genfromtxt(path, delimiter=",", names=True, dtype=np.float64, ndmin=1)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{where}: cannot read '{path}' as CSV: {exc}") from None
    names = data.dtype.names or ()
    missing = [c for c in _CSV_REQUIRED if c not in names]
    if missing:
        raise ConfigError(f"{where}: '{path}' lacks column(s) {', '.join(missing)}; "
                          f"expected a header with x,y,z,radius[,vx,vy,vz,wx,wy,wz]")

    def cols(*keys):
        return np.stack([data[k] if k in names else np.zeros(data.shape[0]) for k in keys], axis=1)

    return cols("x", "y", "z"), cols("vx", "vy", "vz"), cols("wx", "wy", "wz"), \
        np.asarray(data["radius"], dtype=np.float64)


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
