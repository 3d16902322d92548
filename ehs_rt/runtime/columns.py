"""The loop's recorded row: one per cycle, its columns by name.

The cycle writes the row through the index constants below (``row[COL_U] = u``): each
is looked up by its column's name once, at import, so a renamed or reordered column
cannot shift a value into the wrong one, and the cycle pays a constant's cost, not a
name look-up's.
"""

from __future__ import annotations

#: columns of every recorded cycle, in order (units: s, m, m/s, m/s^2, Pa, V, us)
COLUMNS = (
    "t",            # control time k T [s] since the loop started (cycles run x T with
                    # reference_time = "cycle")
    "k",            # cycle index
    "state",        # supervisor State
    "fault",        # latched Fault (0 = NONE)
    "x1d",          # reference position [m]
    "x1d_dot",      # reference velocity [m/s]
    "y",            # measured position [m] (last valid)
    "x3",           # measured A P_L / m [m/s^2] (last valid)
    "p_a",          # chamber pressure A [Pa]
    "p_b",          # chamber pressure B [Pa]
    "have_y",       # 1 if LVDT(k) was valid this cycle
    "have_p",       # 1 if Pressure(k) was valid this cycle
    "x2_hat",       # velocity estimate [m/s]
    "xe1_hat",      # mismatched disturbance estimate [m/s^2]
    "x3_hat",       # x3 estimate [m/s^2]
    "xe2_hat",      # matched disturbance estimate [m/s^3]
    "e1",           # y - x1d [m]
    "u",            # commanded valve input [V] (0 unless ACTIVE)
    "control_word",  # Valve_Command control word sent
    "wake_late_us",
    "rx_wait_us",
    "compute_us",
    "s2c_us",
    "cycle_us",
    "rejects",      # frames rejected by the validator since start
    "overruns",     # overrun events since start
    "spool_pct",    # spool position the valve last reported (Valve_Status SpoolActual,
                    # 100 Hz) [% of rated stroke, 100 % = 10 V]; NaN before the first
)

#: column index by name
COLUMN_INDEX = {name: i for i, name in enumerate(COLUMNS)}

(COL_T, COL_K, COL_STATE, COL_FAULT, COL_X1D, COL_X1D_DOT, COL_Y, COL_X3, COL_P_A, COL_P_B,
 COL_HAVE_Y, COL_HAVE_P, COL_X2_HAT, COL_XE1_HAT, COL_X3_HAT, COL_XE2_HAT, COL_E1, COL_U,
 COL_CONTROL_WORD, COL_WAKE_LATE_US, COL_RX_WAIT_US, COL_COMPUTE_US, COL_S2C_US,
 COL_CYCLE_US, COL_REJECTS, COL_OVERRUNS, COL_SPOOL_PCT) = (COLUMN_INDEX[name] for name in (
    "t", "k", "state", "fault", "x1d", "x1d_dot", "y", "x3", "p_a", "p_b",
    "have_y", "have_p", "x2_hat", "xe1_hat", "x3_hat", "xe2_hat", "e1", "u",
    "control_word", "wake_late_us", "rx_wait_us", "compute_us", "s2c_us",
    "cycle_us", "rejects", "overruns", "spool_pct"))
