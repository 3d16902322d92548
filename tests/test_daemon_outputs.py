"""Nothing lost, nothing unexplained, as ``ehs-rt run`` is used: a second run and a restart
after ``kill -9`` keep the earlier recordings byte for byte (and they plot); a crash makes
the next start hold the valve DISABLED until a reset; a disk that fills up during the run
(a real 200 kB tmpfs) costs the recording, never the run: one warning, the loop goes on,
the summary and the figures come out, exit 4, no traceback, no stray file."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ehs_rt.outputs import write_json
from ehs_rt.runtime.recorder import Recorder
from ehs_rt.runtime.supervisor import ControlWord
from test_daemon_run import RIG as RUN_RIG

#: end to end (subprocesses, whole runs, the commissioning acceptance): the e2e suite
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]

# test_daemon_run's rig (`ehs-rt run` against the scripted nodes in the same process) that
# also prints the last three control words the valve node received
RIG = RUN_RIG.replace("nodes.stop()\n", "nodes.stop()\n"
                      "print('last words', *[c[1] for c in nodes.commands[-3:]], flush=True)\n")
assert RIG != RUN_RIG


def _config(tmp_path: Path, extra: str = "") -> Path:
    p = tmp_path / "axis.toml"
    # generous budgets: these tests are about files and restarts, not timing on a busy host
    # the scripted nodes are no plant (their position stands still while the reference
    # moves): the plausibility monitors would rightly call it frozen
    p.write_text("[safety]\nready_cycles = 5\nmax_missing = 200\nvalve_status_timeout_s = 10.0\n"
                 "plausibility = false\n"
                 "overrun_budget = 100000\n" + extra + "[loop]\nstats_interval_s = 0.5\n")
    return p


def _args(tmp_path: Path, name: str, *more: str, config: Path | None = None) -> list[str]:
    return [sys.executable, "-c", RIG, f"{name}-{os.getpid()}", "--time-scale", "2",
            "--config", str(config or _config(tmp_path)), *more]


def _run(tmp_path: Path, name: str, *more: str, config: Path | None = None,
         timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run(_args(tmp_path, name, *more, config=config), cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


class Daemon:
    """A long-running rig process whose stderr is read line by line."""

    def __init__(self, args: list[str]) -> None:
        self.proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []

    def wait_for(self, needle: str, timeout: float = 120) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            line = self.proc.stderr.readline()
            if not line and self.proc.poll() is not None:
                break
            self.lines.append(line)
            if needle in line:
                return
        pytest.fail(f"no {needle!r} from the daemon:\n{''.join(self.lines)}")

    def finish(self, sig: int, timeout: float = 60) -> tuple[int, str, str]:
        self.proc.send_signal(sig)
        out, err = self.proc.communicate(timeout=timeout)
        return self.proc.returncode, out, "".join(self.lines) + err

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.communicate(timeout=30)


def _plot(path: Path, out: Path) -> int:
    from ehs_rt.cli import main

    return main(["plot", str(path), "--out", str(out)])


def test_a_second_run_keeps_the_first_recording_byte_for_byte(tmp_path):
    rec = tmp_path / "run.npz"
    first = _run(tmp_path, "second-1", "--duration", "0.4", "--record", str(rec))
    assert first.returncode == 0, first.stderr
    before = rec.read_bytes()
    second = _run(tmp_path, "second-2", "--duration", "0.4", "--record", str(rec))
    assert second.returncode == 0, second.stderr
    kept = tmp_path / "run.1.npz"
    assert f"kept the earlier {str(rec)!r} as {str(kept)!r}" in second.stderr
    assert kept.read_bytes() == before
    assert len(Recorder.load(rec)["k"]) > 0
    assert _plot(kept, tmp_path / "plots") == 0
    assert (tmp_path / "plots" / "tracking.png").exists()


def test_restart_after_kill_9_keeps_the_recording_and_holds_the_valve_until_a_reset(tmp_path):
    rec, js = tmp_path / "run.npz", tmp_path / "run.json"
    part = tmp_path / "run.npz.part"
    crashed = Daemon(_args(tmp_path, "crash", "--record", str(rec)))
    try:
        crashed.wait_for("-> ACTIVE")
        time.sleep(1.0)  # the writer flushes every 0.25 s
    finally:
        crashed.kill()  # SIGKILL: no shutdown command, no summary, the .part stays
    before = part.read_bytes()
    assert len(Recorder.load(part)["k"]) > 50

    restarted = Daemon(_args(tmp_path, "restart", "--record", str(rec), "--json", str(js)))
    try:
        restarted.wait_for("ended uncleanly")
        time.sleep(2.0)  # 1000 cycles at this time scale: far past ready_cycles + arming
        restarted.proc.send_signal(signal.SIGUSR1)
        restarted.wait_for("-> ACTIVE")
        time.sleep(0.3)
        rc, out, err = restarted.finish(signal.SIGTERM)
    finally:
        restarted.kill()
    assert rc == 0, err
    assert "Traceback" not in err
    kept = tmp_path / "run.1.npz.part"
    assert f"kept the earlier {str(part)!r} as {str(kept)!r}" in err
    assert kept.read_bytes() == before  # the crashed run's rows, byte for byte
    assert _plot(kept, tmp_path / "plots") == 0

    words = Recorder.load(rec)["control_word"].astype(int)
    pulse = int(np.argmax(words == ControlWord.DISABLED_RESET))
    assert pulse > 300, words[:10]  # held for the whole wait, not only the first cycles
    assert set(words[:pulse]) == {int(ControlWord.DISABLED)}  # no R pulse, no HOLD, no ACTIVE
    assert int(ControlWord.ACTIVE) in words[pulse:]
    summary = json.loads(js.read_text())
    assert "never finished" in summary["unclean_start"]
    assert out.split()[-3:] == [str(int(ControlWord.DISABLED))] * 3  # the shutdown command


@pytest.mark.parametrize("setting, blocked", [(None, True), ("false", False)])
def test_a_run_marker_left_behind_holds_the_valve_unless_configured(tmp_path, setting, blocked):
    marker, js = tmp_path / "running", tmp_path / "run.json"
    marker.write_text("left by a run that was killed\n")
    extra = "" if setting is None else f"start_disabled_after_crash = {setting}\n"
    done = _run(tmp_path, f"marker-{setting}", "--duration", "0.6", "--run-marker", str(marker),
                "--json", str(js), config=_config(tmp_path, extra))  # auto_start = true
    assert done.returncode == 0, done.stderr
    summary = json.loads(js.read_text())
    assert ("ended uncleanly" in done.stderr) is blocked
    assert summary["state"] == ("READY" if blocked else "ACTIVE"), summary["state"]
    # a clean end removes it (the next start is normal), unless the run still held its
    # start: then the next start holds too (SIGTERM while held must not release it)
    assert marker.exists() is blocked


def test_the_run_marker_is_created_while_the_daemon_runs(tmp_path):
    marker = tmp_path / "running"
    d = Daemon(_args(tmp_path, "marker-live", "--run-marker", str(marker)))
    try:
        d.wait_for("-> ACTIVE")
        assert f"pid {d.proc.pid}" in marker.read_text()
        rc, _, err = d.finish(signal.SIGTERM)
    finally:
        d.kill()
    assert rc == 0 and "ended uncleanly" not in err and not marker.exists()


@pytest.fixture
def tiny_disk(tmp_path):
    """A real 200 kB tmpfs (needs root: mount); unmounted afterwards."""
    path = tmp_path / "tiny"
    path.mkdir()
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=200k", "tmpfs", str(path)],
                         capture_output=True, text=True)
    if res.returncode != 0:
        pytest.skip(f"cannot mount a 200 kB tmpfs here (needs root): {res.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", str(path)], check=False)


def test_a_disk_that_fills_up_costs_the_recording_not_the_run(tmp_path, tiny_disk):
    rec, js, log = tiny_disk / "run.npz", tiny_disk / "run.json", tiny_disk / "run.log"
    done = _run(tmp_path, "tmpfs", "--duration", "3", "--record", str(rec), "--json", str(js),
                "--candump", str(log))
    err = done.stderr
    assert done.returncode == 4, err  # clean run, output incomplete (documented in --help)
    assert "Traceback" not in err and "Exception" not in err
    assert err.count("warning: recording") == 1 and "No space left on device" in err
    assert err.count("warning: --candump") == 1
    assert "final state                  ACTIVE" in err  # the summary
    figures = json.loads(next(ln for ln in err.splitlines() if ln.startswith("{")))
    assert figures["cycles"] >= 3000 and figures["faults"] == 0  # the loop ran to its end
    assert figures["recording"]["complete"] is False
    assert done.stdout.split()[-3:] == [str(int(ControlWord.DISABLED))] * 3  # safe state
    # what is on the disk: the rows that fitted and the log, no temporary file, no JSON
    names = sorted(p.name for p in tiny_disk.iterdir())
    assert names == ["run.log", "run.npz.incomplete.part"], names
    got = Recorder.load(tiny_disk / "run.npz.incomplete.part")
    n = len(got["k"])
    assert n == figures["recording"]["rows"] > 100
    assert np.all(np.diff(got["k"]) >= 1)


def test_json_that_cannot_be_written_goes_to_stderr(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    figures = {"cycles": 3, "state": "ACTIVE"}
    assert not write_json("--json", blocker / "run.json", figures, sys.stderr, "ehs-rt run")
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and "cannot write" in err[0] and "--json" in err[0]
    assert json.loads(err[1]) == figures
    assert write_json("--json", tmp_path / "ok.json", figures, sys.stderr, "ehs-rt run")
    assert json.loads((tmp_path / "ok.json").read_text()) == figures
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "ok.json"]  # no .tmp


def test_the_systemd_unit_runs_flags_that_exist_and_documents_the_restart():
    from ehs_rt.cli import build_parser

    unit = (ROOT / "tools" / "ehs-rt.service").read_text()
    start = unit.index("ExecStart=")
    line = unit[start:unit.index("\n", unit.index("--record", start))]
    argv = line.replace("\\\n", " ").split()[1:]  # without ExecStart=/path/to/ehs-rt
    args = build_parser().parse_args(argv)
    assert args.record and args.run_marker and args.command == "run"
    assert "Restart=on-failure" in unit
    for needle in ("SIGUSR1", "start_disabled_after_crash", "DISABLED", "run.N.npz.part"):
        assert needle in unit, needle


def test_a_run_that_ended_latched_restarts_disabled_until_an_operators_reset(tmp_path):
    """Issue 20: a run latched in FAULT and stopped (any exit) came back ACTIVE by itself.
    Now the marker keeps the latch: every start holds the valve DISABLED (no R pulse)
    until SIGUSR1, through clean ends of the held runs; an EStop RESET frame may not
    release a held STROKE_LIMIT."""
    marker = tmp_path / "running"
    bad = _config(tmp_path, "[limits]\nstroke_min = 0.5\nstroke_max = 1.0\n")  # y = 0: out
    first = _run(tmp_path, "latch-1", "--duration", "0.5", "--run-marker", str(marker),
                 config=bad)
    assert first.returncode == 1 and "FAULT STROKE_LIMIT" in first.stderr, first.stderr
    assert marker.exists() and "latched STROKE_LIMIT" in marker.read_text()
    for i in (2, 3):  # twice: a held run's clean end keeps the latch
        rec, js = tmp_path / f"held{i}.npz", tmp_path / f"held{i}.json"
        held = _run(tmp_path, f"latch-{i}", "--duration", "0.6", "--run-marker", str(marker),
                    "--record", str(rec), "--json", str(js))
        assert held.returncode == 0, held.stderr
        assert "ended with STROKE_LIMIT latched" in held.stderr, held.stderr
        words = set(Recorder.load(rec)["control_word"].astype(int))
        assert words == {int(ControlWord.DISABLED)}, words  # no pulse, no HOLD, no ACTIVE
        summary = json.loads(js.read_text())
        assert summary["latched_at_start"] == "STROKE_LIMIT" and summary["state"] != "ACTIVE"
        assert "latched STROKE_LIMIT" in marker.read_text()
    rec = tmp_path / "released.npz"
    released = Daemon(_args(tmp_path, "latch-4", "--run-marker", str(marker), "--record",
                            str(rec)))
    try:
        released.wait_for("ended with STROKE_LIMIT latched")
        time.sleep(1.0)
        released.proc.send_signal(signal.SIGUSR1)
        released.wait_for("-> ACTIVE")
        rc, out, err = released.finish(signal.SIGTERM)
    finally:
        released.kill()
    assert rc == 0, err
    assert not marker.exists()  # ended free: the next start is a normal one
