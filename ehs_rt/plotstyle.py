"""Layout helpers shared by the figures of ``ehs-rt plot``, ``ehs-rt reproduce`` and the
benches: a legend that never covers a curve, a zoomed inset, a latency histogram panel.
Matplotlib axes in; no pyplot import here (the callers choose the backend)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np


def legend_outside(ax: Any, fontsize: float = 8) -> None:
    """The legend right of the axes, top-aligned: clear of every curve whatever they do
    (the figure's tight layout makes room for it). Nothing if no artist has a label."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                  borderaxespad=0.0, fontsize=fontsize, frameon=False)


def zoom_inset(ax: Any, x0: float, x1: float, y_offset: float = 0.0, y_scale: float = 1.0,
               bounds: tuple[float, float, float, float] = (1.03, 0.0, 0.3, 0.55)) -> Any:
    """An inset with the axes' lines between x0 and x1, drawn as (y - y_offset) y_scale
    with its y range fitted to them; ``bounds`` in axes fractions, by default right of
    the axes under the legend (:func:`legend_outside`), so it covers no curve. The zoomed
    time span is shaded on the main axes. Save with ``bbox_inches="tight"``."""
    inset = ax.inset_axes(bounds)
    lo, hi = np.inf, -np.inf
    for line in ax.get_lines():
        x, y = (np.asarray(v, float) for v in line.get_data())
        sel = (x >= x0) & (x <= x1) & np.isfinite(y)
        if not sel.any():
            continue
        yy = (y[sel] - y_offset) * y_scale
        inset.plot(x[sel], yy, color=line.get_color(), ls=line.get_linestyle(),
                   lw=line.get_linewidth())
        lo, hi = min(lo, float(yy.min())), max(hi, float(yy.max()))
    if np.isfinite(lo) and hi > lo:
        pad = 0.08 * (hi - lo)
        inset.set_ylim(lo - pad, hi + pad)
    inset.set_xlim(x0, x1)
    inset.ticklabel_format(useOffset=False)
    inset.tick_params(labelsize=7)
    inset.grid(alpha=0.3)
    ax.axvspan(x0, x1, color="0.6", alpha=0.5, lw=1.0, zorder=0)  # where the inset looks
    return inset


def rebin_log(edges: np.ndarray, counts: np.ndarray, per_decade: int = 25,
              lo: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Fine bins merged into display bins at least 1/per_decade of a decade wide (for a
    log axis); a source bin is never split, so no display bin is empty by construction."""
    edges = np.asarray(edges, float)
    counts = np.asarray(counts, float)
    nz = np.flatnonzero(counts > 0)
    if nz.size == 0:
        return np.array([lo, lo * 10]), np.zeros(1)
    a, b = int(nz[0]), int(nz[-1]) + 1
    left = np.maximum(edges[a:b], lo)
    group = np.floor(np.log10(left / lo) * per_decade).astype(np.int64)
    starts = np.flatnonzero(np.r_[True, np.diff(group) != 0])
    out_edges = np.r_[left[starts], max(edges[b], left[-1] * 1.0001)]
    if out_edges[0] >= out_edges[1]:
        out_edges[0] = out_edges[1] / 2
    return out_edges, np.add.reduceat(counts[a:b], starts)


def hist_panel(ax, edges: np.ndarray, counts: np.ndarray, label: str, color: str = "tab:blue",
               marks: Mapping[str, float | None] | None = None, log_x: bool | None = None,
               text_y: float = 0.95) -> None:
    """One latency histogram: counts per bin (log counts), percentile marks [us] as dotted
    lines and a text box. ``log_x`` None: log when the tail is long (max > 20 p50); a log
    axis shows the counts summed into 25 bins a decade."""
    from matplotlib.ticker import FuncFormatter

    edges = np.asarray(edges, float)
    counts = np.asarray(counts, float)
    marks = {k: v for k, v in (marks or {}).items() if v is not None and np.isfinite(v)}
    nz = np.flatnonzero(counts > 0)
    if log_x is None and nz.size:
        p50 = marks.get("p50", edges[nz[0] + 1])
        log_x = bool(edges[nz[-1] + 1] > 20 * max(p50, 1e-3))
    if log_x:
        edges, counts = rebin_log(edges, counts)
        nz = np.flatnonzero(counts > 0)
    if nz.size:
        first, last = int(nz[0]), int(nz[-1]) + 1
        ax.stairs(counts[first:last], edges[first:last + 1], color=color, label=label,
                  lw=1.2, baseline=0.5)
        lo, hi = ax.get_ylim() if ax.has_data() and ax.get_yscale() == "log" else (0.5, 1.0)
        ax.set_ylim(0.5, max(hi, float(counts.max()) * 2.0))
    for v in marks.values():
        if v > 0 or not log_x:
            ax.axvline(v, color=color, ls=":", lw=0.9, alpha=0.9)
    if marks:
        txt = "  ".join(f"{k} {v:.3g}" for k, v in marks.items()) + " us"
        ax.text(0.99, text_y, txt, transform=ax.transAxes, ha="right", va="top", fontsize=8,
                color=color, bbox={"facecolor": "white", "alpha": 0.8, "lw": 0})
    if log_x:
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
