"""PNG figures of simulation runs (matplotlib, Agg backend; no display needed)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ehs_rt.sim.run import SimResult  # noqa: E402


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_tracking(res: SimResult, path: str | Path) -> Path:
    """Desired and true position of one run (the paper's Figs 4 and 12)."""
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(res.t, res.x1d, label="x1d (desired)")
    ax.plot(res.t, res.channel("x1"), "--", label="x1 (true)")
    ax.set(xlabel="t [s]", ylabel="position [m]", title=f"{res.controller}, case {res.case}: tracking")
    ax.legend()
    return _save(fig, Path(path))


def plot_run(res: SimResult, out_dir: str | Path, prefix: str = "") -> list[Path]:
    """Tracking, e1, estimates against true states (x2, xe1, x3, xe2) and u of one run."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pre = prefix or f"case{res.case}_{res.controller}_"
    t = res.t
    files = [plot_tracking(res, out / f"{pre}tracking.png")]
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(t, res.e1)
    ax.set(xlabel="t [s]", ylabel="e1 = x1 - x1d [m]",
           title=f"{res.controller}, case {res.case}: tracking error (RMS {res.metrics['rms']:.3e} m)")
    files.append(_save(fig, out / f"{pre}e1.png"))
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for ax, (true, est, label) in zip(axes, (("x2", "x2_hat", "x2 [m/s]"),
                                             ("xe1", "xe1_hat", "xe1 [m/s^2]"),
                                             ("x3", "x3_hat", "x3 [m/s^2]"),
                                             ("xe2", "xe2_hat", "xe2 [m/s^3]"))):
        ax.plot(t, res.channel(true), label="true")
        ax.plot(t, res.channel(est), "--", label="estimate")
        ax.set_ylabel(label)
        ax.legend(loc="upper right")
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
    """e1 of several controllers on one case (the paper's Figs 11 and 17)."""
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for res in runs:
        ax.plot(res.t, res.e1, label=f"{res.controller} (RMS {res.metrics['rms']:.2e} m)", lw=0.8)
    ax.set(xlabel="t [s]", ylabel="e1 [m]", title=f"case {runs[0].case}: tracking error")
    ax.legend()
    return _save(fig, Path(path))


def plot_gains(runs: Sequence[SimResult], path: str | Path) -> Path:
    """Observer bandwidths w1(t), w2(t) of the AESO (the paper's Fig. 18)."""
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for res in runs:
        ax.plot(res.t, res.channel("omega1"), label=f"w1, case {res.case}")
        ax.plot(res.t, res.channel("omega2"), "--", label=f"w2, case {res.case}")
    ax.set(xlabel="t [s]", ylabel="bandwidth [rad/s]", title="time-varying AESO gains (eq. 12)")
    ax.legend()
    return _save(fig, Path(path))


def plot_latency(table: dict[int, list[tuple[float, float]]], path: str | Path) -> Path:
    """RMS of e1 against latency, one line per case."""
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for case, rows in table.items():
        ax.semilogy([d * 1e3 for d, _ in rows], [r for _, r in rows], "o-", label=f"case {case}")
    ax.set(xlabel="latency [ms]", ylabel="RMS e1 [m]", title="latency robustness")
    ax.legend()
    return _save(fig, Path(path))


def plot_signals(res: SimResult, names: Sequence[tuple[str, str]], ylabel: str, title: str,
                 path: str | Path) -> Path:
    """Recorded channels of one run on one axes, e.g. [("x2", "true"), ("x2_hat", "AESO")]."""
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for i, (name, label) in enumerate(names):
        ax.plot(res.t, res.channel(name), "-" if i == 0 else "--", label=label)
    ax.set(xlabel="t [s]", ylabel=ylabel, title=title)
    ax.legend()
    return _save(fig, Path(path))
