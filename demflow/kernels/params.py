"""Indices of the contact parameters that every kernel reads: ``prm`` (floats) and ``opt``
(integer options), one array each so that no signature changes when a law gains a
parameter."""

# prm: float parameters
P_KN, P_KT, P_BETA, P_MU, P_MUR, P_DT = range(6)
# opt: integer options
O_LAW, O_CLIP, O_DAMP, O_HISTORY, O_UPDATE, O_CAP_TOTAL = range(6)
