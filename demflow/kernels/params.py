"""Indices of the contact parameters that every kernel reads: ``prm`` (floats) and ``opt``
(integer options), one array each so that no signature changes when a law gains a
parameter."""

# prm: float parameters
# P_DT: the time step (s); P_DAMP_N, P_DAMP_T: the linear law's damping per unit effective
# mass (1/s)
P_KN, P_KT, P_BETA, P_MU, P_MUR, P_DT, P_DAMP_N, P_DAMP_T = range(8)
# opt: integer options
O_LAW, O_CLIP, O_DAMP, O_HISTORY, O_UPDATE, O_CAP_TOTAL = range(6)
