"""Periodic boundaries: the period of each periodic axis, exact image shifts, and wrapping.

Periodic neighbours are ghost images: copies of particles near a periodic face, shifted by the
period, that carry the original global id (:mod:`demflow.parallel.ghosts`; on one rank the
ghost exchange sends to itself). The row functions never see the box.

**Positions on a periodic axis are fixed-point.** A coordinate along a periodic axis is a
multiple of a power of two, the quantum q: the initial positions are rounded to it, and each
drift v dt along the axis is rounded to it before it is added (velocity Verlet's position
update, :func:`demflow.kernels.rows.on_quantum`). q is chosen so that every
coordinate, every period and every shifted image is an integer multiple of q below 2^p q (p:
the significand's bits, 53 in float64 and 24 in float32). Then an image x_j + L and the
difference (x_j + L) - x_i are exact, and equal x_j - (x_i - L) bit for bit: the two sides of
a pair across the face (one with the partner's image, the other with its own image seen by
the partner) compute the same numbers, so a contact's history does not depend on which side
of the face, which rank or which image computed it, and wrapping a particle by L (exact)
changes none of its interactions. The quantum is 2^-52 of the reach of the coordinates
(about 1e-17 m for a domain of 0.1 m in float64, 4e-8 m in float32): the rounding is as
large as float64's own near the far faces, and the same wherever the particle is, so a
wrapped particle drifts as it would have unwrapped. A particle whose displacement per step
along a periodic axis is below q/2 does not move along it: in float32 with dt = 1e-6 s and a 0.3 m
domain, speeds below about 0.02 m/s; float32 positions near the far faces of any domain
lose such steps likewise.

Owned positions are wrapped into [lo, lo + L) only at list rebuilds (as LAMMPS does at
reneighbouring): between two rebuilds a particle is at most skin/2 outside its face, which
its images and the ghost halo cover.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ConfigError
from numba import prange

from ..kernels import jitable, rows  # noqa: F401  (jitable registers the row functions)
from ..kernels.dispatch import jit, parallel_kernel


def quantum(lo: float, length: float, reach: float, dtype) -> float:
    """The power of two q (m) of which every coordinate along a periodic axis is a multiple:
    integers times q below 2^p q add and subtract exactly, and coordinates, images and
    their differences stay within ``reach`` (m) of the origin's side of the domain."""
    bits = np.finfo(dtype).nmant + 1          # the significand's bits: 53 or 24
    span = 2.0 * (max(abs(lo), abs(lo + length)) + length + reach)
    return math.ldexp(1.0, math.ceil(math.log2(span)) - bits)


class PeriodicBox:
    """The periodic axes of a scene: per axis the origin ``lo``, the period ``length`` and
    the quantum ``q`` (m; 0 on an axis that is not periodic), both multiples of q."""

    def __init__(self, axes, lo, hi, reach: float, dtype):
        self.axes = tuple(axes)
        self.lo = np.zeros(3)
        self.length = np.zeros(3)
        self.q = np.zeros(3)
        for a in self.axes:
            q = quantum(float(lo[a]), float(hi[a] - lo[a]), reach, dtype)
            self.q[a] = q
            self.lo[a] = round(lo[a] / q) * q
            self.length[a] = round((hi[a] - lo[a]) / q) * q

    @classmethod
    def from_scene(cls, scene, r_max: float, skin: float, dtype) -> "PeriodicBox | None":
        """The scene's periodic box, or None without periodic axes; a ConfigError (status 2)
        where a period is not longer than twice the contact reach 2 r_max + skin."""
        axes = scene.domain.periodic_axes
        if not axes:
            return None
        reach = 2.0 * r_max + skin
        lo, hi = np.asarray(scene.domain.lo), np.asarray(scene.domain.hi)
        short = [f"{'xyz'[a]}: {hi[a] - lo[a]:g} m" for a in axes
                 if not hi[a] - lo[a] > 2.0 * reach]
        if short:
            raise ConfigError(
                f"in key 'domain.periodic': a periodic length must exceed twice the contact "
                f"reach 2 r_max + skin = {reach:g} m (else a particle meets two images of one "
                f"partner), i.e. {2.0 * reach:g} m; got {', '.join(short)}: a longer domain, "
                f"or smaller particles or skin")
        return cls(axes, lo, hi, reach, dtype)

    def shifts(self) -> np.ndarray:
        """Every image shift (m): the combinations of -L, 0, +L on the periodic axes, the
        zero shift first (n_shifts, 3)."""
        out = [np.zeros(3)]
        for a in self.axes:
            grown = []
            for s in out:
                for k in (-1.0, 1.0):
                    t = s.copy()
                    t[a] = k * self.length[a]
                    grown.append(t)
            out += grown
        return np.array(out)

    def snap(self, x: np.ndarray, n: int) -> None:
        """Round the first n rows of x to the quantum along the periodic axes."""
        snap_rows(n, x, self.q)

    def wrap(self, x: np.ndarray, n: int) -> int:
        """Move the first n rows into [lo, lo + L) along the periodic axes (exact); returns
        how many coordinates moved."""
        return int(wrap_rows(n, x, self.lo, self.length))

    def wrapped(self, x: np.ndarray) -> np.ndarray:
        """A wrapped copy of the points x (n, 3): outputs in the domain whatever the
        rebuild schedule."""
        y = np.array(x, copy=True)
        if y.shape[0]:
            wrap_rows(y.shape[0], y, self.lo, self.length)
        return y

    def describe(self) -> str:
        return ", ".join(f"{'xyz'[a]} (period {self.length[a]:.6g} m, positions in steps of "
                         f"{self.q[a]:.3g} m)" for a in self.axes)


@parallel_kernel
def snap_rows(n, x, q):
    """x[i, a] to the nearest multiple of q[a] where q[a] > 0 (:func:`rows.on_quantum`)."""
    for i in prange(n):
        for a in range(3):
            x[i, a] = rows.on_quantum(x[i, a], q[a])


@jit
def wrap_rows(n, x, lo, length):
    moved = 0
    for i in range(n):
        for a in range(3):
            period = length[a]
            if period > 0.0:
                # a particle is at most skin/2 outside; the loops also take one that is
                # further (a resumed run's unwrapped file), one period at a time, exactly
                while x[i, a] < lo[a]:
                    x[i, a] += period
                    moved += 1
                while x[i, a] >= lo[a] + period:
                    x[i, a] -= period
                    moved += 1
    return moved
