"""Desired trajectories x1d(t) [m] with their exact derivatives x1d'(t) [m/s].

Built from a ``[trajectory]`` TOML table by :func:`make_reference`::

    [trajectory]
    kind = "sine"          # "case1" | "case2" | "sine" | "step" | "csv"
    amplitude = 0.05       # m
    frequency = 0.5        # Hz

``ref.evaluate(t)`` returns floats, ``ref.evaluate_into(t, out)`` writes ``out[0], out[1]``
(no allocation in a loop), ``ref.sample(times)`` returns two arrays (offline runs).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ehs_rt.config import ConfigError, from_table, param, validate

KINDS = ("case1", "case2", "sine", "step", "csv")


class Reference:
    """Base of all trajectories: subclasses implement :meth:`sample` on arrays."""

    kind = ""

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x1d [m] and x1d' [m/s] at the times ``t`` [s] (arrays)."""
        raise NotImplementedError

    def evaluate(self, t: float) -> tuple[float, float]:
        """x1d [m], x1d' [m/s] at time ``t`` [s]."""
        x, v = self.sample(np.asarray(t, dtype=float))
        return float(x), float(v)

    def evaluate_into(self, t: float, out: np.ndarray) -> None:
        """Write x1d into ``out[0]`` and x1d' into ``out[1]``."""
        out[0], out[1] = self.evaluate(t)


@dataclass(frozen=True)
class Case1(Reference):
    """Paper case 1: x1d = atan(sin(0.2 pi t)) (1 - exp(-0.5 t)) / 0.7854 [m]."""

    kind: str = param("case1", choices=("case1",))

    def sample(self, t):
        w = 0.2 * math.pi
        g, dg = np.arctan(np.sin(w * t)), w * np.cos(w * t) / (1.0 + np.sin(w * t) ** 2)
        h, dh = 1.0 - np.exp(-0.5 * t), 0.5 * np.exp(-0.5 * t)
        return g * h / 0.7854, (dg * h + g * dh) / 0.7854


@dataclass(frozen=True)
class Case2(Reference):
    """Paper case 2: x1d = 0.1 sin(pi t) (1 - exp(-2 t)) [m]."""

    kind: str = param("case2", choices=("case2",))

    def sample(self, t):
        s, c, e = np.sin(math.pi * t), np.cos(math.pi * t), np.exp(-2.0 * t)
        return 0.1 * s * (1.0 - e), 0.1 * (math.pi * c * (1.0 - e) + 2.0 * s * e)


@dataclass(frozen=True)
class Sine(Reference):
    """x1d = offset + amplitude sin(2 pi frequency t) (1 - exp(-t / ramp)); ramp 0: none."""

    kind: str = param("sine", choices=("sine",))
    amplitude: float = param(0.05, "m", ge=0, le=1.0)
    frequency: float = param(0.5, "Hz", ge=0, le=100.0)
    offset: float = param(0.0, "m", ge=-1.0, le=1.0)
    ramp: float = param(0.5, "s", ge=0)

    def __post_init__(self) -> None:
        validate(self, "trajectory")

    def sample(self, t):
        w = 2.0 * math.pi * self.frequency
        s, c = np.sin(w * t), np.cos(w * t)
        if self.ramp > 0.0:
            e = np.exp(-t / self.ramp)
            h, dh = 1.0 - e, e / self.ramp
        else:
            h, dh = np.ones_like(t), np.zeros_like(t)
        a = self.amplitude
        return self.offset + a * s * h, a * (w * c * h + s * dh)


@dataclass(frozen=True)
class Step(Reference):
    """A smoothed step: offset, then a quintic rise of ``amplitude`` over ``rise`` seconds
    starting at ``start`` (continuous velocity and acceleration)."""

    kind: str = param("step", choices=("step",))
    amplitude: float = param(0.01, "m", ge=-1.0, le=1.0)
    start: float = param(0.5, "s", ge=0)
    rise: float = param(0.2, "s", gt=0)
    offset: float = param(0.0, "m", ge=-1.0, le=1.0)

    def __post_init__(self) -> None:
        validate(self, "trajectory")

    def sample(self, t):
        r = np.clip((t - self.start) / self.rise, 0.0, 1.0)
        shape = r**3 * (10.0 - 15.0 * r + 6.0 * r**2)
        dshape = 30.0 * r**2 * (1.0 - r) ** 2 / self.rise
        return self.offset + self.amplitude * shape, self.amplitude * dshape


@dataclass(frozen=True)
class Csv(Reference):
    """A table from a CSV file: columns t [s], x1d [m] and optionally x1d' [m/s].

    Linear interpolation, held at the ends; without a third column x1d' is the numerical
    gradient. Lines starting with ``#`` and a non-numeric header line are skipped.
    """

    kind: str = param("csv", choices=("csv",))
    path: str = param("", doc="CSV file, relative to the config file's folder")

    def __post_init__(self) -> None:
        data = _read_csv(self.path)
        object.__setattr__(self, "_t", data[:, 0])
        object.__setattr__(self, "_x", data[:, 1])
        v = data[:, 2] if data.shape[1] > 2 else np.gradient(data[:, 1], data[:, 0])
        object.__setattr__(self, "_v", v)

    def sample(self, t):
        return np.interp(t, self._t, self._x), np.interp(t, self._t, self._v)  # type: ignore[attr-defined]


def _read_csv(path: str) -> np.ndarray:
    if not path:
        raise ConfigError("[trajectory] kind = 'csv' needs path = \"file.csv\" (columns t, x1d[, x1d_dot])")
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"[trajectory] path = {path!r}: file not found")
    lines = [ln for ln in p.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    rows = []
    for n, ln in enumerate(lines):
        try:
            rows.append([float(v) for v in ln.replace(";", ",").split(",")])
        except ValueError:
            if n == 0:
                continue  # header
            raise ConfigError(f"[trajectory] {path!r}: line {ln!r} is not numbers") from None
    if len(rows) < 2 or len({len(r) for r in rows}) != 1 or len(rows[0]) not in (2, 3):
        raise ConfigError(f"[trajectory] {path!r}: need >= 2 rows of 2 or 3 numbers (t, x1d[, x1d_dot])")
    data = np.array(rows)
    if not np.all(np.isfinite(data)) or np.any(np.diff(data[:, 0]) <= 0):
        raise ConfigError(f"[trajectory] {path!r}: times must be finite and strictly increasing")
    return data


_CLASSES: dict[str, type[Reference]] = {"case1": Case1, "case2": Case2, "sine": Sine,
                                        "step": Step, "csv": Csv}


def make_reference(table: Mapping[str, Any] | None, base_dir: str | Path | None = None) -> Reference:
    """A trajectory from a ``[trajectory]`` table (``kind`` plus that kind's keys).

    :param base_dir: folder relative ``path`` of a csv trajectory is resolved against.
    :raises ConfigError: unknown kind or key, bad value, unreadable CSV.
    """
    table = dict(table or {"kind": "case1"})
    kind = table.get("kind", "case1")
    if kind not in _CLASSES:
        raise ConfigError(f"[trajectory] kind = {kind!r} is invalid; valid: "
                          + ", ".join(repr(k) for k in KINDS))
    if kind == "csv" and base_dir is not None and "path" in table:
        p = Path(str(table["path"]))
        if not p.is_absolute():
            table["path"] = str(Path(base_dir) / p)
    return from_table(_CLASSES[kind], table, "trajectory")


def paper_reference(case: int) -> Reference:
    """The desired trajectory of the paper's case 1 or 2 (section 4)."""
    if case not in (1, 2):
        raise ConfigError(f"case = {case!r} is invalid; valid: 1, 2")
    return Case1() if case == 1 else Case2()
