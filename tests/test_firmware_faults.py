"""Fault injection: the syntax, and for every kind its effect on the bus."""

import math

import can
import numpy as np
import pytest

from firmware_sim import (DeviceState, Emulator, EmulatorConfig, FaultCode, FaultSyntaxError,
                          SensorConfig, ValveConfig, parse_fault)
from firmware_sim.scripted import ScriptedController

T = 1e-3

#: no noise at all (the quantisation stays)
QUIET = SensorConfig(paper_noise=False, position_noise_m=0.0, pressure_noise_pa=0.0)


@pytest.mark.parametrize("spec,want", [
    ("lvdt:drop=0.1", ("lvdt", "drop", 0.1, 0.0, math.inf)),
    ("pressure:burst=20@3", ("pressure", "burst", 20.0, 3.0, math.inf)),
    ("lvdt:delay=600us", ("lvdt", "delay", 6e-4, 0.0, math.inf)),
    ("valve:crc@1+50ms", ("valve", "crc", 1.0, 1.0, 0.05)),
    ("lvdt:crc=0.25", ("lvdt", "crc", 0.25, 0.0, math.inf)),
    ("lvdt:counter", ("lvdt", "counter", 1.0, 0.0, math.inf)),
    ("lvdt:counter=2", ("lvdt", "counter", 2.0, 0.0, math.inf)),
    ("LVDT:Freeze@2+0.5s", ("lvdt", "freeze", 0.0, 2.0, 0.5)),
    ("lvdt:stop@1.5", ("lvdt", "stop", 0.0, 1.5, math.inf)),
    ("lvdt:sensorfault", ("lvdt", "sensorfault", 0.0, 0.0, math.inf)),
    ("valve:stuck=30@2", ("valve", "stuck", 30.0, 2.0, math.inf)),
])
def test_fault_syntax(spec, want):
    f = parse_fault(spec)
    assert (f.target, f.kind, f.value, f.start, f.duration) == pytest.approx(want)


@pytest.mark.parametrize("spec,message", [
    ("lvdt", "is not NODE:KIND"),
    ("motor:drop=0.1", "unknown node 'motor'; valid: lvdt, pressure, valve"),
    ("lvdt:dorp=0.1", "unknown kind 'dorp'; valid: drop, burst"),
    ("lvdt:drop", "'drop' needs a value"),
    ("lvdt:drop=1.5", "probability 1.5 must be in (0, 1]"),
    ("lvdt:drop=abc", "value 'abc' is not a number"),
    ("lvdt:burst=2.5", "whole number of frames"),
    ("lvdt:stuck", "'stuck' does not apply to lvdt; it applies to valve"),
    ("valve:freeze", "'freeze' does not apply to valve"),
    ("lvdt:freeze=3", "'freeze' takes no value"),
    ("lvdt:delay=soon", "delay 'soon' is not a time"),
    ("lvdt:stop@later", "start 'later' is not a time"),
    ("lvdt:stop@1+0", "duration must be > 0"),
    ("valve:stuck=150", "must be -100..100"),
    ("lvdt:counter=0", "counter offset 0 must be 1..255"),
])
def test_bad_fault_syntax_names_the_problem(spec, message):
    with pytest.raises(FaultSyntaxError) as exc:
        parse_fault(spec)
    assert message in str(exc.value)


@pytest.fixture
def run(virtual_channel):
    """run(faults, cycles, **cfg) -> (emulator, controller with every frame decoded):
    lockstep, valve ACTIVE at a 30 % spool so the plant moves; 10 ms wall clock per SYNC."""
    buses = []

    def go(faults, cycles=300, spool=30.0, commands=True, **cfg):
        b1 = can.Bus(interface="virtual", channel=virtual_channel + str(len(buses)))
        b2 = can.Bus(interface="virtual", channel=virtual_channel + str(len(buses)))
        buses.extend((b1, b2))
        emu = Emulator(b1, config=EmulatorConfig(mode="lockstep", **cfg),
                       faults=[parse_fault(f) for f in faults])
        ctl = ScriptedController(b2)
        for k in range(cycles):
            now = 0.01 * k
            emu.handle(ctl.sync_message(k), now)
            emu.tick(now + 0.005)
            if commands:
                emu.handle(ctl.command_message(7, spool, 0.0, counter=k), now + 0.001)
            ctl.drain()
        return emu, ctl

    yield go
    for b in buses:
        b.shutdown()


def _counters(ctl, name):
    return [f["Counter"] for f in ctl.received[name]]


def test_no_fault_baseline(run):
    emu, ctl = run([])
    assert _counters(ctl, "LVDT_Position") == [k & 0xFF for k in range(300)]
    assert not ctl.bad and emu.stats.dropped == 0


def test_drop_probability(run):
    emu, ctl = run(["lvdt:drop=0.3"], cycles=1000)
    n = len(ctl.received["LVDT_Position"])
    assert 600 < n < 800  # 700 expected, binomial sd 14.5
    assert len(ctl.received["Pressure"]) == 1000  # only the LVDT node is affected
    assert emu.stats.dropped == 1000 - n


def test_drop_burst_loses_exactly_n_consecutive_frames_from_start(run):
    emu, ctl = run(["pressure:burst=20@0.1"])
    got = _counters(ctl, "Pressure")
    missing = sorted(set(k & 0xFF for k in range(300)) - set(got))
    assert missing == list(range(100, 120))  # t = 0.1 s is SYNC 100 in lockstep
    assert len(ctl.received["LVDT_Position"]) == 300


def test_delay_sends_late_on_the_wall_clock(virtual_channel):
    b1 = can.Bus(interface="virtual", channel=virtual_channel)
    b2 = can.Bus(interface="virtual", channel=virtual_channel)
    try:
        emu = Emulator(b1, mode="lockstep", faults=[parse_fault("lvdt:delay=2ms")])
        ctl = ScriptedController(b2)
        emu.handle(ctl.sync_message(0), 10.0)
        ctl.drain()
        assert "LVDT_Position" not in ctl.received and len(ctl.received["Pressure"]) == 1
        emu.tick(10.0019)
        ctl.drain()
        assert "LVDT_Position" not in ctl.received
        assert emu.next_due(10.0019) == pytest.approx(10.002)  # the thread wakes for it
        emu.tick(10.0021)
        ctl.drain()
        assert _counters(ctl, "LVDT_Position") == [0]
    finally:
        b1.shutdown()
        b2.shutdown()


def test_corrupt_crc_always_or_with_probability(run):
    emu, ctl = run(["valve:crc"])
    assert "Valve_Status" not in ctl.received
    assert ctl.bad["Valve_Status"] == ["CRC"] * 30
    emu, ctl = run(["lvdt:crc=0.5@0.1"], cycles=400)
    bad = len(ctl.bad["LVDT_Position"])
    assert 100 < bad < 200  # 150 of the 300 frames after t = 0.1 s
    assert emu.stats.rejected_total == 0  # the emulator's own receive side is unaffected
    assert _counters(ctl, "LVDT_Position")[:100] == list(range(100))


def test_wrong_counter_with_valid_crc(run):
    emu, ctl = run(["lvdt:counter=2@0.05+0.01"], cycles=100)
    got = _counters(ctl, "LVDT_Position")
    want = [(k + 2) & 0xFF if 50 <= k < 60 else k for k in range(100)]
    assert got == want and not ctl.bad


def test_freeze_keeps_the_value_while_the_plant_moves(run):
    emu, ctl = run(["lvdt:freeze@0.1+0.1", "pressure:freeze@0.1"],
                   sensors=QUIET)
    pos = np.array([f["Position"] for f in ctl.received["LVDT_Position"]])
    tr = emu.trace_array()
    assert np.ptp(pos[100:200]) == 0.0 and np.ptp(tr[100:200, 1]) > 1e-4
    assert pos[200] == pytest.approx(tr[200, 1], abs=1e-8)  # thawed
    pa = np.array([f["P_A"] for f in ctl.received["Pressure"]])
    assert np.ptp(pa[100:]) == 0.0 and np.ptp(pa[:100]) > 0.0
    assert _counters(ctl, "LVDT_Position") == [k & 0xFF for k in range(300)]  # frames fresh


def test_stop_silences_node_frames_and_heartbeat(run):
    emu, ctl = run(["lvdt:stop@1.0"], cycles=2000)  # 20 s of wall clock, 2 s simulated
    assert _counters(ctl, "LVDT_Position")[-1] == (999 & 0xFF)
    assert len(ctl.received["LVDT_Position"]) == 1000
    hb_t = [f["_t"] for f in ctl.received["Heartbeat_LVDT"]]
    hb_p = [f["_t"] for f in ctl.received["Heartbeat_Pressure"]]
    assert len(hb_t) < 0.6 * len(hb_p)  # heartbeats stopped with the node
    assert len(ctl.received["Pressure"]) == 2000


def test_sensorfault_bit(run):
    emu, ctl = run(["lvdt:sensorfault@0.02"], cycles=40)
    bits = [f["SensorFault"] for f in ctl.received["LVDT_Position"]]
    assert bits == [0] * 20 + [1] * 20


def test_stuck_spool_shows_on_the_bus_and_trips_spool_stuck(run):
    emu, ctl = run(["valve:stuck=-40@0.1"], cycles=300,
                   valve=ValveConfig(deviation_limit_pct=10.0, deviation_time_s=0.02))
    st = ctl.received["Valve_Status"]
    spool = [f["SpoolActual"] for f in st]
    assert spool[5] == pytest.approx(30.0, abs=0.01)
    assert all(s == pytest.approx(-40.0, abs=0.01) for s in spool[11:])
    states = [f["DeviceState"] for f in st]
    assert states[9] == DeviceState.ACTIVE
    # detected after deviation_time (20 ms): FAULT_DISABLED with SPOOL_STUCK from ~t = 0.12 s
    assert states[13:] == [DeviceState.FAULT_DISABLED] * (len(states) - 13)
    assert st[-1]["FaultCode"] == FaultCode.SPOOL_STUCK
    assert emu.valve.fault_code == FaultCode.SPOOL_STUCK
