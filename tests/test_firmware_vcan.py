"""``ehs-plant`` as its own process on kernel SocketCAN (vcan0): frames through the kernel,
receive filters, the emulator's reused message objects, SIGTERM. Runs where vcan0 exists
(tools/vcan-up) or inside the micro-VM (tools/vcan-vm); fails, never skips, elsewhere."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ehs_rt.can import load_codecs, open_bus
from firmware_sim.scripted import ScriptedController

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.vcan
def test_ehs_plant_process_closes_the_frame_loop_on_vcan0(vcan0, tmp_path):
    stats = tmp_path / "plant.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "firmware_sim.cli", "-i", "socketcan", "-c", vcan0,
         "--mode", "lockstep", "--quiet", "--json", str(stats)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    codecs = load_codecs()
    names = ("LVDT_Position", "Pressure", "Valve_Status", "Heartbeat_Valve")
    bus = open_bus(interface="socketcan", channel=vcan0, receive_ids=codecs.ids(names))
    try:
        ctl = ScriptedController(bus, codecs)
        # the emulator is up when its heartbeat arrives (imports, and numba compiling when
        # the guest's cache is cold, take minutes in the emulated VM)
        if ctl.wait_for("Heartbeat_Valve", timeout=600.0) is None:
            proc.kill()
            pytest.fail(f"ehs-plant sent no heartbeat within 600 s: {proc.communicate()[1]}")
        n = 60
        for k in range(n):
            ctl.sync(k)
            got = ctl.wait_for("LVDT_Position", timeout=10.0, Counter=k & 0xFF)
            assert got is not None, f"no LVDT_Position for SYNC {k}"
            ctl.command(7 if k else 1, 20.0, 0.0, counter=k)
        ctl.sync(n)
        ctl.wait_for("LVDT_Position", timeout=5.0, Counter=n & 0xFF)
        time.sleep(0.2)
        ctl.drain()
        assert not ctl.bad  # every frame through the kernel had a valid CRC and length
        assert len(ctl.received["Pressure"]) >= n
        assert {f["DeviceState"] for f in ctl.received["Valve_Status"][-2:]} == {3}  # ACTIVE
        positions = [f["Position"] for f in ctl.received["LVDT_Position"]]
        assert positions[-1] > positions[5]  # 20 % spool: the rod moves out
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        bus.shutdown()
        proc.kill()
    assert proc.returncode == 0, err
    data = json.loads(stats.read_text())
    assert data["commands"] == n and data["rejected_total"] == 0
    assert data["ignored"] == 0  # the kernel filter let only SYNC/Valve_Command/EStop through
    assert data["valve_state"] == "ACTIVE"
