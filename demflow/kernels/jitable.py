"""Make the plain law functions of :mod:`demflow.kernels.laws` callable from numba kernels.

``register_jitable`` leaves each function a plain Python function (so the GPU backend can
register the same source for its target) and teaches numba to compile it where a kernel
calls it.
"""

from numba.extending import register_jitable

from . import laws

LAW_FUNCTIONS = (
    laws.damping_beta,
    laws.effective_modulus,
    laws.effective_shear_modulus,
    laws.hertz_coefficients,
    laws.linear_coefficients,
    laws.normal_force,
    laws.tangential_history,
    laws.tangential_no_history,
    laws.rolling_torque,
    laws.contact,
    laws.hertz_elastic_energy,
)

for _fn in LAW_FUNCTIONS:
    register_jitable(error_model="numpy")(_fn)
