"""PNG figures of simulation runs (matplotlib, Agg backend; no display needed).

Errors are drawn in um, legends right of the axes (never over a curve); the tracking
figures (the paper's Figs 4 and 12), where desired and true position are one line at the
scale of the stroke, carry a zoomed inset at the reference's peak, in um about the peak,
right of the axes under the legend."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import numpy as np  # noqa: E402

from ehs_rt.plotstyle import legend_outside, zoom_inset  # noqa: E402
from ehs_rt.sim.run import SimResult  # noqa: E402

#: um per m (errors are plotted in um)
UM = 1e6
#: half width [s] of the tracking inset around the reference's peak
PEAK_HALF_WIDTH_S = 0.005


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")  # (an inset right of the axes)
    plt.close(fig)
    return path


def plot_tracking(res: SimResult, path: str | Path) -> Path:
    """Desired and true position of one run (the paper's Figs 4 and 12), with an inset
    of +-5 ms around the reference's highest point after the first second."""
    fig, ax = plt.subplots(figsize=(10, 3.5))
    ax.plot(res.t, res.x1d, label="x1d (desired)")
    ax.plot(res.t, res.channel("x1"), "--", label="x1 (true)")
    ax.set(xlabel="t [s]", ylabel="position [m]", title=f"{res.controller}, case {res.case}: tracking")
    later = res.t >= min(1.0, 0.5 * res.t[-1])
    if later.any():
        i = int(np.argmax(res.x1d[later]))
        t_peak, x_peak = float(res.t[later][i]), float(res.x1d[later][i])
        inset = zoom_inset(ax, t_peak - PEAK_HALF_WIDTH_S, t_peak + PEAK_HALF_WIDTH_S,
                           y_offset=x_peak, y_scale=UM)
        inset.set_title(f"+-5 ms at the peak (t = {t_peak:.2f} s):\nposition - "
                        f"{x_peak:.4f} m [um]", fontsize=7)
    legend_outside(ax)
    return _save(fig, Path(path))


def plot_run(res: SimResult, out_dir: str | Path, prefix: str = "") -> list[Path]:
    """Tracking, e1, estimates against true states (x2, xe1, x3, xe2) and u of one run."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pre = prefix or f"case{res.case}_{res.controller}_"
    t = res.t
    files = [plot_tracking(res, out / f"{pre}tracking.png")]
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(t, res.e1 * UM)
    ax.set(xlabel="t [s]", ylabel="e1 = x1 - x1d [um]",
           title=f"{res.controller}, case {res.case}: tracking error (RMS "
                 f"{res.metrics['rms'] * UM:.3g} um)")
    files.append(_save(fig, out / f"{pre}e1.png"))
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for ax, (true, est, label) in zip(axes, (("x2", "x2_hat", "x2 [m/s]"),
                                             ("xe1", "xe1_hat", "xe1 [m/s^2]"),
                                             ("x3", "x3_hat", "x3 [m/s^2]"),
                                             ("xe2", "xe2_hat", "xe2 [m/s^3]"))):
        ax.plot(t, res.channel(true), label="true")
        ax.plot(t, res.channel(est), "--", label="estimate")
        ax.set_ylabel(label)
        legend_outside(ax)
    axes[0].set_title(f"{res.controller}, case {res.case}: observer estimates")
    axes[-1].set_xlabel("t [s]")
    files.append(_save(fig, out / f"{pre}estimates.png"))
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(t, res.channel("u"), label="u (command)")
    ax.plot(t, res.channel("xv"), "--", label="xv (spool)")
    ax.set(xlabel="t [s]", ylabel="u, xv [V]",
           title=f"{res.controller}, case {res.case}: control input and spool position")
    ax.legend(loc="upper right")
    files.append(_save(fig, out / f"{pre}u.png"))
    return files


def plot_e1_comparison(runs: Sequence[SimResult], path: str | Path) -> Path:
    """e1 [um] of several controllers on one case (the paper's Figs 11 and 17)."""
    fig, ax = plt.subplots(figsize=(9, 3.8))
    for res in runs:
        ax.plot(res.t, res.e1 * UM, label=f"{res.controller} (RMS {res.metrics['rms'] * UM:.3g} um)",
                lw=0.8)
    ax.set(xlabel="t [s]", ylabel="e1 [um]", title=f"case {runs[0].case}: tracking error")
    legend_outside(ax)
    return _save(fig, Path(path))


def plot_gains(runs: Sequence[SimResult], path: str | Path) -> Path:
    """Observer bandwidths w1(t), w2(t) of the AESO (the paper's Fig. 18)."""
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for res in runs:
        ax.plot(res.t, res.channel("omega1"), label=f"w1, case {res.case}")
        ax.plot(res.t, res.channel("omega2"), "--", label=f"w2, case {res.case}")
    ax.set(xlabel="t [s]", ylabel="bandwidth [rad/s]", title="time-varying AESO gains (eq. 12)")
    legend_outside(ax)
    return _save(fig, Path(path))


def plot_signals(res: SimResult, names: Sequence[tuple[str, str]], ylabel: str, title: str,
                 path: str | Path) -> Path:
    """Recorded channels of one run on one axes, e.g. [("x2", "true"), ("x2_hat", "AESO")]."""
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for i, (name, label) in enumerate(names):
        ax.plot(res.t, res.channel(name), "-" if i == 0 else "--", label=label)
    ax.set(xlabel="t [s]", ylabel=ylabel, title=title)
    legend_outside(ax)
    return _save(fig, Path(path))
