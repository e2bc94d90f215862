"""Prescribed rigid motion of a wall (scene key ``motion``).

A wall's pose is a function of time alone, so that every rank computes the same geometry and
a resumed run continues from its step with the same walls: at time t the wall is its
reference pose rotated by theta = Omega tau about the axis through the origin, then moved by
V tau, with tau = clip(t, start, stop) - start (s). Rotation matrices follow Rodrigues'
formula.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def rotation_matrix(axis, angle: float) -> np.ndarray:
    """The matrix of a rotation by ``angle`` (rad) about the unit vector ``axis``
    (Rodrigues: R = I + sin(a) K + (1 - cos(a)) K^2, K the cross-product matrix of the axis;
    K^2 = a a^T - I for a unit axis). Written out in floats: the walls are posed every step,
    and the same formula in 3 x 3 array operations cost 25 us a call."""
    x, y, z = float(axis[0]), float(axis[1]), float(axis[2])
    s = math.sin(angle)
    c = 1.0 - math.cos(angle)
    return np.array([[1.0 + c * (x * x - 1.0), c * x * y - s * z, c * x * z + s * y],
                     [c * x * y + s * z, 1.0 + c * (y * y - 1.0), c * y * z - s * x],
                     [c * x * z - s * y, c * y * z + s * x, 1.0 + c * (z * z - 1.0)]])


@dataclass(frozen=True)
class RigidMotion:
    """Translation at ``velocity`` (m/s) and rotation at ``omega`` (rad/s) about ``axis``
    through ``origin`` (m), active on [start, stop) (s)."""

    velocity: np.ndarray
    omega: float
    axis: np.ndarray
    origin: np.ndarray
    start: float = 0.0
    stop: float = math.inf
    # the last transform asked for, (t, R, shift): a step poses each wall more than once
    _last: list = field(default_factory=list, compare=False, repr=False)

    @classmethod
    def from_scene(cls, motion, default_axis=None, default_origin=None) -> "RigidMotion | None":
        if motion is None:
            return None
        axis = motion.axis if motion.axis is not None else default_axis
        if motion.omega != 0.0 and axis is None:
            raise ValueError("a rotating wall needs motion.axis")
        axis = np.asarray(axis if axis is not None else (0.0, 0.0, 1.0), dtype=np.float64)
        axis = axis / np.linalg.norm(axis)
        origin = motion.origin if motion.origin is not None else default_origin
        origin = np.asarray(origin if origin is not None else (0.0, 0.0, 0.0), dtype=np.float64)
        return cls(np.asarray(motion.velocity, dtype=np.float64), float(motion.omega), axis,
                   origin, float(motion.start),
                   math.inf if motion.stop is None else float(motion.stop))

    def elapsed(self, t: float) -> float:
        """tau (s): the time the motion has run by time t."""
        return min(max(t, self.start), self.stop) - self.start

    def active(self, t: float) -> bool:
        return self.start <= t < self.stop

    def transform(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(R, shift): a reference point p is at R (p - O) + O + shift at time t."""
        last = self._last
        if last and last[0] == t:
            return last[1], last[2]
        tau = self.elapsed(t)
        r, shift = rotation_matrix(self.axis, self.omega * tau), self.velocity * tau
        last[:] = [t, r, shift]
        return r, shift

    def place(self, points: np.ndarray, t: float) -> np.ndarray:
        """Reference points (n, 3) at time t."""
        r, shift = self.transform(t)
        return (points - self.origin) @ r.T + self.origin + shift

    def back(self, points: np.ndarray, t: float) -> np.ndarray:
        """Points (n, 3) at time t carried back to the reference pose: the inverse of
        :meth:`place`, R^T (p - O - shift) + O."""
        r, shift = self.transform(t)
        return (points - (self.origin + shift)) @ r + self.origin

    def turn(self, vectors: np.ndarray, t: float) -> np.ndarray:
        """Reference directions (n, 3) at time t."""
        return vectors @ self.transform(t)[0].T

    def rates(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(V, Omega vector, current origin) at time t: the wall's velocity at a point q is
        V + Omega x (q - origin). Zero outside [start, stop)."""
        origin = self.origin + self.velocity * self.elapsed(t)
        if not self.active(t):
            return np.zeros(3), np.zeros(3), origin
        return self.velocity.copy(), self.omega * self.axis, origin

    def describe(self) -> str:
        parts = []
        if np.any(self.velocity != 0.0):
            parts.append(f"moving at {list(map(float, self.velocity))} m/s")
        if self.omega != 0.0:
            parts.append(f"turning at {self.omega:.6g} rad/s ({self.omega * 60 / (2 * math.pi):.4g} "
                         f"rpm) about {list(map(float, self.axis))} through "
                         f"{list(map(float, self.origin))} m")
        window = (f" from {self.start:g} s" if self.start else "") + \
            (f" until {self.stop:g} s" if math.isfinite(self.stop) else "")
        return (", ".join(parts) or "at rest") + window
