"""What the loop needs of the objects it is given, and what a run gives back: the
:class:`Controller` and :class:`Sink` protocols, :class:`LoopResult`, :class:`ErrorMetrics`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ehs_rt.runtime.stats import LoopStats
from ehs_rt.runtime.supervisor import State

__all__ = ["Controller", "ErrorMetrics", "LoopResult", "Reference", "Sink"]


@runtime_checkable
class Controller(Protocol):
    """What the loop needs from a controller of :mod:`ehs_rt.control` (one axis used); the
    controllers of :func:`ehs_rt.control.make_controller` and the identification
    experiment's match it (tests/test_loop_contracts.py checks it structurally)."""

    u: np.ndarray
    x2_hat: np.ndarray
    xe1_hat: np.ndarray
    x3_hat: np.ndarray
    xe2_hat: np.ndarray
    e1: np.ndarray
    #: input columns the step reads (views, (n_axes,)): y [m], x3 [m/s^2], x1d [m],
    #: x1d' [m/s], have flags (1.0 / 0.0)
    y_in: np.ndarray
    x3_in: np.ndarray
    x1d_in: np.ndarray
    x1d_dot_in: np.ndarray
    have_y_in: np.ndarray
    have_x3_in: np.ndarray
    #: 1.0: the step sends no command (a skipped deadline): the valve keeps the last one
    hold_in: np.ndarray

    @property
    def t(self) -> float:
        """Schedule time [s] since the last reset."""
        ...

    def reset(self, y0: np.ndarray, x3_0: np.ndarray, t0: float = 0.0) -> None:
        """Bumpless start from measured y0 [m], x3_0 [m/s^2]; schedule time ``t0`` [s]."""
        ...

    def step_in_place(self) -> np.ndarray:
        """One period on the inputs written in place; returns u [V]."""
        ...


class Reference(Protocol):
    """A trajectory: x1d [m], x1d' [m/s] at control time t [s] since ACTIVE."""

    def evaluate(self, t: float) -> tuple[float, float]: ...

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


class Sink(Protocol):
    """Where each cycle's row goes (the recorder's ring, or an in-memory array)."""

    def append(self, row: np.ndarray) -> None: ...


@dataclass
class LoopResult:
    """What a finished run reports."""

    cycles: int               #: cycles run (= rows recorded)
    last_cycle: int           #: index k of the last cycle run
    state: State
    fault_count: int
    last_fault: int
    rejects: int
    stats: LoopStats
    elapsed_s: float          #: wall-clock time from t_0 to the end of the last cycle
    metrics: dict[str, Any]


class ErrorMetrics:
    """Running RMS / max of e1 in ACTIVE, overall and after ``after_s`` (O(1) per cycle)."""

    def __init__(self, after_s: float = 3.0) -> None:
        self.after_s = after_s
        self.n = 0
        self.sum2 = 0.0
        self.max_abs = 0.0
        self.n_after = 0
        self.sum2_after = 0.0
        self.max_abs_after = 0.0

    def add(self, t_active: float, e: float) -> None:
        a = abs(e)
        self.n += 1
        self.sum2 += e * e
        if a > self.max_abs:
            self.max_abs = a
        if t_active >= self.after_s:
            self.n_after += 1
            self.sum2_after += e * e
            if a > self.max_abs_after:
                self.max_abs_after = a

    def as_dict(self) -> dict[str, Any]:
        return {
            "rms": math.sqrt(self.sum2 / self.n) if self.n else None,
            "max_abs": self.max_abs if self.n else None,
            "rms_after_3s": math.sqrt(self.sum2_after / self.n_after) if self.n_after else None,
            "max_abs_after_3s": self.max_abs_after if self.n_after else None,
            "active_cycles": self.n,
        }
