"""Column layout of the controller block ``(n_axes, NB)`` shared by both step paths.

Every controller keeps its inputs, all of its state, its packed gains and its nominal model
in one preallocated float64 array ``block = [inputs + state (NS) | gains (NG) | model (NP)]``,
so a step call passes one array and nothing else (each numba array argument costs its
unboxing: docs/design.md, "What the code's choices cost"). The public attributes (``y_in``, ``x2_hat``,
``alpha1``, ``u``, ...) are column views of it: writing the inputs and reading the results
allocates nothing and always shows the latest step.

The order groups what the pure-numpy step evaluates together (one numpy call on a
contiguous column range instead of one per column, see :mod:`ehs_rt.control.step_numpy`):
the innovation pairs; the inputs of the linear part of the step (``S_X1D_IN`` to ``S_X3M``:
predictor, reference look-ahead, law and xi, eq. 21-34) and its outputs (``S_GX2`` to
``S_R1D``), overlapping in the states they advance; the observer's inputs (``S_X1H`` to ``S_F2U``) starting with its
five estimates (eq. 11, 14); the spool step (``S_XV`` on, only with a second-order nominal
valve) is elementwise in both paths. The numba kernels index single columns and do not care.
"""

(S_HAVE_Y, S_HAVE_X3,                     # inputs: 1.0 = fresh sample, 0.0 = predict only
 S_Y_IN, S_X3_IN,                         # inputs: y [m], x3 [m/s^2] measured
 S_X1D_IN, S_X1DD_IN,                     # inputs: x1d [m], x1d' [m/s]; law inputs from here
 S_F2UP,                                  # valve term f2 xv [m/s^3] over [t_k, t_k + D) (predictor)
 S_X1H, S_X3H, S_X2H, S_XE1H, S_XE2H,     # observer estimates (eq. 11, 14); its inputs from here
 S_EY, S_E3O,                             # innovations y - x1^, x3 - x3^ (held without a sample)
 S_GX2, S_GX3,                            # drifts x3 + f1 + xe1^, f3 + xe2^ (eq. 11, 14); law outputs
 S_F2U,                                   # f2 xv [m/s^3] as the valve delivers it over the period (5)
 S_A1F, S_A2F,                            # command filter outputs (eq. 21)
 S_X1DD_PREV,                             # x1d' [m/s] of the previous step (reference look-ahead)
 S_XI1, S_XI2, S_XI3,                     # compensation (eq. 24, 28, 32)
 S_YM, S_X3M,                             # y and x3 as used at t_k (measured or predicted)
 S_X3P, S_X2P,                            # x3, x2 predicted to t_k + D (latency predictor)
 S_Q1, S_Q2,                              # -f1(x2p) - xe1^, -f3(x2p) - xe2^ (eq. 30, 34)
 S_E1, S_E2, S_E3,                        # errors (eq. 22)
 S_ALPHA1, S_ALPHA2, S_A1FD, S_A2FD,      # virtual controls and filter derivatives
 S_NUM,                                   # f2 alpha3 before the division (eq. 34)
 S_R1, S_R1D,                             # x1d, x1d' looked ahead to t_k + lookahead; law outputs to here
 S_OMEGA1, S_OMEGA2,                      # observer bandwidths w1, w2 (eq. 12)
 S_U, S_FIRST, S_T,                       # command (also the previous one), start flag, time
 S_INT, S_VF,                             # PID integrator and filtered velocity
 S_XV, S_XVD,                             # spool estimate xv^ [V], xv^' [V/s] at t_k (nominal lag)
 S_XVP,                                   # xv^ predicted to t_k + D [V]
 S_ALPHA3, S_A3F, S_A3FD,                 # desired spool position alpha3 = (34), filtered, derivative
 S_E4,                                    # spool error xv^(t_k + D) - alpha3f (step 4)
 S_TR,                                    # time since the last reset [s] (step 4's fade-in)
 S_HOLD) = range(55)                      # caller's flag: 1.0 = the valve holds the previous
NS = 55                                   # command this period (a skipped deadline)
#: The six inputs a caller writes before a step: columns 0 .. N_INPUTS - 1.
INPUTS = (S_Y_IN, S_X3_IN, S_X1D_IN, S_X1DD_IN, S_HAVE_Y, S_HAVE_X3)
N_INPUTS = 6
assert sorted(INPUTS) == list(range(N_INPUTS))

from ehs_rt.control.gains import NG  # noqa: E402
from ehs_rt.physics.params import NP  # noqa: E402

NB = NS + NG + NP
