"""Lockstep mode: the emulator's plant equals the offline plant for the same commands and
latency split; the command watchdog; status/heartbeat frames on the bus."""

import math

import can
import numpy as np
import pytest

from ehs_rt.can import load_codecs
from ehs_rt.physics import DisturbanceParams, Plant, PlantParams
from firmware_sim import (DeviceState, Emulator, EmulatorConfig, FaultCode, SensorConfig,
                          ValveConfig)
from firmware_sim.scripted import ScriptedController

T, L = 1e-3, 4e-4


@pytest.fixture
def buses(virtual_channel):
    """The emulator's and the scripted controller's bus on one virtual channel."""
    emu_bus = can.Bus(interface="virtual", channel=virtual_channel)
    ctl_bus = can.Bus(interface="virtual", channel=virtual_channel)
    yield emu_bus, ctl_bus
    emu_bus.shutdown()
    ctl_bus.shutdown()


def _quantised_pct(codecs, pct):
    """The spool setpoint [%] the valve decodes from a Valve_Command carrying ``pct``."""
    c = codecs["Valve_Command"]
    c.set(ControlWord=7, SpoolSetpoint=pct, HoldSetpoint=0.0)
    data = bytes(c.pack(0))
    assert c.unpack(data) == 0
    return c.values[c.index("SpoolSetpoint")]


@pytest.mark.parametrize("valve", [
    ValveConfig(spool_model="ideal"),
    ValveConfig(),  # the default 150 Hz spool
    ValveConfig(natural_frequency_hz=90.0, damping=0.5, stroke_limit_pct=40.0,
                slew_limit_pct_per_ms=3.0),
], ids=["ideal", "second_order", "limited"])
def test_lockstep_trajectory_equals_offline_plant_over_the_virtual_bus(buses, valve):
    """Acceptance: scripted SYNC/command sequence through the emulator's own thread; its
    true state and spool at each sample equal Plant (the offline sim's valve and plant)
    integrated offline with [t_k, t_k + L) on the old command and [t_k + L, t_k+1) on
    command k (1e-9 relative, before quantisation)."""
    plant_params = PlantParams(m=35.0, B=100.0)  # not the defaults: [plant] really reaches it
    dist = DisturbanceParams(d1_amplitude=150.0, d1_frequency=3.0)
    cfg = EmulatorConfig(mode="lockstep", period_s=T, latency_s=L, valve=valve,
                         sensors=SensorConfig(paper_noise=False, position_noise_m=0.0,
                                              pressure_noise_pa=0.0))
    emu_bus, ctl_bus = buses
    codecs = load_codecs()
    emu = Emulator(emu_bus, config=cfg, plant_params=plant_params, disturbance=dist)
    ctl = ScriptedController(ctl_bus)
    n = 600
    commands = [30.0 * math.sin(2 * math.pi * 1.7 * k * T) + 5.0 * math.cos(11.0 * k * T)
                for k in range(n)]
    lvdt = []
    emu.start()
    try:
        for k in range(n):
            ctl.sync(k)
            frame = ctl.wait_for("LVDT_Position", timeout=5.0, Counter=k & 0xFF)
            assert frame is not None, f"no LVDT_Position for SYNC {k}"
            lvdt.append(frame["Position"])
            ctl.command(7, commands[k], 0.0, counter=k)
        ctl.sync(n)
        assert ctl.wait_for("LVDT_Position", timeout=5.0, Counter=n & 0xFF) is not None
    finally:
        emu.stop()
    assert emu.error is None
    trace = emu.trace_array()
    assert trace.shape[0] == n + 1

    offline = Plant(plant_params, dist, valve=valve)
    u_old = np.zeros(1)
    ref = np.zeros((n + 1, 3))
    spool_pct = np.zeros(n + 1)
    for k in range(n + 1):
        ref[k] = offline.x[0]
        spool_pct[k] = offline.spool[0, 0] * 100.0 / plant_params.u_max
        if k == n:
            break
        u_new = np.array([_quantised_pct(codecs, commands[k]) * plant_params.u_max / 100.0])
        offline.advance(L, u_old)
        offline.advance(T - L, u_new)
        u_old = u_new
    np.testing.assert_allclose(trace[:, 0], np.arange(n + 1) * T, rtol=0, atol=1e-12)
    for j, col in enumerate((1, 2, 3)):
        scale = np.max(np.abs(ref[:, j]))
        assert scale > 0
        np.testing.assert_allclose(trace[:, col], ref[:, j], rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(trace[:, 5], spool_pct, rtol=0, atol=1e-9 * 100.0)
    if valve.ideal:  # bit for bit: the sim and the emulator run the same integrator
        np.testing.assert_array_equal(trace[:, 1:4], ref)
    # the plant really moved, and the bus carried it quantised to 10 nm
    assert np.max(np.abs(ref[:, 0])) > 1e-3
    np.testing.assert_allclose(lvdt, ref[:n, 0], rtol=0, atol=0.5e-8 + 1e-15)
    assert emu.stats.rejected_total == 0
    assert emu.stats.commands == n


def _drive(emu, ctl, k, now, cw=None, pct=0.0, hold=0.0, counter=None):
    emu.handle(ctl.sync_message(k), now)
    if cw is not None:
        emu.handle(ctl.command_message(cw, pct, hold, k if counter is None else counter), now)


def test_watchdog_ten_cycles_to_fault_disabled_latched_until_r_bit(buses):
    cfg = EmulatorConfig(mode="lockstep", valve=ValveConfig(failsafe_pct=-5.0, spool_model="ideal"))
    emu_bus, ctl_bus = buses
    emu = Emulator(emu_bus, config=cfg)
    ctl = ScriptedController(ctl_bus)
    now = 0.0
    for k in range(20):  # commands 0..19, ACTIVE at 40 %
        _drive(emu, ctl, k, now, cw=7, pct=40.0)
        now += T
    emu.handle(ctl.sync_message(20), now)  # applies command 19
    assert emu.valve.state == DeviceState.ACTIVE
    assert emu.hydraulics.spool_pct == pytest.approx(40.0, abs=0.1)
    states = []
    for k in range(21, 31):  # no commands from 20 on
        now += T
        emu.handle(ctl.sync_message(k), now)
        states.append(emu.valve.state)
    # ten cycles without a command (20..29): FAULT_DISABLED at SYNC 30, not before
    assert states[:-1] == [DeviceState.ACTIVE] * 9
    assert states[-1] == DeviceState.FAULT_DISABLED
    assert emu.valve.fault_code == FaultCode.COMMAND_WATCHDOG
    for k in range(31, 60):  # commands resume: still latched, spool at fail-safe
        now += T
        _drive(emu, ctl, k, now, cw=7, pct=40.0)
        assert emu.valve.state == DeviceState.FAULT_DISABLED
    assert emu.hydraulics.spool_pct == pytest.approx(-5.0, abs=0.01)
    ctl.drain()
    status = ctl.received["Valve_Status"][-1]
    assert status["DeviceState"] == DeviceState.FAULT_DISABLED
    assert status["FaultCode"] == FaultCode.COMMAND_WATCHDOG
    assert status["SpoolActual"] == pytest.approx(-5.0, abs=0.01)
    now += T
    _drive(emu, ctl, 60, now, cw=15, pct=40.0)  # R bit 0 -> 1
    for k in range(61, 64):
        now += T
        _drive(emu, ctl, k, now, cw=7, pct=40.0)
    assert emu.valve.state == DeviceState.ACTIVE
    assert emu.valve.fault_code == FaultCode.NONE
    assert emu.hydraulics.spool_pct == pytest.approx(40.0, abs=0.1)


def test_invalid_commands_are_counted_ignored_and_end_in_command_e2e(buses):
    emu_bus, ctl_bus = buses
    emu = Emulator(emu_bus, mode="lockstep")
    ctl = ScriptedController(ctl_bus)
    now = 0.0
    for k in range(5):
        _drive(emu, ctl, k, now, cw=7, pct=20.0)
        now += T
    # a repeated counter, a bad CRC, an out-of-range setpoint (raw 20000 > 16384)
    emu.handle(ctl.command_message(7, 90.0, counter=4), now)
    emu.handle(ctl.command_message(7, 90.0, counter=5, corrupt_crc=True), now)
    bad = ctl.command_message(7, 0.0, counter=6)
    data = bytearray(bad.data)
    data[2:4] = (20000).to_bytes(2, "little")
    c = load_codecs()["Valve_Command"]
    from ehs_rt.can import e2e_crc
    data[7] = e2e_crc(c.frame_id, data)
    emu.handle(can.Message(arbitration_id=c.frame_id, data=bytes(data), is_extended_id=False), now)
    emu.handle(can.Message(arbitration_id=c.frame_id, data=b"\x07\x00", is_extended_id=False), now)
    assert emu.stats.rejects == {"COUNTER": 1, "CRC": 1, "RANGE": 1, "DLC": 1}
    assert emu.valve.rejects == 4
    assert emu.valve.spool_setpoint == pytest.approx(20.0, abs=0.01)  # ignored
    for k in range(5, 16):  # only invalid commands from now on
        emu.handle(ctl.sync_message(k), now)
        emu.handle(ctl.command_message(7, 20.0, counter=k, corrupt_crc=True), now)
        now += T
    assert emu.valve.state == DeviceState.FAULT_DISABLED
    assert emu.valve.fault_code == FaultCode.COMMAND_E2E
    for k in range(16, 30):
        emu.handle(ctl.sync_message(k), now)
        now += T
    ctl.drain()
    assert ctl.received["Valve_Status"][-1]["CommandRejects"] == 4 + 11


def test_sync_answers_status_every_ten_cycles_and_heartbeats(buses):
    emu_bus, ctl_bus = buses
    emu = Emulator(emu_bus, mode="lockstep")
    ctl = ScriptedController(ctl_bus)
    for k in range(300):
        emu.handle(ctl.sync_message(k), 0.01 * k)  # 10 ms of wall clock per SYNC
    ctl.drain()
    r = ctl.received
    assert [f["Counter"] for f in r["LVDT_Position"]] == [k & 0xFF for k in range(300)]
    assert [f["Counter"] for f in r["Pressure"]] == [k & 0xFF for k in range(300)]
    assert len(r["Valve_Status"]) == 30  # 100 Hz of simulated time
    assert [f["Counter"] for f in r["Valve_Status"]] == list(range(30))
    for name in ("Heartbeat_LVDT", "Heartbeat_Pressure", "Heartbeat_Valve"):
        states = [f["NMTState"] for f in r[name]]
        assert states[0] == 0 and set(states[1:]) == {5}  # BOOTUP, then OPERATIONAL
        assert 28 <= len(states) <= 31  # 10 Hz of wall clock over 2.99 s
    assert not ctl.bad
    p = r["Pressure"][0]  # at rest, with the default sensor's 10 kPa RMS of noise
    assert p["P_A"] == pytest.approx(3.5e6, abs=6e4) and p["P_B"] == pytest.approx(3.5e6, abs=6e4)
    assert p["P_S"] == pytest.approx(7e6, abs=6e4)


@pytest.mark.parametrize("check", [True, False])
def test_the_valve_rejects_only_a_repeated_command_counter(buses, check):
    """docs/can.md "Counters": a gap, a jump and a restart at 0 are accepted (the newest
    command counts; loss is the watchdog's business), a repeat is rejected; and
    [valve] counter_check = false accepts the repeat too."""
    emu_bus, ctl_bus = buses
    emu = Emulator(emu_bus, config=EmulatorConfig(mode="realtime",
                                                  valve=ValveConfig(counter_check=check)))
    ctl = ScriptedController(ctl_bus)
    counters = [200, 201, 203, 250, 0, 0, 1]  # first any, gap, jump, restart, repeat, +1
    for i, n in enumerate(counters):
        emu.handle(ctl.command_message(3, 0.0, 10.0 + i, counter=n), 0.001 * i)
    rejected = {"COUNTER": 1} if check else {}
    assert emu.stats.rejects == rejected
    assert emu.stats.commands == len(counters) - (1 if check else 0)
    assert emu.valve.hold_setpoint == pytest.approx(16.0, abs=0.01)  # the last one applied
