"""``ehs-rt plot``: recordings into PNGs, missing columns skipped, bad files exit 2."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

from ehs_rt.cli import plot as plot_cli
from ehs_rt.runtime.recorder import Recorder, RecordingError

ALL = ("t", "k", "state", "fault", "x1d", "y", "x1", "x2", "x2_hat", "xe1_hat", "x3",
       "x3_hat", "xe2_hat", "e1", "u", "wake_late_us", "rx_wait_us", "compute_us", "s2c_us",
       "cycle_us", "rejects", "overruns")
FIGURES = {"tracking.png", "e1.png", "estimates.png", "u.png", "timing.png", "state.png"}


def recording(path: Path | None, columns=ALL, n: int = 3000) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    t = np.arange(n) * 1e-3
    state = np.where(t < 0.05, 1, 2).astype(float)
    state[t > 2.5] = 3
    x1d = 0.1 * np.sin(np.pi * t) * (state >= 2)
    x1 = x1d + 2e-6 * rng.standard_normal(n)
    d = {"t": t, "k": np.arange(n, dtype=float), "state": state,
         "fault": np.where(state == 3, 1.0, 0.0), "x1d": x1d, "y": x1 + 1e-7, "x1": x1,
         "x2": np.gradient(x1, t), "x2_hat": np.gradient(x1d, t), "xe1_hat": np.sin(2 * t),
         "x3": np.cos(t), "x3_hat": np.cos(t), "xe2_hat": -np.cos(t), "e1": x1 + 1e-7 - x1d,
         "u": np.clip(12 * np.sin(3 * t), -10, 10), "wake_late_us": rng.exponential(3, n),
         "rx_wait_us": 200 + rng.exponential(20, n), "compute_us": 30 + rng.exponential(5, n),
         "s2c_us": 250 + rng.exponential(25, n), "cycle_us": 300 + rng.exponential(30, n),
         "rejects": np.zeros(n), "overruns": (t > 1.0).astype(float)}
    d = {c: d[c] for c in columns}
    if path is not None:
        rec = Recorder(path, columns, capacity=n + 1)
        for i in range(n):
            rec.append(np.array([d[c][i] for c in columns]))
        rec.close()
    return d


def run_plot(capsys, *argv: str) -> tuple[int, str, str]:
    from ehs_rt.cli import main

    code = main(["plot", *argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.slow
def test_full_recording_gives_every_figure(tmp_path: Path, capsys) -> None:
    path = tmp_path / "run.npz"
    recording(path)
    code, out, err = run_plot(capsys, str(path), "--out", str(tmp_path / "figs"))
    assert code == 0, err
    written = {p.name for p in (tmp_path / "figs").glob("*.png")}
    assert written == FIGURES
    for name in FIGURES:
        png = (tmp_path / "figs" / name).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 15_000
    assert "skipped" not in out


def test_csv_recording_and_default_output_folder(tmp_path: Path, capsys) -> None:
    path = tmp_path / "demo.csv"
    recording(path, columns=("t", "x1d", "y", "u"), n=500)
    code, out, _ = run_plot(capsys, str(path))
    assert code == 0
    assert {p.name for p in (tmp_path / "demo_plots").glob("*.png")} == \
        {"tracking.png", "e1.png", "u.png"}
    assert str(tmp_path / "demo_plots" / "tracking.png") in out
    assert out.count("skipped") == 3


def test_missing_columns_are_skipped_with_a_note(tmp_path: Path) -> None:
    d = recording(None, columns=("t", "x1d", "y", "cycle_us"), n=400)
    written, skipped = plot_cli.plot_recording(d, tmp_path)
    assert {p.name for p in written} == {"tracking.png", "e1.png", "timing.png"}
    assert sorted(s.split(":")[0] for s in skipped) == ["estimates.png", "state.png", "u.png"]
    assert any("no u column" in s for s in skipped)


def test_timing_only_recording(tmp_path: Path) -> None:
    d = recording(None, columns=("t", "wake_late_us"), n=200)
    written, skipped = plot_cli.plot_recording(d, tmp_path)
    assert [p.name for p in written] == ["timing.png"] and len(skipped) == 5


@pytest.mark.parametrize(("content", "name", "message"), [
    (None, "missing.npz", "not found"),
    (b"garbage", "bad.npz", "is not an .npz archive"),
    (b"PK\x03\x04 cut short", "cut.npz", "not a valid .npz recording"),
    (b"t,y\n1,zz\n", "bad.csv", "not numeric CSV"),
    (b"y,u\n1,2\n", "no_t.csv", "no 't' column"),
    (b"t,y\n", "empty.csv", "no rows"),
    (b"x", "notes.txt", "unknown format '.txt'"),
])
def test_bad_files_exit_2_with_one_line(tmp_path: Path, capsys, content, name, message) -> None:
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    code, out, err = run_plot(capsys, str(path))
    assert code == 2
    assert err.startswith("ehs-rt plot: error: ") and message in err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_plot_recording_rejects_ragged_columns(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="differ in length: y"):
        plot_cli.plot_recording({"t": np.zeros(3), "y": np.zeros(2)}, tmp_path)


def test_help_has_examples() -> None:
    p = argparse.ArgumentParser()
    sub = p.add_subparsers()
    plot_cli.add_parser(sub)
    text = sub.choices["plot"].format_help()
    assert "ehs-rt plot run.npz" in text and "--out" in text


def test_u_figure_draws_the_spool_position_the_valve_reported(tmp_path):
    """``spool_pct`` (Valve_Status, 100 Hz, NaN before the first report) goes into u.png
    with the command; a recording without it still plots."""
    cols = ("t", "state", "u")
    d = recording(None, cols)
    spool = np.full(d["t"].size, np.nan)
    spool[20::10] = 10.0 * d["u"][19:-1:10]  # % of the rated stroke: 10 % per volt
    spool = np.array([spool[i] if np.isfinite(spool[i]) else spool[max(i - (i - 20) % 10, 0)]
                      for i in range(spool.size)])
    with_spool, _ = plot_cli.plot_recording({**d, "spool_pct": spool}, tmp_path / "a")
    without, _ = plot_cli.plot_recording(d, tmp_path / "b")
    a = next(p for p in with_spool if p.name == "u.png").read_bytes()
    b = next(p for p in without if p.name == "u.png").read_bytes()
    assert a != b


def _read_only(folder: Path) -> str:
    """Make ``folder`` unwritable for this process; how, or '' when it cannot be done."""
    import os
    import subprocess

    if os.geteuid() != 0:
        folder.chmod(0o555)
        return "chmod"
    # root writes through any mode: the immutable attribute stops root too (ext4, xfs)
    res = subprocess.run(["chattr", "+i", str(folder)], capture_output=True)
    return "chattr" if res.returncode == 0 else ""


def _writable_again(folder: Path, how: str) -> None:
    import subprocess

    if how == "chattr":
        subprocess.run(["chattr", "-i", str(folder)], check=True)
    elif how == "chmod":
        folder.chmod(0o755)


def test_out_into_a_folder_that_cannot_be_written_exits_2_with_one_line(tmp_path, capsys,
                                                                         monkeypatch):
    """A read-only folder (or one under it), and a file in the way: one line naming the
    folder and why, exit 2, nothing written. Where this process cannot make a folder
    read-only (root on a filesystem without the immutable attribute) the folder's write
    is made to fail as the kernel fails it (EACCES)."""
    import errno
    import tempfile

    path = tmp_path / "run.npz"
    recording(path, ("t", "x1d", "y", "u"), n=50)
    ro = tmp_path / "ro"
    ro.mkdir()
    how = _read_only(ro)
    if not how:
        def denied(*args, **kwargs):
            raise PermissionError(errno.EACCES, "Permission denied")
        monkeypatch.setattr(tempfile, "TemporaryFile", denied)
    try:
        for out in (ro, ro / "figs"):
            code, _, err = run_plot(capsys, str(path), "--out", str(out))
            assert code == 2, err
            assert err.count("\n") == 1 and "Traceback" not in err, err
            assert err.startswith(f"ehs-rt plot: error: --out {str(out)!r} cannot take the "
                                  "figures: "), err
            assert ("Permission denied" in err or "Operation not permitted" in err), err
            assert "valid: a folder you can write to" in err
        assert list(ro.iterdir()) == []
    finally:
        _writable_again(ro, how)
    (tmp_path / "a_file").write_text("")
    code, _, err = run_plot(capsys, str(path), "--out", str(tmp_path / "a_file" / "figs"))
    assert code == 2 and "Not a directory" in err and err.count("\n") == 1, err


def _png_size(path: Path) -> tuple[int, int]:
    import struct

    return struct.unpack(">II", path.read_bytes()[16:24])  # IHDR: width, height


def test_e1_png_keeps_its_layout_when_a_stall_lies_outside_a_panel(tmp_path):
    """A stall before the "from 3 s" panel's range was labelled beside that panel, and the
    tight bounding box squeezed both panels to make room; shaded stalls must not change
    the figure's size, in range or not."""
    d = recording(None, n=8000)
    d["state"][d["t"] > 0.05] = 2.0  # ACTIVE throughout: both panels
    d["fault"][:] = 0.0
    early = [{"t_s": 1.2, "length_ms": 22.0, "skipped": 21}]
    late = [{"t_s": 5.2, "length_ms": 30.0, "skipped": 29}]
    plt = plot_cli._pyplot()
    sizes = {}
    for name, stalls in (("none", []), ("early", early), ("late", late)):
        (tmp_path / name).mkdir()
        sizes[name] = _png_size(plot_cli._fig_e1(plt, d, tmp_path / name, stalls))
    assert sizes["early"] == sizes["none"] == sizes["late"], sizes
