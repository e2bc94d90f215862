"""The periodic drift's rounding by the quantum's inverse (rows.on_quantum_inv, the first
Verlet half's) gives the bits of the rounding by division (rows.on_quantum): q is a power of
two, so value * (1/q) and value / q are the same exact scaling. Checked bit for bit, ties at
half a quantum included, over the quanta of domains from a millimetre to a kilometre, in
float64 and float32, in Python and in the compiled kernel."""

import math

import numpy as np
import pytest

from demflow.geometry.periodic import quantum
from demflow.kernels import cpu, rows


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("length", [1e-3, 0.1, 40.0, 1e3])
def test_rounding_by_the_inverse_is_rounding_by_division(dtype, length):
    q = quantum(-0.3 * length, length, 0.05 * length, dtype)
    assert math.frexp(q)[0] == 0.5                  # a power of two
    rng = np.random.default_rng(7)
    # drifts of up to a percent of the period, and exact ties k q + q/2 of either sign
    values = list(rng.standard_normal(2000) * 1e-2 * length)
    values += [(k + 0.5) * q for k in range(-50, 50)]
    for value in values:
        a = rows.on_quantum(value, q)
        b = rows.on_quantum_inv(value, q, 1.0 / q)
        assert a == b, (value, q, a, b)
    assert rows.on_quantum_inv(0.37, 0.0, 0.0) == 0.37       # no periodic axis: unchanged


def test_the_first_verlet_half_moves_on_the_quantum():
    """The kernel's drift along a periodic axis is a whole number of quanta, as the division
    would round it; the other axes move by v dt unrounded."""
    n = 3000
    rng = np.random.default_rng(1)
    q = quantum(0.0, 40.0, 2.1, np.float64)
    x = np.round(rng.random((n, 3)) * 40.0 / q) * q
    x0 = x.copy()
    v = rng.standard_normal((n, 3))
    w = np.zeros((n, 3))
    force = rng.standard_normal((n, 3))
    inv_mass = np.full(n, 2.0)
    dt = 1e-4
    v_half = v + 0.5 * dt * inv_mass[:, None] * force
    cpu.verlet_first(n, x, v, w, force, np.zeros((n, 3)), inv_mass, np.ones(n), dt, False,
                     x0.copy(), np.array([q, q, 0.0]))
    for d in range(2):
        drift = np.array([math.floor(dt * s / q + 0.5) * q for s in v_half[:, d]])
        assert np.array_equal(x[:, d], x0[:, d] + drift)
    assert np.array_equal(x[:, 2], x0[:, 2] + dt * v_half[:, 2])
