"""The CPU contact kernel compiled for the contact options of a scene.

The law branches on options that stay fixed for a whole run (law, clip, damping, history,
Coulomb cap, friction and rolling friction on or off). Read from the option array, they are
run-time values: every pair pays for the branches and numba keeps code for every case. Bound
as global constants instead, they fold away at compilation: the two-pass kernel's pair pass
ran 8 % faster on a dense 256k bed (42.3 against 45.7 ms, 1 thread, same bits), and 5 % more
with the rank's ghosts (none on one rank) fixed too. Each option set is compiled once, under
its own name in the kernel cache; whether time advances (``O_UPDATE``: not in the set-up
force evaluation) stays a run-time option.
"""

from __future__ import annotations

import functools

import numpy as np
from numba.extending import register_jitable

from . import cpu, laws, rows
from .dispatch import clone, jit, parallel_kernel
from .rows import O_CAP_TOTAL, O_CLIP, O_DAMP, O_HISTORY, O_LAW, P_MU, P_MUR

# the options of a specialisation (module defaults, replaced in each clone)
_LAW = laws.LAW_HERTZ
_CLIP = False
_DAMP = True
_HISTORY = True
_CAP_TOTAL = True
_FRICTION = True
_ROLLING = False


def _fixed_contact(law, e_star, g_star, r_star, m_star, k_normal, k_tangential, beta, damp_n,
                   damp_t, friction, rolling_friction, clip, damping, history, update,
                   cap_total, dt, n, delta, lever_a, lever_b, v, wa, wb, spring):
    """:func:`laws.contact` with the fixed options of this clone in place of the given."""
    return laws.contact(_LAW, e_star, g_star, r_star, m_star, k_normal, k_tangential, beta,
                        damp_n, damp_t, friction if _FRICTION else 0.0,
                        rolling_friction if _ROLLING else 0.0, _CLIP, _DAMP, _HISTORY, update,
                        _CAP_TOTAL, dt, n, delta, lever_a, lever_b, v, wa, wb, spring)


def options(opt: np.ndarray, prm: np.ndarray) -> tuple:
    """The fixed options of a run from its option and parameter arrays."""
    return (int(opt[O_LAW]), bool(opt[O_CLIP]), bool(opt[O_DAMP]), bool(opt[O_HISTORY]),
            bool(opt[O_CAP_TOTAL]), bool(prm[P_MU] > 0.0), bool(prm[P_MUR] > 0.0))


@functools.lru_cache(maxsize=None)
def pair_pass(law, clip, damp, history, cap_total, friction, rolling, ghosts):
    """:func:`cpu.pair_pass` for these options and for a rank with ghosts or without (a
    Kernel with the same arguments; its ``ghosts`` argument is then ignored). A rank of a
    single-rank run has no ghosts: its pass visits only the lower-id half of each row, with
    no test of the other half's entries (2 ms of 43 at 256k particles)."""
    suffix = "__" + "".join(f"{int(v)}" for v in
                            (law, clip, damp, history, cap_total, friction, rolling, ghosts))
    contact = register_jitable(error_model="numpy", inline="always")(clone(
        _fixed_contact, suffix, _LAW=law, _CLIP=clip, _DAMP=damp, _HISTORY=history,
        _CAP_TOTAL=cap_total, _FRICTION=friction, _ROLLING=rolling))
    overlap_pair = jit(clone(rows.overlap_pair, suffix, contact=contact), inline=True)
    return parallel_kernel(clone(cpu.pair_pass.__wrapped__, suffix, _overlap_pair=overlap_pair,
                                 _HISTORY=int(history), _GHOSTS=int(ghosts)))
