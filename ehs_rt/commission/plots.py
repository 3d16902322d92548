"""Figures of the commissioning commands: the fit's measured vs model signals
(``identify --plot``) and the tuned vs the base gains' tracking error (``tune --plot``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ehs_rt.config import ConfigError

#: length of the zoomed window of the fit figure [s]
ZOOM_S = 0.1


def _figure_dir(out_dir: str | Path) -> Path:
    d = Path(out_dir)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--plot {str(d)!r}: cannot create ({exc.strerror})") from None
    return d


def _axes(rows: int):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(rows, 1, figsize=(10, 2.6 * rows), squeeze=False)
    return plt, fig, axes[:, 0]


def plot_fit(series: Mapping[str, np.ndarray], out_dir: str | Path) -> list[Path]:
    """``identify_fit.png`` (load pressure, position and spool, measured and model, the
    whole run) and ``identify_zoom.png`` (the same over the last 0.1 s)."""
    d = _figure_dir(out_dir)
    t = series["t"]
    off = int(series["spool_offset"][0])
    written = []
    for name, sl in (("identify_fit.png", slice(None)),
                     ("identify_zoom.png", slice(max(0, t.size - int(ZOOM_S / (t[1] - t[0]))), None))):
        plt, fig, ax = _axes(3)
        ax[0].plot(t[sl], series["pl"][sl] / 1e6, label="measured P_A - P_B")
        ax[0].plot(t[sl], series["pl_model"][sl] / 1e6, "--", label="model")
        ax[0].set_ylabel("load pressure [MPa]")
        ty = np.arange(series["y"].size) * (t[1] - t[0])
        ysl = slice(sl.start, None)
        ax[1].plot(ty[ysl], series["y"][ysl] * 1e3, label="measured y")
        ax[1].plot(ty[ysl], series["y_model"][ysl] * 1e3, "--", label="model")
        ax[1].set_ylabel("position [mm]")
        sp = series["spool"][sl]
        ok = np.isfinite(sp)
        ax[2].plot(t[sl], series["u"][: t.size][sl], lw=0.6, color="0.6", drawstyle="steps-post",
                   label="command u")
        shifted = np.roll(series["xv_model"], off)[sl]
        ax[2].plot(t[sl][ok], sp[ok], ".", ms=3, label="reported spool")
        ax[2].plot(t[sl], shifted, "--", label="model spool")
        ax[2].set_ylabel("spool [V]")
        ax[2].set_xlabel("time since ACTIVE [s]")
        for a in ax:
            a.grid(alpha=0.3)
            a.legend(loc="upper right", fontsize=8)
        fig.tight_layout()
        path = d / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def plot_tracking(runs: Sequence[tuple[str, int, np.ndarray, np.ndarray]],
                  out_dir: str | Path) -> list[Path]:
    """``tune_case1.png``, ``tune_case2.png``: e1 [um] of each ``(label, case, t, e1)``,
    one panel per label (a limit cycle would flatten the other's trace)."""
    d = _figure_dir(out_dir)
    written = []
    for case in sorted({r[1] for r in runs}):
        mine = [r for r in runs if r[1] == case]
        plt, fig, ax = _axes(len(mine))
        for a, (label, _, t, e1) in zip(ax, mine):
            a.plot(t, e1 * 1e6, lw=0.8)
            a.set_ylabel("e1 [um]")
            a.set_title(f"{label} gains, paper case {case} on the nominal model "
                        f"(RMS {np.sqrt(np.mean(e1 * e1)):.3e} m)", fontsize=9)
            a.grid(alpha=0.3)
        ax[-1].set_xlabel("t [s]")
        fig.tight_layout()
        path = d / f"tune_case{case}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written
