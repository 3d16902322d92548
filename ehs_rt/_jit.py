"""numba, when it is there; plain Python otherwise (said once, at import).

Kernels are written as explicit loops over axes with scalar arithmetic, which numba
compiles to allocation-free machine code. Without numba the same functions run as plain
Python (correct, slower); ``ehs_rt.control`` then selects its pure-numpy step instead.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from typing import Any

log = logging.getLogger("ehs_rt")

try:
    if os.environ.get("EHS_RT_DISABLE_NUMBA"):
        raise ImportError("disabled by EHS_RT_DISABLE_NUMBA")
    import numba as _numba

    HAVE_NUMBA = True
    NUMBA_ERROR = ""
except ImportError as exc:  # pragma: no cover - exercised in a subprocess test
    _numba = None  # type: ignore[assignment]
    HAVE_NUMBA = False
    NUMBA_ERROR = str(exc)
    log.warning("numba not available (%s): using the pure-numpy/Python path", exc)


def njit(fn: Callable[..., Any] | None = None, *, nogil: bool = False) -> Any:
    """``numba.njit(cache=True, error_model="numpy")`` or the function itself without numba.

    ``@njit(nogil=True)`` releases the GIL for the whole call (the kernels it calls run
    inside it): threads then run such kernels in parallel (the batched simulation).

    ``error_model="numpy"``: a float division by zero gives inf/nan as in numpy instead of
    a check and a ZeroDivisionError on every division (the kernels guard their divisors;
    the supervisor catches non-finite values). It makes the many-axis step markedly faster
    with bit-identical results (the figures: docs/control.md, "Performance"). No fastmath:
    results stay IEEE-exact.

    The plain function stays reachable as ``kernel.py_func`` in both cases.
    """
    if fn is None:
        return lambda f: njit(f, nogil=nogil)
    if HAVE_NUMBA:
        return _numba.njit(cache=True, error_model="numpy", nogil=nogil)(fn)
    fn.py_func = fn  # type: ignore[attr-defined]
    return fn
