"""Layout helpers shared by the figures of ``ehs-rt plot`` and ``ehs-rt reproduce``: a
legend that never covers a curve, and a zoomed inset. Matplotlib axes in, nothing drawn
on the data; no matplotlib import here (the callers choose the backend)."""

from __future__ import annotations

from typing import Any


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
    import numpy as np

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
