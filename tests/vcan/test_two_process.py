"""The controller daemon (``ehs-rt run``) and the plant emulator (``ehs-plant``) as two
separate processes on kernel vcan0, as a user runs them in two terminals.

The emulator runs in lockstep (one control period T = 1 ms of plant time per SYNC) and the
daemon's ``--time-scale`` stretches the wall-clock cycle, so the control law keeps its
1 ms discrete dynamics even inside the emulated VM, where Python is 15-20x slower. The
time scale adapts to the speed of the machine (a calibration loop) unless
``EHS_VCAN_TIME_SCALE`` sets it.

Checked: the loop closes (ACTIVE, no fault, zero CRC/counter rejects on both sides), the
daemon's candump log holds SYNC, sensor and command frames with valid E2E and decodes
with ``python -m cantools decode``; killing the emulator faults the daemon into its safe
command (SENSOR_TIMEOUT within max_missing + 2 SYNCs); killing the daemon drives the valve
node to its fail-safe state within its watchdog (10 SYNCs, reported by the next
Valve_Status); a daemon restarted after ``kill -9`` keeps the first recording byte for
byte (it plots) and holds the valve DISABLED until SIGUSR1.
"""

from __future__ import annotations

import json
import os
import re
import select
import shutil
import signal
import socket
import struct
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from ehs_rt.can import Reject, e2e_crc, load_codecs

REPO = Path(__file__).resolve().parents[2]
DBC = REPO / "dbc" / "ehs.dbc"
BIN = Path(sys.executable).parent
CODECS = load_codecs(DBC)
ID = {name: c.frame_id for name, c in CODECS.items()}
_CAN_FRAME = struct.Struct("=IB3x8s")
#: the processes run this checkout's code, also where the venv's editable install points
#: at another one (a second worktree of the repository)
ENV = dict(os.environ, PYTHONUNBUFFERED="1",
           PYTHONPATH=os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH"))
                                      if p))
#: wall-clock limits; generous because the VM is slow and CI machines are shared
START_TIMEOUT = 900.0
RUN_TIMEOUT = 1800.0


def _calibrated_time_scale() -> float:
    """Wall-clock stretch for this machine: about 100 in the emulated VM, where one cycle's
    work of both processes on the single vCPU takes 5-20 ms with spikes far beyond, and
    proportionally more when the machine is slower still."""
    env = os.environ.get("EHS_VCAN_TIME_SCALE")
    if env:
        return float(env)
    t = time.perf_counter()
    x = 0
    for i in range(200_000):
        x += i
    loop_s = time.perf_counter() - t  # ~0.015 s on a desktop, ~0.3 s in the VM
    return float(min(1000, max(50, round(100 * loop_s / 0.3))))


TIME_SCALE = _calibrated_time_scale()


def _log(path: Path) -> str:
    return path.read_text(errors="replace") if path.exists() else "(no output)"


class Node:
    """One CLI process with its output in a file (so a full pipe can never block it)."""

    def __init__(self, name: str, args: list[str], out_dir: Path) -> None:
        self.name = name
        self.out = out_dir / f"{name}.out"
        exe = BIN / args[0]
        assert exe.exists(), f"{exe} is missing: is the project installed in this venv?"
        self._fh = self.out.open("w")
        self.proc = subprocess.Popen([str(exe), *args[1:]], stdout=self._fh,
                                     stderr=subprocess.STDOUT, cwd=REPO, env=ENV)

    def wait_for_output(self, pattern: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if re.search(pattern, _log(self.out)):
                return
            if self.proc.poll() is not None:
                pytest.fail(f"{self.name} exited with {self.proc.returncode} before "
                            f"{pattern!r}:\n{_log(self.out)}")
            time.sleep(0.2)
        pytest.fail(f"{self.name}: no {pattern!r} within {timeout:.0f} s:\n{_log(self.out)}")

    def wait(self, timeout: float) -> int:
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            pytest.fail(f"{self.name} did not finish within {timeout:.0f} s:\n{_log(self.out)}")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._fh.close()


@pytest.fixture
def nodes():
    started: list[Node] = []

    def start(name: str, args: list[str], out_dir: Path) -> Node:
        node = Node(name, args, out_dir)
        started.append(node)
        return node

    yield start
    for node in started:
        node.close()


@pytest.fixture
def run_dir(artifacts_dir, request) -> Path:
    path = artifacts_dir / "vcan-two-process" / request.node.name
    path.mkdir(parents=True, exist_ok=True)
    shutil.rmtree(path, ignore_errors=True)
    path.mkdir(parents=True)
    return path


#: both processes run the paper's static valve: these tests are about the two processes on
#: the bus (on the default 150 Hz valve the shipped gains limit-cycle until issue 10's
#: controller lands)
IDEAL_VALVE = '[valve]\nspool_model = "ideal"\n'


def _plant(nodes, vcan0: str, out: Path):
    config = out / "plant.toml"
    config.write_text(IDEAL_VALVE)
    plant = nodes("ehs-plant", ["ehs-plant", "-i", "socketcan", "-c", vcan0, "--mode",
                                "lockstep", "--config", str(config),
                                "--json", str(out / "plant.json"), "--stats"], out)
    plant.wait_for_output(r"ehs-plant: lockstep on", START_TIMEOUT)  # built and warmed up
    return plant


def _daemon(nodes, vcan0: str, out: Path, duration: float, time_scale: float = TIME_SCALE,
            name: str = "ehs-rt"):
    # the sensor window in wall clock (a fraction of the stretched period) is widened for
    # the slow guest; the control law, its period and the plant's lockstep are unchanged
    config = out / "axis.toml"
    config.write_text("[loop]\nsample_window = 0.8\n" + IDEAL_VALVE)
    return nodes(name, ["ehs-rt", "run", "-i", "socketcan", "-c", vcan0, "--config",
                        str(config),
                        "--duration", str(duration), "--time-scale", f"{time_scale:g}",
                        "--json", str(out / "run.json"), "--record", str(out / "run.npz"),
                        "--candump", str(out / "run.log")], out)


def _start_active(nodes, channel: str, out: Path, watch: "BusWatch") -> tuple[Node, Node]:
    """Emulator and a long-running daemon (at twice the time scale) on ``channel``, once the
    daemon reports ACTIVE: the start of the tests that then break one side."""
    plant = _plant(nodes, channel, out)
    daemon = _daemon(nodes, channel, out, duration=600.0, time_scale=2 * TIME_SCALE)
    watch.wait_for("Controller_Status", START_TIMEOUT, State="ACTIVE")
    return plant, daemon


def _frames(log: Path) -> list[tuple[int, bytes]]:
    """(id, data) of every frame of a candump -L log, in order."""
    out = []
    for line in log.read_text().splitlines():
        # python-can's candump -L writer ends a line with R (received) or T (sent by itself)
        m = re.match(r"\(\d+\.\d+\) \S+ ([0-9A-Fa-f]{3})#([0-9A-Fa-f]*)(?: [RT])?$", line.strip())
        assert m, f"not a candump -L line: {line!r}"
        out.append((int(m.group(1), 16), bytes.fromhex(m.group(2))))
    return out


def _decode(name: str, data: bytes) -> dict:
    c = CODECS[name]
    assert c.unpack(data, 0, 255) == Reject.OK, f"{name} {data.hex()} does not decode"
    return {n: c.choice(n) or c.values[i] for i, n in enumerate(c.signal_names)}


class BusWatch:
    """A third node on vcan0 that reads the frames given (kernel filter) and can send SYNC."""

    def __init__(self, ifname: str, names: list[str]) -> None:
        self.sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        flt = b"".join(struct.pack("=II", ID[n], 0x7FF) for n in names)
        self.sock.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, flt)
        self.sock.bind((ifname,))

    def wait_for(self, name: str, timeout: float, **want) -> dict:
        deadline = time.monotonic() + timeout
        seen = None
        while (left := deadline - time.monotonic()) > 0:
            if not select.select([self.sock], [], [], min(left, 1.0))[0]:
                continue
            fid, dlc, data = _CAN_FRAME.unpack(self.sock.recv(_CAN_FRAME.size))
            if fid != ID[name]:
                continue
            seen = _decode(name, data[:dlc])
            if all(seen.get(k) == v for k, v in want.items()):
                return seen
        pytest.fail(f"no {name} with {want} on the bus within {timeout:.0f} s (last: {seen})")

    def drain(self) -> None:
        """Forget what is queued (frames of a process that is gone)."""
        while select.select([self.sock], [], [], 0)[0]:
            self.sock.recv(_CAN_FRAME.size)

    def frames(self, name: str, count: int, timeout: float) -> list[dict]:
        """The next ``count`` frames of ``name``, decoded."""
        got: list[dict] = []
        deadline = time.monotonic() + timeout
        while len(got) < count and (left := deadline - time.monotonic()) > 0:
            if not select.select([self.sock], [], [], min(left, 1.0))[0]:
                continue
            fid, dlc, data = _CAN_FRAME.unpack(self.sock.recv(_CAN_FRAME.size))
            if fid == ID[name]:
                got.append(_decode(name, data[:dlc]))
        if len(got) < count:
            pytest.fail(f"only {len(got)} of {count} {name} frames within {timeout:.0f} s")
        return got

    def sync_step(self, counter: int, timeout: float) -> list[dict]:
        """Send SYNC(counter) and read until its LVDT_Position answer: the Valve_Status
        frames read meanwhile are those the emulator sent while handling the SYNC before
        (it sends a SYNC's Valve_Status after its sensor frames). Needs LVDT_Position and
        Valve_Status in the filter."""
        self.send_sync(counter)
        statuses = []
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            if not select.select([self.sock], [], [], min(left, 1.0))[0]:
                continue
            fid, dlc, data = _CAN_FRAME.unpack(self.sock.recv(_CAN_FRAME.size))
            if fid == ID["Valve_Status"]:
                statuses.append(_decode("Valve_Status", data[:dlc]))
            elif fid == ID["LVDT_Position"] and data[6] == counter & 0xFF:
                return statuses
        pytest.fail(f"no LVDT_Position answer to SYNC({counter}) within {timeout:.0f} s")

    def send_sync(self, counter: int) -> None:
        self.sock.send(_CAN_FRAME.pack(ID["SYNC"], 1, bytes([counter & 0xFF]).ljust(8, b"\0")))

    def close(self) -> None:
        self.sock.close()


#: faults a machine slower than calibrated causes (answers arriving after the sensor window)
TIMING_FAULTS = {"SENSOR_TIMEOUT", "OVERRUN_BUDGET"}


def test_daemon_and_emulator_close_the_loop_over_vcan0(vcan0, nodes, run_dir):
    # A shared CI machine can be slower than the calibration said: a run that faulted only
    # on timing (and rejected no frame) is repeated at twice the time scale, twice at most.
    # Anything else (a rejected frame, a wrong counter, a controller fault) fails at once.
    scale = TIME_SCALE
    for attempt in range(1, 4):
        out = run_dir / f"attempt{attempt}"
        out.mkdir()
        plant = _plant(nodes, vcan0, out)
        daemon = _daemon(nodes, vcan0, out, duration=0.8, time_scale=scale)
        rc = daemon.wait(RUN_TIMEOUT)
        plant.proc.send_signal(signal.SIGTERM)
        assert plant.wait(120) == 0, _log(plant.out)
        run = json.loads((out / "run.json").read_text())
        if rc == 0 or run["last_fault"] not in TIMING_FAULTS or run["rx_rejects"] or attempt == 3:
            break
        print(f"attempt {attempt}: {run['last_fault']} at time scale {scale:g} "
              f"(late frames {run['late_frames']}); the machine is slower than calibrated, "
              f"retrying at {2 * scale:g}")
        scale *= 2
    emu = json.loads((out / "plant.json").read_text())
    detail = (f"attempt {attempt}, time scale {scale:g}\ndaemon: {run}\nemulator: {emu}\n"
              f"{_log(daemon.out)[-3000:]}")
    assert rc == 0, detail
    assert run["state"] == "ACTIVE" and run["faults"] == 0, detail
    assert run["rx_rejects"] == 0, detail  # CRC, counter, length, range at the daemon
    assert emu["rejected_total"] == 0 and emu["tx_errors"] == 0, detail
    assert run["active_cycles"] >= 400, detail
    assert emu["commands"] >= run["active_cycles"], detail
    # a tracking error the controller would not reach open loop (paper case 1: mm scale)
    assert run["max_abs"] < 0.01, detail

    frames = _frames(out / "run.log")
    ids = Counter(fid for fid, _ in frames)
    for name in ("SYNC", "LVDT_Position", "Pressure", "Valve_Command", "Valve_Status",
                 "Controller_Status"):
        assert ids[ID[name]] > 0, f"no {name} in the candump log: {ids}"
    # the daemon's logger thread may miss the last few frames at shutdown, nothing more
    assert ids[ID["SYNC"]] >= 0.9 * run["cycles"], (ids, run["cycles"])
    assert ids[ID["Valve_Command"]] >= 0.9 * run["cycles"], (ids, run["cycles"])
    # E2E on the wire: every 8-byte frame's CRC, every sensor counter answers a recent SYNC
    recent: list[int] = []
    for fid, data in frames:
        codec = CODECS.by_id.get(fid)
        if codec is not None and codec.e2e:
            assert data[7] == e2e_crc(fid, data), f"bad CRC on 0x{fid:03X} {data.hex()}"
        if fid == ID["SYNC"]:
            recent = (recent + [data[0]])[-8:]
        elif fid in (ID["LVDT_Position"], ID["Pressure"]):
            assert data[6] in recent, f"0x{fid:03X} counter {data[6]} answers no recent SYNC"

    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line",
                              str(DBC)], stdin=(out / "run.log").open(),
                             capture_output=True, text=True, timeout=600)
    assert decoded.returncode == 0, decoded.stderr
    lines = decoded.stdout.splitlines()
    assert len(lines) == len(frames)
    names = Counter(m.group(1) for line in lines if (m := re.search(r" :: (\w+)\(", line)))
    assert names["LVDT_Position"] == ids[ID["LVDT_Position"]]
    assert names["Valve_Command"] == ids[ID["Valve_Command"]]
    assert any("ControlWord: ACTIVE" in line for line in lines)


def test_killing_the_emulator_puts_the_daemon_in_its_safe_state(vcan0, nodes, run_dir):
    watch = BusWatch(vcan0, ["Controller_Status", "Valve_Command"])
    try:
        plant, daemon = _start_active(nodes, vcan0, run_dir, watch)
        plant.proc.kill()
        plant.proc.wait()
        status = watch.wait_for("Controller_Status", 300, State="FAULT")
        assert status["FaultCode"] == "SENSOR_TIMEOUT"
        # the valve is commanded to the safe state (HOLD by default) while the daemon runs on
        watch.wait_for("Valve_Command", 60, ControlWord="HOLD")
    finally:
        watch.close()
    daemon.proc.send_signal(signal.SIGTERM)  # stop: DISABLED on the bus, summary, exit
    assert daemon.wait(RUN_TIMEOUT) == 1, _log(daemon.out)  # 1: the run ended in FAULT
    run = json.loads((run_dir / "run.json").read_text())
    assert run["state"] == "FAULT" and run["last_fault"] == "SENSOR_TIMEOUT", run

    # in the log: after the last sensor answer, within max_missing (3) + 2 SYNCs, the
    # command turns from ACTIVE to HOLD and stays there until the shutdown's DISABLED
    frames = _frames(run_dir / "run.log")
    last_lvdt = max(i for i, (fid, _) in enumerate(frames) if fid == ID["LVDT_Position"])
    syncs = 0
    words = []
    for fid, data in frames[last_lvdt:]:
        if fid == ID["SYNC"]:
            syncs += 1
        elif fid == ID["Valve_Command"]:
            words.append((syncs, _decode("Valve_Command", data)["ControlWord"]))
    first_hold = next(s for s, w in words if w == "HOLD")
    assert first_hold <= 5, words[:10]
    after = [w for s, w in words if s >= first_hold]
    assert set(after) <= {"HOLD", "DISABLED"} and after[-1] == "DISABLED", after[-10:]


#: the emulator's defaults: [valve] watchdog_cycles, and Valve_Status every 10 SYNCs
WATCHDOG_SYNCS, STATUS_EVERY = 10, 10


def test_killing_the_daemon_drives_the_valve_to_fail_safe(vcan0, nodes, run_dir):
    watch = BusWatch(vcan0, ["Controller_Status", "Valve_Status", "LVDT_Position"])
    try:
        plant, daemon = _start_active(nodes, vcan0, run_dir, watch)
        watch.wait_for("Valve_Status", 120, DeviceState="ACTIVE")
        daemon.proc.kill()  # no shutdown command: the controller just vanishes
        daemon.proc.wait()
        watch.drain()
        # lockstep: the emulator's clock is the SYNC; a supervisor (this test) keeps it
        # ticking one SYNC at a time, and the valve's command watchdog (10 SYNCs without a
        # command) fires; the next Valve_Status (every 10 SYNCs) reports it
        seen = []
        for k in range(3 * (WATCHDOG_SYNCS + STATUS_EVERY)):
            seen += [(k - 1, st) for st in watch.sync_step(k, 120)]
            if any(st["DeviceState"] == "FAULT_DISABLED" for _, st in seen):
                break
        at, status = next((k, st) for k, st in seen if st["DeviceState"] == "FAULT_DISABLED")
        assert at < WATCHDOG_SYNCS + STATUS_EVERY, seen  # within its watchdog (+ report)
        assert status["FaultCode"] == "COMMAND_WATCHDOG"
        assert abs(status["SpoolActual"]) < 0.1  # the fail-safe spool position (0 %)
    finally:
        watch.close()
    plant.proc.send_signal(signal.SIGTERM)
    assert plant.wait(120) == 0, _log(plant.out)


def test_interface_down_mid_run_faults_the_daemon_without_a_hang(scratch_vcan, ip, nodes,
                                                                 run_dir):
    watch = BusWatch(scratch_vcan, ["Controller_Status"])
    try:
        plant, daemon = _start_active(nodes, scratch_vcan, run_dir, watch)
    finally:
        watch.close()
    ip("link", "set", scratch_vcan, "down")
    # the daemon counts the refused sends / failed receives and says so; the sensors are
    # gone, so the supervisor latches SENSOR_TIMEOUT; nothing blocks
    daemon.wait_for_output(r"warning: bus errors: [1-9]\d* send", 300)
    daemon.wait_for_output(r"FAULT SENSOR_TIMEOUT", 300)
    daemon.proc.send_signal(signal.SIGTERM)
    assert daemon.wait(120) == 1, _log(daemon.out)
    run = json.loads((run_dir / "run.json").read_text())
    assert run["state"] == "FAULT" and run["last_fault"] == "SENSOR_TIMEOUT", run
    plant.proc.send_signal(signal.SIGTERM)
    assert plant.wait(120) in (0, 1), _log(plant.out)  # stops either way, no hang


def test_a_restart_after_kill_9_keeps_the_recording_and_comes_up_disabled(vcan0, nodes,
                                                                          run_dir):
    from ehs_rt.runtime.recorder import Recorder

    watch = BusWatch(vcan0, ["Controller_Status", "Valve_Command", "Valve_Status"])
    try:
        plant, daemon = _start_active(nodes, vcan0, run_dir, watch)
        watch.frames("Valve_Command", 20, 600)  # ACTIVE for a while: rows on the disk
        time.sleep(1.0)  # the recorder writes its part file every 0.25 s
        daemon.proc.kill()  # SIGKILL: no shutdown command, no summary, the .part stays
        daemon.proc.wait()
        part = run_dir / "run.npz.part"
        before = part.read_bytes()
        assert len(Recorder.load(part)["k"]) > 0
        watch.drain()
        again = _daemon(nodes, vcan0, run_dir, duration=600.0, time_scale=2 * TIME_SCALE,
                        name="ehs-rt-restarted")
        again.wait_for_output(r"ended uncleanly", START_TIMEOUT)
        # well past ready_cycles (20) + arming: DISABLED only, no R pulse, not ACTIVE
        words = [f["ControlWord"] for f in watch.frames("Valve_Command", 60, RUN_TIMEOUT)]
        assert set(words) == {"DISABLED"}, words
        watch.wait_for("Valve_Status", 300, DeviceState="DISABLED")
        status = watch.wait_for("Controller_Status", 300)
        assert status["State"] in ("INIT", "READY"), status
        again.proc.send_signal(signal.SIGUSR1)  # the operator's reset: now it starts
        watch.wait_for("Controller_Status", START_TIMEOUT, State="ACTIVE")
    finally:
        watch.close()
    again.proc.send_signal(signal.SIGTERM)
    assert again.wait(RUN_TIMEOUT) == 0, _log(again.out)
    kept = run_dir / "run.1.npz.part"
    assert kept.read_bytes() == before  # the killed run's rows, byte for byte
    assert len(Recorder.load(kept)["k"]) > 0
    plot = subprocess.run([str(BIN / "ehs-rt"), "plot", str(kept), "--out",
                           str(run_dir / "plots")], capture_output=True, text=True, timeout=900,
                          env=ENV)
    assert plot.returncode == 0, plot.stderr
    run = json.loads((run_dir / "run.json").read_text())
    assert "never finished" in run["unclean_start"] and run["state"] == "ACTIVE", run
    plant.proc.send_signal(signal.SIGTERM)
    assert plant.wait(120) == 0, _log(plant.out)
