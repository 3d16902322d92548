"""The part of a recording the fit may use: what crossed the bus during one ACTIVE run.

A recording is the loop's columns (:data:`ehs_rt.runtime.loop.COLUMNS`: ``ehs-rt run
--record``, ``ehs-rt identify``). The fit needs ``t``, ``y``, ``p_a``, ``p_b`` and ``u``;
it uses ``state`` (the longest ACTIVE run), ``have_y``/``have_p`` (cycles without a fresh
sample carry no weight) and ``spool_pct`` (the position the valve reported, 100 Hz) when
they are there.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ehs_rt.config import ConfigError

#: columns the fit cannot do without
REQUIRED = ("t", "y", "p_a", "p_b", "u")
#: the supervisor's ACTIVE state in the ``state`` column
ACTIVE = 2
#: shortest ACTIVE run the fit accepts [s]
MIN_DURATION_S = 1.0


@dataclass(frozen=True)
class Samples:
    """One ACTIVE run at the sample times t_k = t0 + k T.

    ``y`` [m], ``pl`` = P_A - P_B [Pa], ``u`` the command of cycle k [V], ``spool`` the
    reported spool [V] at the rows a new Valve_Status arrived (NaN elsewhere), ``ok`` 1.0
    where both samples of the cycle were fresh.
    """

    T: float
    t: np.ndarray
    y: np.ndarray
    pl: np.ndarray
    u: np.ndarray
    spool: np.ndarray
    ok: np.ndarray
    source: str

    @property
    def n(self) -> int:
        return self.t.size

    @property
    def duration_s(self) -> float:
        return self.n * self.T


def _longest_run(mask: np.ndarray) -> slice:
    """The longest run of True in ``mask`` (an empty slice when there is none)."""
    best, start, best_len = slice(0, 0), None, 0
    for i, m in enumerate(np.append(mask, False)):
        if m and start is None:
            start = i
        elif not m and start is not None:
            if i - start > best_len:
                best, best_len = slice(start, i), i - start
            start = None
    return best


def samples_from_recording(data: Mapping[str, np.ndarray], u_max: float,
                           source: str = "recording") -> Samples:
    """The longest ACTIVE run of a recording's columns.

    :param u_max: the valve's rated input [V] (100 % spool = u_max).
    :raises ConfigError: a needed column is missing, or the run is shorter than
        :data:`MIN_DURATION_S` or has no usable period.
    """
    missing = [c for c in REQUIRED if c not in data]
    if missing:
        raise ConfigError(f"{source}: the fit needs the columns {', '.join(REQUIRED)}; "
                          f"missing: {', '.join(missing)} (record with ehs-rt run --record "
                          f"or ehs-rt identify --record)")
    n = len(data["t"])
    state = data.get("state")
    active = np.ones(n, bool) if state is None else np.asarray(state) == ACTIVE
    run = _longest_run(active)
    t = np.asarray(data["t"], float)[run]
    if t.size < 3:
        raise ConfigError(f"{source}: no ACTIVE run to fit (the controller never controlled "
                          f"the axis in this recording)")
    T = float(np.median(np.diff(t)))
    if not T > 0:
        raise ConfigError(f"{source}: column t does not increase; cannot find the period")
    if t.size * T < MIN_DURATION_S:
        raise ConfigError(f"{source}: the longest ACTIVE run is {t.size * T:.3f} s; the fit "
                          f"needs at least {MIN_DURATION_S:g} s")
    ok = np.ones(t.size)
    for flag in ("have_y", "have_p"):
        if flag in data:
            ok = ok * (np.asarray(data[flag], float)[run] != 0.0)
    spool = np.full(t.size, np.nan)
    if "spool_pct" in data:
        sp = np.asarray(data["spool_pct"], float)[run]
        new = np.isfinite(sp) & np.append(True, sp[1:] != sp[:-1])
        spool[new] = sp[new] * u_max / 100.0
    pl = np.asarray(data["p_a"], float)[run] - np.asarray(data["p_b"], float)[run]
    return Samples(T, t - t[0], np.asarray(data["y"], float)[run], pl,
                   np.asarray(data["u"], float)[run], spool, ok, source)
