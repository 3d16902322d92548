"""Column layout of the controller block ``(n_axes, NB)`` shared by both step paths.

Every controller keeps all of its state, its packed gains and its nominal model in one
preallocated float64 array ``block = [state (NS) | gains (NG) | model params (NP)]``, so a
step call passes one array for all of them (each numba array argument costs ~0.1 us to
unbox). The public attributes (``x2_hat``, ``alpha1``, ``u``, ...) are column views of it:
reading them allocates nothing and always shows the latest step.
"""

(S_X1H, S_X2H, S_XE1H, S_X3H, S_XE2H,       # observer estimates (eq. 11, 14)
 S_A1F, S_A2F,                              # command filter outputs (eq. 21)
 S_XI1, S_XI2, S_XI3,                       # compensation (eq. 24, 28, 32)
 S_ALPHA1, S_ALPHA2, S_A1FD, S_A2FD,        # virtual controls and filter derivatives
 S_E1, S_E2, S_E3,                          # errors (eq. 22)
 S_OMEGA1, S_OMEGA2,                        # observer bandwidths w1, w2 (eq. 12)
 S_YPREV, S_UPREV, S_U, S_FIRST, S_T,       # last sample, last command, start flag, time
 S_INT, S_VF) = range(26)                   # PID integrator and filtered velocity
NS = 26

from ehs_rt.control.gains import NG  # noqa: E402
from ehs_rt.physics.params import NP  # noqa: E402

NB = NS + NG + NP
