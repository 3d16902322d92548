"""Real-time mode: the plant follows the wall clock, a command acts when it is received,
the 10 ms watchdog, 100 Hz Valve_Status, cyclic sensors, EStop, noise, the thread."""

import math
import time

import can
import numpy as np
import pytest

from ehs_rt.physics import Plant
from ehs_rt.physics.noise import paper_noise
from firmware_sim import DeviceState, Emulator, EmulatorConfig, FaultCode, SensorConfig, ValveConfig
from firmware_sim.scripted import ScriptedController

IDEAL = ValveConfig(spool_model="ideal")

#: no noise at all (the quantisation stays)
QUIET = SensorConfig(paper_noise=False, position_noise_m=0.0, pressure_noise_pa=0.0)


@pytest.fixture
def rig(virtual_channel):
    buses = [can.Bus(interface="virtual", channel=virtual_channel) for _ in range(2)]
    made = []

    def make(**cfg):
        config = EmulatorConfig(mode="realtime", **cfg)
        emu = Emulator(buses[0], config=config)
        made.append(emu)
        return emu, ScriptedController(buses[1])

    yield make
    for emu in made:
        emu.stop()
    for b in buses:
        b.shutdown()


def test_command_takes_effect_at_its_reception_instant(rig):
    emu, ctl = rig(valve=IDEAL, sensors=QUIET)
    t0 = 100.0  # wall clock [s] of the first SYNC: the plant's t = 0
    emu.handle(ctl.sync_message(0), t0)
    emu.handle(ctl.command_message(7, 50.0, counter=0), t0 + 3.3e-4)
    emu.handle(ctl.sync_message(1), t0 + 1e-3)
    emu.handle(ctl.command_message(7, -25.0, counter=1), t0 + 1.55e-3)  # exact in counts
    emu.handle(ctl.sync_message(2), t0 + 2e-3)
    ref = Plant(valve=IDEAL)
    for dt, pct in ((3.3e-4, 0.0), (1e-3 - 3.3e-4, 50.0), (5.5e-4, 50.0), (4.5e-4, -25.0)):
        ref.advance(dt, np.array([pct * 10.0 / 100.0]))
    np.testing.assert_allclose(emu.plant.x, ref.x, rtol=1e-9, atol=1e-15)
    assert emu.t == pytest.approx(2e-3, abs=1e-12)


def _ten_commanded_cycles(emu, ctl) -> float:
    """SYNC and a valid ACTIVE command (25 %) each millisecond from t = 5 s, 10 times:
    returns the instant [s] of the last command (the watchdog runs from there)."""
    now = 5.0
    for k in range(10):
        emu.handle(ctl.sync_message(k), now)
        emu.handle(ctl.command_message(7, 25.0, counter=k), now + 3e-4)
        now += 1e-3
    return now - 1e-3 + 3e-4


def test_realtime_watchdog_fires_after_10_ms_and_latches(rig):
    emu, ctl = rig(valve=ValveConfig(failsafe_pct=-3.0))
    last = _ten_commanded_cycles(emu, ctl)
    emu.tick(last + 0.0099)
    assert emu.valve.state == DeviceState.ACTIVE
    emu.tick(last + 0.0101)
    assert emu.valve.state == DeviceState.FAULT_DISABLED
    assert emu.valve.fault_code == FaultCode.COMMAND_WATCHDOG
    assert emu.t == pytest.approx(last + 0.010 - 5.0, abs=1e-9)  # spool left at the deadline
    emu.handle(ctl.command_message(7, 25.0, counter=11), last + 0.012)
    emu.tick(last + 0.03)
    assert emu.valve.state == DeviceState.FAULT_DISABLED
    assert emu.hydraulics.spool_pct == pytest.approx(-3.0, abs=1e-3)
    emu.handle(ctl.command_message(15, 25.0, counter=12), last + 0.031)
    assert emu.valve.state == DeviceState.ACTIVE


def test_a_command_after_the_watchdog_ran_out_does_not_save_it(rig):
    """Nothing reached the valve node for 30 ms (its timers are served on the next frame,
    as with a synchronous bus): the watchdog fired at its deadline, before the late command
    that arrives then, which a faulted valve does not follow."""
    emu, ctl = rig(valve=ValveConfig(failsafe_pct=-3.0))
    last = _ten_commanded_cycles(emu, ctl)
    emu.handle(ctl.command_message(7, 25.0, counter=10), last + 0.030)
    assert emu.valve.state == DeviceState.FAULT_DISABLED
    assert emu.valve.fault_code == FaultCode.COMMAND_WATCHDOG
    emu.tick(last + 0.035)
    assert emu.hydraulics.spool_pct == pytest.approx(-3.0, abs=1e-3)  # the fail-safe


def test_valve_status_100_hz_and_heartbeats_10_hz_of_wall_clock(rig):
    emu, ctl = rig()
    emu.handle(ctl.sync_message(0), 0.0)
    for i in range(1, 1001):
        emu.tick(i * 1e-3)
    ctl.drain()
    assert len(ctl.received["Valve_Status"]) == pytest.approx(101, abs=1)
    assert len(ctl.received["Heartbeat_Valve"]) == pytest.approx(11, abs=1)
    assert len(ctl.received["LVDT_Position"]) == 1  # SYNC-triggered sensors: only on SYNC
    assert emu.t == pytest.approx(1.0, abs=0.011)  # the plant keeps up (status ticks advance it)


def test_cyclic_sensors_send_on_their_own_timer_without_sync(rig):
    emu, ctl = rig(sensors=SensorConfig(trigger="cyclic", cycle_time_s=2e-3))
    for i in range(0, 201):
        emu.tick(1.0 + i * 1e-3)
    ctl.drain()
    counters = [f["Counter"] for f in ctl.received["LVDT_Position"]]
    assert counters == list(range(len(counters))) and len(counters) == pytest.approx(100, abs=1)
    assert len(ctl.received["Pressure"]) == len(counters)


def test_cyclic_trigger_is_refused_in_lockstep(virtual_channel):
    from ehs_rt.config import ConfigError
    bus = can.Bus(interface="virtual", channel=virtual_channel)
    try:
        with pytest.raises(ConfigError, match="cyclic"):
            Emulator(bus, config=EmulatorConfig(sensors=SensorConfig(trigger="cyclic")),
                     mode="lockstep")
    finally:
        bus.shutdown()


def test_estop_stop_latches_and_reset_clears(rig):
    emu, ctl = rig()
    emu.handle(ctl.sync_message(0), 0.0)
    emu.handle(ctl.command_message(7, 10.0, counter=0), 1e-4)
    emu.handle(ctl.estop_message(1), 2e-4)
    assert (emu.valve.state, emu.valve.fault_code) == (DeviceState.FAULT_DISABLED, FaultCode.ESTOP)
    emu.handle(ctl.command_message(7, 10.0, counter=1), 1e-3)
    assert emu.valve.state == DeviceState.FAULT_DISABLED
    emu.handle(ctl.estop_message(2), 2e-3)
    assert emu.valve.state == DeviceState.DISABLED
    emu.handle(ctl.command_message(7, 10.0, counter=2), 3e-3)
    assert emu.valve.state == DeviceState.ACTIVE


def test_paper_noise_and_white_noise_on_request(rig):
    emu, ctl = rig(sensors=SensorConfig(position_noise_m=0.0, pressure_noise_pa=0.0))
    for k in range(400):
        emu.handle(ctl.sync_message(k), 1.0 + k * 5e-3)
    ctl.drain()
    tr = emu.trace_array()
    ys = np.array([f["Position"] for f in ctl.received["LVDT_Position"]])
    want = tr[:, 1] + np.array([paper_noise(1, t) for t in tr[:, 0]])
    np.testing.assert_allclose(ys, want, rtol=0, atol=0.5e-8 + 1e-15)
    assert np.max(np.abs(ys - tr[:, 1])) > 5e-7  # the noise is there (1 um amplitude)

    emu2, ctl2 = rig(sensors=SensorConfig(paper_noise=False, position_noise_m=2e-6))
    ctl.drain()
    for k in range(2000):
        emu2.handle(ctl2.sync_message(k), 50.0 + k * 1e-3)
    ctl2.drain()
    tr2 = emu2.trace_array()
    ys2 = np.array([f["Position"] for f in ctl2.received["LVDT_Position"]])
    assert np.std(ys2 - tr2[:, 1]) == pytest.approx(2e-6, rel=0.1)


def test_out_of_range_position_is_flagged_and_clamped(rig):
    emu, ctl = rig(sensors=SensorConfig(paper_noise=False, position_noise_m=0.0,
                                        pressure_noise_pa=0.0, lvdt_range_m=1e-4))
    emu.handle(ctl.sync_message(0), 0.0)
    emu.handle(ctl.command_message(7, 100.0, counter=0), 0.0)
    for k in range(1, 100):
        emu.handle(ctl.sync_message(k), k * 1e-3)
    ctl.drain()
    last = ctl.received["LVDT_Position"][-1]
    assert emu.plant.x[0, 0] > 1e-4
    assert last["OutOfRange"] == 1 and last["Position"] == pytest.approx(1e-4)
    assert ctl.received["LVDT_Position"][0]["OutOfRange"] == 0


@pytest.mark.timing
def test_thread_answers_every_sync_and_follows_the_wall_clock(rig):
    # a generous watchdog: this machine's 2 shared cores give the script gaps of 15+ ms
    emu, ctl = rig(valve=ValveConfig(watchdog_s=0.3))
    emu.start()
    t_first = time.monotonic()
    n = 200
    for k in range(n):
        ctl.sync(k)
        assert ctl.wait_for("LVDT_Position", timeout=2.0, Counter=k & 0xFF) is not None
        ctl.command(7 if k else 1, 5.0, counter=k)
        time.sleep(1e-3)
    elapsed = time.monotonic() - t_first
    state_while_commanded = emu.valve.state
    time.sleep(0.6)  # silence: the thread's own timer must trip the watchdog
    t_stop = time.monotonic() - t_first
    emu.stop()
    assert emu.error is None
    assert emu.stats.syncs == n and emu.stats.commands == n
    assert emu.stats.rejected_total == 0
    assert state_while_commanded == DeviceState.ACTIVE
    assert (emu.valve.state, emu.valve.fault_code) == (DeviceState.FAULT_DISABLED,
                                                       FaultCode.COMMAND_WATCHDOG)
    assert elapsed < emu.t < t_stop + 0.05  # the plant's clock is the wall clock since SYNC 0
    assert emu.stats.work.count == n and math.isfinite(emu.stats.work.percentile(99))


def test_a_node_in_its_own_thread_samples_at_the_sync_s_arrival_not_its_receipt():
    """The sensors sample when SYNC reaches them: a thread (or process) that got the frame
    late (the GIL, the scheduler) still samples at the frame's bus timestamp, carried onto
    the monotonic clock; other frames, and a timestamp of another clock, keep the receipt.
    (Sampling at the receipt put 0.47 V RMS of command change on the real-time demo with
    --emulator-thread, e1 3-4x the in-loop emulator's; at the arrival 0.05 V, the same.)"""
    from firmware_sim.emulator import ARRIVAL_MAX_AGE_S, sync_arrival

    sync = can.Message(arbitration_id=0x080, data=[1], is_extended_id=False)
    now = time.monotonic()
    sync.timestamp = time.time() - 3e-4  # sent 0.3 ms before this receipt
    assert now - sync_arrival(sync, now, 0x080) == pytest.approx(3e-4, abs=2e-4)
    assert sync_arrival(sync, now, 0x081) == now  # not the SYNC: received now
    for stamp in (0.0, time.time() - 2 * ARRIVAL_MAX_AGE_S, time.time() + 1.0):
        sync.timestamp = stamp
        assert sync_arrival(sync, now, 0x080) == now, stamp


def test_the_emulator_thread_hands_a_sync_its_arrival(rig, monkeypatch):
    """Emulator.run: the instant it handles a SYNC with is the frame's arrival."""
    emu, ctl = rig(valve=IDEAL, sensors=QUIET)
    seen = []
    sync = ctl.sync_message(0)
    sync.timestamp = time.time() - 5e-3  # on the wire 5 ms before the thread takes it
    frames = iter([sync])

    def recv(timeout=None):
        msg = next(frames, None)
        if msg is None:
            emu.stop()
        return msg

    monkeypatch.setattr(emu.bus, "recv", recv)
    monkeypatch.setattr(emu, "handle", lambda msg, now: seen.append((msg, now, time.monotonic())))
    emu.run(duration=1.0)
    (msg, now, after), = seen
    assert after - now == pytest.approx(5e-3, abs=2e-3)
