"""The loop under the CANopen profile, closed on the emulated CANopen rig in one process
(lockstep, driven in the loop's thread): it tracks as the DBC profile does, no canopen
library call is on the 1 kHz path, and each run-time fault ends in the safe command in
the cycle it is detected in, named: a sensor's NMT stop (no PDOs -> SENSOR_TIMEOUT), an
EMCY from the valve, a lost heartbeat, a wrong-length SYNC (-> EMCY), the valve's RPDO
watchdog after a controller stall (FAULT_DISABLED + EMCY)."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import can
import canopen
import pytest

from ehs_rt.harness.loopback import LoopbackOptions, run_loopback
from ehs_rt.runtime.supervisor import State

CANOPEN_DIR = os.path.dirname(canopen.__file__) + os.sep
FIRMWARE_DIR = str(Path(__file__).resolve().parent.parent / "firmware_sim") + os.sep


def _safe_from_the_fault_on(res):
    """The first cycle recorded in FAULT already commands HOLD ([safety] safe_state), and so
    does every later one."""
    import numpy as np

    fault = np.flatnonzero(res.data["state"] == int(State.FAULT))
    assert fault.size, "no FAULT cycle recorded"
    words = res.data["control_word"][fault[0]:]
    return bool(np.all(words == 3))


#: a heartbeat watch that a loaded machine's thread scheduling cannot trip (1 s), except
#: in the test of the watch itself
RELAXED = {"safety": {"auto_reset": False}, "canopen": {"heartbeat_factor": 10}}


def _run(duration, hook=None, **kw):
    opts = dict(mode="lockstep", synchronous=True, profile="canopen", on_cycle=hook,
                config=RELAXED)
    opts.update(kw)
    return run_loopback(duration, LoopbackOptions(**opts))


def _why(res):
    return (res.result.state, [(f.cycle, f.fault) for f in res.loop.log.faults],
            res.summary.get("canopen_events"))


def test_the_canopen_profile_tracks_as_the_dbc_profile():
    dbc = run_loopback(2.0, LoopbackOptions(mode="lockstep", synchronous=True, profile="dbc"))
    co = _run(2.0)
    assert co.summary["profile"] == "canopen" and dbc.summary["profile"] == "dbc"
    assert co.result.state == State.ACTIVE and co.result.fault_count == 0, _why(co)
    # the same plant and quantisation (10 nm, 0.5 kPa from the emulator's sensors): e1
    # within 1 % of the DBC run's
    assert co.summary["rms"] == pytest.approx(dbc.summary["rms"], rel=0.01)
    assert co.result.rejects == 0


def test_no_canopen_library_call_is_on_the_loops_path():
    """Every function call of the loop's cycles is traced: none runs the canopen library's
    code unless the emulated rig (firmware_sim, driven in the loop's thread here) called
    it. The start-up runs before the first cycle, the monitor in its own thread."""
    offenders: list[str] = []
    tracing = {"on": False}

    def profiler(frame, event, arg):
        if event != "call" or not frame.f_code.co_filename.startswith(CANOPEN_DIR):
            return
        f = frame.f_back
        while f is not None:
            if f.f_code.co_filename.startswith(FIRMWARE_DIR):
                return  # the emulated devices' side
            f = f.f_back
        offenders.append(f"{frame.f_code.co_filename}:{frame.f_code.co_name}")

    def hook(loop, emu):
        if loop.cycles == 50 and not tracing["on"]:
            tracing["on"] = True
            sys.setprofile(profiler)
        elif loop.cycles == 450:
            sys.setprofile(None)

    try:
        res = _run(0.5, hook)
    finally:
        sys.setprofile(None)
    assert tracing["on"] and res.result.state == State.ACTIVE, _why(res)
    assert offenders == []


def test_an_nmt_stop_of_the_position_transducer_is_a_sensor_timeout():
    at = {}

    def hook(loop, emu):
        if loop.cycles == 300:
            at["k"] = loop.cycles
            emu.handle(can.Message(arbitration_id=0x000, data=[0x02, 0x10], is_extended_id=False),
                       time.monotonic())

    res = _run(0.5, hook)
    assert res.result.state == State.FAULT and res.result.last_fault == 1, _why(res)  # SENSOR_TIMEOUT
    fault = res.loop.log.faults[0]
    # no PDO from the next SYNC on: max_missing (3) predicted cycles, then the fault
    assert at["k"] < fault.cycle <= at["k"] + 3 + 2, _why(res)
    assert _safe_from_the_fault_on(res), _why(res)


def test_an_emcy_from_the_valve_is_a_valve_fault_named_by_its_code():
    def hook(loop, emu):
        if loop.cycles == 300:
            emu.valve_dev.emcy(0x5000)

    res = _run(0.6, hook)
    assert res.result.state == State.FAULT and res.result.last_fault == 5  # VALVE_FAULT
    events = res.summary["canopen_events"]
    assert any("EMCY 0x5000 (device hardware)" in e for e in events), events
    assert _safe_from_the_fault_on(res)


def test_a_wrong_length_sync_makes_the_devices_send_emcy_and_faults_the_loop():
    def hook(loop, emu):
        if loop.cycles == 300:
            emu.handle(can.Message(arbitration_id=0x080, data=[1], is_extended_id=False),
                       time.monotonic())

    res = _run(0.6, hook)
    assert res.result.state == State.FAULT
    events = res.summary["canopen_events"]
    assert any("EMCY 0x8240 (unexpected SYNC data length)" in e for e in events), events


@pytest.mark.timing  # the heartbeat watch is on the wall clock, the producers are threads
def test_a_lost_heartbeat_is_a_fault():
    """The valve's heartbeat stops: VALVE_FAULT, named, the safe command from the fault on.
    The watch (0.3 s here) runs on the wall clock against the devices' heartbeat threads;
    an attempt in which a starved machine let another node's heartbeat lapse first (a
    SENSOR_TIMEOUT from the pressure node's, 0.465 s at load 6.7 with a busy loop) is run
    once more with its figures and the load (tests/realclock.py)."""
    from realclock import retry_when_spoiled

    def hook(loop, emu):
        if loop.cycles == 200:
            emu.valve_dev.node.nmt.stop_heartbeat()

    def spoiled(res):
        others = [e for e in res.summary.get("canopen_events") or []
                  if "no heartbeat" in e and "the valve" not in e]
        if res.result.last_fault != 5 and others:
            return f"{others[0]} before the valve's, fault {res.result.last_fault}"
        return None

    res = retry_when_spoiled(  # the watch at 0.3 s
        lambda: _run(1.0, hook, config={"safety": {"auto_reset": False}}), spoiled, attempts=2)
    assert res.result.state == State.FAULT and res.result.last_fault == 5, _why(res)
    events = res.summary["canopen_events"]
    assert any("the valve (node 0x20): no heartbeat" in e for e in events), events
    assert _safe_from_the_fault_on(res)


@pytest.mark.timing
def test_a_controller_stall_past_the_rpdo_timeout_faults_the_valve_with_an_emcy():
    def hook(loop, emu):
        if loop.cycles == 400:
            time.sleep(0.03)  # 30 ms without an RPDO: the valve's 10 ms event timer

    res = _run(1.0, hook, mode="realtime")
    assert res.emulator.valve_dev.emcy_codes[:1] == [0x8250], (res.emulator.valve_dev.emcy_codes,
                                                                _why(res))
    # the controller is in FAULT: VALVE_FAULT by the EMCY, or first a plausibility fault of
    # the stall itself (the plant moved on for 30 ms: POSITION_INNOVATION)
    assert res.result.state == State.FAULT, _why(res)
    assert res.emulator.valve.state.name == "FAULT_DISABLED"
    events = res.summary["canopen_events"]
    assert any("EMCY 0x8250 (RPDO timeout)" in e for e in events), events


def test_with_a_sync_counter_the_devices_take_dlc_1_and_the_loop_closes():
    res = _run(0.5, config={**RELAXED, "canopen": {"sync_counter": 7, "heartbeat_factor": 10}})
    assert res.result.state == State.ACTIVE and res.result.fault_count == 0, _why(res)
    assert res.loop.peers.sync.sync.length == 1
    assert all(d.raw(0x1019) == 7 for d in res.emulator.devices.values())
    assert not any(d.emcy_codes for d in res.emulator.devices.values())
