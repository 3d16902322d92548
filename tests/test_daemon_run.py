"""``ehs-rt run`` as a user runs it: SIGTERM on a subprocess (exit 0, DISABLED on the bus,
the recording has exactly the cycles run, the candump log decodes), SIGUSR1 resets, and
bad input (unknown interface, invalid config, missing DBC, bad flags) is exit 2 with a
one-line message and no traceback."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cantools
import numpy as np
import pytest

from ehs_rt.can import load_codecs
from ehs_rt.runtime.recorder import Recorder
from ehs_rt.runtime.supervisor import ControlWord

#: end to end (subprocesses, whole runs, the commissioning acceptance): the e2e suite
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]

# A process that runs `ehs-rt run` on a virtual channel whose other end is the scripted
# sensor/valve nodes in a thread of the same process (the virtual bus is per process).
RIG = """
import sys, can
from ehs_rt.can import load_codecs
from ehs_rt.cli import main
from ehs_rt.harness.responder import ScriptedNodes
ch = sys.argv[1]
nodes = ScriptedNodes(can.Bus(interface="virtual", channel=ch), load_codecs()).start()
rc = main(["run", "-i", "virtual", "-c", ch] + sys.argv[2:])
nodes.stop()
nodes.bus.shutdown()
sys.exit(rc)
"""


def _candump_commands(path: Path) -> list[int]:
    """Control words of every Valve_Command in a candump -L log, in order."""
    db = cantools.database.load_file(str(ROOT / "dbc" / "ehs.dbc"))
    words = []
    for line in path.read_text().splitlines():
        parts = line.split()
        if len(parts) < 3 or "#" not in parts[2]:
            continue
        fid, data = parts[2].split("#")
        if int(fid, 16) == 0x220:
            msg = db.decode_message(0x220, bytes.fromhex(data), decode_choices=False)
            words.append(int(msg["ControlWord"]))
    return words


def test_sigterm_exits_0_sends_disabled_and_keeps_every_cycle(tmp_path):
    rec, js, log = tmp_path / "run.npz", tmp_path / "run.json", tmp_path / "run.log"
    proc = subprocess.Popen(
        [sys.executable, "-c", RIG, f"sigterm-{os.getpid()}", "--time-scale", "5",
         "--record", str(rec), "--json", str(js), "--candump", str(log),
         "--config", str(_cfg(tmp_path))],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        # wait until the loop is closed (the reporter prints the state change)
        seen = []
        while time.monotonic() < deadline:
            line = proc.stderr.readline()
            seen.append(line)
            if "-> ACTIVE" in line:
                break
            assert proc.poll() is None, "".join(seen)
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    err = "".join(seen) + err
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    summary = json.loads(js.read_text())
    data = Recorder.load(rec)
    assert summary["cycles"] == len(data["k"]) > 50   # exactly the cycles run
    assert summary["state"] == "ACTIVE" and summary["faults"] == 0
    assert np.all(np.diff(data["k"]) >= 1)
    words = _candump_commands(log)
    assert int(ControlWord.ACTIVE) in words
    assert words[-3:] == [int(ControlWord.DISABLED)] * 3   # the shutdown command
    last_active = max(i for i, w in enumerate(words) if w == ControlWord.ACTIVE)
    assert all(w == ControlWord.DISABLED for w in words[last_active + 1:])
    # the log decodes with cantools' own command line
    dec = subprocess.run([sys.executable, "-m", "cantools", "decode", str(ROOT / "dbc" / "ehs.dbc")],
                         input=log.read_text(), capture_output=True, text=True, timeout=60)
    assert "Valve_Command" in dec.stdout and "LVDT_Position" in dec.stdout


def _cfg(tmp_path: Path) -> Path:
    p = tmp_path / "axis.toml"
    # generous budgets: these tests are about the process, not about timing on a busy host
    # the scripted nodes are no plant (their position stands still while the reference
    # moves): the plausibility monitors would rightly call it frozen
    p.write_text("[safety]\nready_cycles = 5\nmax_missing = 200\nvalve_status_timeout_s = 10.0\n"
                 "plausibility = false\n"
                 "overrun_budget = 1000\n[loop]\nstats_interval_s = 0.5\n")
    return p


def test_duration_stops_by_itself_and_sigusr1_resets(tmp_path):
    js = tmp_path / "run.json"
    # EStop STOP from the scripted supervisor after 200 SYNCs, SIGUSR1 from the test
    script = RIG.replace("rc = main(", "import threading, time\n"
                         "def stop_later():\n"
                         "    while nodes.syncs < 200: time.sleep(0.01)\n"
                         "    nodes.send_estop(1)\n"
                         "threading.Thread(target=stop_later, daemon=True).start()\n"
                         "rc = main(")
    proc = subprocess.Popen(
        [sys.executable, "-c", script, f"usr1-{os.getpid()}", "--time-scale", "2",
         "--duration", "2", "--json", str(js), "--config", str(_cfg(tmp_path))],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        seen.append(line)
        if "FAULT ESTOP" in line:
            proc.send_signal(signal.SIGUSR1)
            break
        assert proc.poll() is None, "".join(seen)
    out, err = proc.communicate(timeout=60)
    err = "".join(seen) + err
    assert proc.returncode == 0, err  # ended ACTIVE again after the reset
    s = json.loads(js.read_text())
    assert s["faults"] == 1 and s["last_fault"] == "ESTOP" and s["state"] == "ACTIVE"
    assert s["cycles"] + s["missed_cycles"] >= 2000  # --duration 2: 2 s at 1 kHz


class _Done:
    def __init__(self, returncode: int, stderr: str, stdout: str) -> None:
        self.returncode, self.stderr, self.stdout = returncode, stderr, stdout


def _run_cli(capsys, *args: str) -> _Done:
    """``ehs-rt ARGS`` in this process (what the entry point runs); an exception escaping
    ``main`` (a traceback for the user) fails the test."""
    from ehs_rt.cli import main

    try:
        rc = main(list(args))
    except SystemExit as exc:  # argparse: --help, usage errors
        rc = int(exc.code or 0)
    out = capsys.readouterr()
    return _Done(rc, out.err, out.out)


@pytest.mark.parametrize("args, needle", [
    (["run", "-i", "nosuchbus", "-c", "x", "--duration", "1"], "nosuchbus"),
    (["run", "-i", "socketcan", "-c", "vcan9", "--duration", "1"], "vcan9"),
    (["run", "-i", "virtual", "-c", "x", "--dbc", "missing.dbc"], "missing.dbc"),
    (["run", "-i", "virtual", "-c", "x", "--duration", "-1"], "--duration"),
    (["run", "-i", "virtual", "-c", "x", "--rate", "0"], "rate_hz"),
    (["run", "-i", "virtual", "-c", "x", "--time-scale", "0.5"], "time_scale"),
    (["run", "-i", "virtual", "-c", "x", "--controller", "nope"], "nope"),
    (["run", "-i", "virtual", "-c", "x", "--record", "out.txt"], "out.txt"),
    (["run", "-i", "virtual", "-c", "x", "--rate", "3000", "-b", "500000"], "bus load"),
    (["demo", "--duration", "0"], "--duration"),
    (["demo", "--fault", "lvdt:explode"], "lvdt:explode"),
])
def test_bad_input_is_exit_2_with_one_line(args, needle, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = _run_cli(capsys, *args)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.startswith("ehs-rt")]
    assert lines and needle in lines[-1], r.stderr


@pytest.mark.parametrize("body, needle", [
    ("[loop]\nrate_hz = -5\n", "[loop] rate_hz"),
    ("[safety]\nsafe_state = 'open'\n", "[safety] safe_state"),
    ("[plnat]\nm = 1\n", "[plnat]"),
    ("[controller]\nk1 = -1\n", "[controller] k1"),
    ("[trajectory]\nkind = 'zigzag'\n", "zigzag"),
    ("[loop\n", "not valid TOML"),
])
def test_invalid_config_is_exit_2_naming_the_key(body, needle, tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(body)
    r = _run_cli(capsys, "run", "-i", "virtual", "-c", "x", "--config", str(cfg), "--duration", "1")
    assert r.returncode == 2, r.stderr
    assert needle in r.stderr and "Traceback" not in r.stderr


def test_help_has_examples(capsys):
    for cmd in ("run", "demo"):
        r = _run_cli(capsys, cmd, "--help")
        assert r.returncode == 0 and "examples:" in r.stdout and "ehs-rt " + cmd in r.stdout


def test_codecs_are_loaded_from_the_given_dbc(tmp_path, capsys):
    # a DBC that breaks the contract is refused with a one-line reason
    bad = tmp_path / "bad.dbc"
    bad.write_text("VERSION \"\"\nBO_ 16 EStop: 8 X\n SG_ Command : 0|8@0+ (1,0) [0|2] \"\" X\n")
    r = _run_cli(capsys, "run", "-i", "virtual", "-c", "x", "--dbc", str(bad), "--duration", "1")
    assert r.returncode == 2 and "big-endian" in r.stderr and "Traceback" not in r.stderr
    assert load_codecs()["Valve_Command"].frame_id == 0x220


def test_a_signal_during_shutdown_does_not_kill_the_daemon(tmp_path):
    """A second SIGTERM while the daemon shuts down (recorder flush) is handled: the
    recording and the summary JSON are still written, the exit code is the run's."""
    rec, js = tmp_path / "run.npz", tmp_path / "run.json"
    code = ("import os, signal, sys\n"
            "from ehs_rt.runtime import recorder\n"
            "close = recorder.Recorder.close\n"
            "def close_and_signal(self):\n"
            "    os.kill(os.getpid(), signal.SIGTERM)\n"
            "    close(self)\n"
            "recorder.Recorder.close = close_and_signal\n" + RIG)
    proc = subprocess.run(
        [sys.executable, "-c", code, f"late-sig-{os.getpid()}", "--time-scale", "5",
         "--duration", "0.5", "--record", str(rec), "--json", str(js),
         "--config", str(_cfg(tmp_path))],
        cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(js.read_text())["cycles"] > 0 and rec.exists()
