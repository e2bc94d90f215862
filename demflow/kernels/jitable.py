"""Make the plain law and row functions (:mod:`demflow.kernels.laws`, :mod:`demflow.kernels.rows`)
callable from numba kernels.

``register_jitable`` leaves each function a plain Python function (so the GPU backend can
register the same source for its target) and teaches numba to compile it where a kernel
calls it.
"""

from numba.extending import register_jitable

from . import laws, rows, wall_rows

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

# the laws are inlined into their callers at numba IR level too (no call passes the pair's
# values through memory); a call must then have fewer than 30 arguments, which Python would
# otherwise compile as a call with *args (see laws.contact)
for _fn in LAW_FUNCTIONS:
    register_jitable(error_model="numpy", inline="always")(_fn)

# the row bodies of the kernels are inlined into their loops at numba IR level: a call
# would pass every array structure on each row. Not so a wall's law (called once per wall
# contact, not per row) and the sphere-triangle test's small helpers, which LLVM inlines
# itself: inlined at IR level, with the law at each of its two sites, they made numba take
# 166 s over the mesh wall kernel alone (54 s so; the cold set-up of configs/hopper.yaml took
# 225 s)
CALLED_ROW_FUNCTIONS = (wall_rows.wall_law, wall_rows.dot_from, wall_rows.edge_side,
                        wall_rows.point_contact)
ROW_FUNCTIONS = rows.ROW_FUNCTIONS + wall_rows.WALL_ROW_FUNCTIONS
for _fn in ROW_FUNCTIONS:
    if _fn in CALLED_ROW_FUNCTIONS:
        register_jitable(error_model="numpy")(_fn)
    else:
        register_jitable(error_model="numpy", inline="always")(_fn)
