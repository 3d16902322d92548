"""The part of a recording the fit may use: what crossed the bus during one ACTIVE run.

A recording is the loop's columns (:data:`ehs_rt.runtime.loop.COLUMNS`: ``ehs-rt run
--record``, ``ehs-rt identify``). The fit needs ``t``, ``y``, ``p_a``, ``p_b`` and ``u``;
it uses ``state`` (the longest ACTIVE run), ``have_y``/``have_p`` (cycles without a fresh
sample carry no weight) and ``spool_pct`` (the position the valve reported, 100 Hz) when
they are there.

The period is the median step of ``t``; a step over :data:`GAP_PERIODS` periods is a gap
(rows the recorder lost, or a stalled loop): the fit then uses the longest gap-free
stretch of the run and says so, or refuses when that stretch is too short. A NaN or an
infinite value in a needed column of the run is refused, naming the column and the row.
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
#: a step of t longer than this many periods is a gap
GAP_PERIODS = 1.5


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
    rows: tuple[int, int] = (0, 0)     #: the recording's rows fitted, [first, last]
    gaps: int = 0                      #: gaps in the ACTIVE run (the stretch fitted has none)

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
    _check_finite(data, run, source)
    t = np.asarray(data["t"], float)[run]
    if t.size < 3:
        raise ConfigError(f"{source}: no ACTIVE run to fit (the controller never controlled "
                          f"the axis in this recording)")
    step = np.diff(t)
    back = np.flatnonzero(step <= 0.0)
    if back.size:
        raise ConfigError(f"{source}: column t does not increase at row {run.start + back[0] + 1} "
                          f"({t[back[0]]!r} then {t[back[0] + 1]!r}); cannot find the period")
    T = float(np.median(step))
    gap = np.flatnonzero(step > GAP_PERIODS * T)
    if gap.size:
        cuts = np.concatenate(([0], gap + 1, [t.size]))
        q = int(np.argmax(np.diff(cuts)))
        a, b = int(cuts[q]), int(cuts[q + 1])
        if (b - a) * T < MIN_DURATION_S:
            raise ConfigError(
                f"{source}: the ACTIVE run has {gap.size} gap(s) in column t (steps over "
                f"{GAP_PERIODS:g} periods of {T * 1e3:.3g} ms, the longest "
                f"{float(step.max()) * 1e3:.3g} ms); its longest stretch without one is "
                f"{(b - a) * T:.3f} s, the fit needs at least {MIN_DURATION_S:g} s")
        run = slice(run.start + a, run.start + b)
        t = t[a:b]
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
                   np.asarray(data["u"], float)[run], spool, ok, source,
                   (run.start, run.stop - 1), int(gap.size))


def _check_finite(data: Mapping[str, np.ndarray], run: slice, source: str) -> None:
    """Refuse a NaN or an infinite value in a needed column of the run (naming the first)."""
    for col in REQUIRED:
        x = np.asarray(data[col], float)[run]
        bad = np.flatnonzero(~np.isfinite(x))
        if bad.size:
            raise ConfigError(f"{source}: column {col} is {float(x[bad[0]])!r} at row "
                              f"{run.start + bad[0]} ({bad.size} such row(s) in the ACTIVE "
                              f"run); the fit needs finite values (repair or cut the recording)")
