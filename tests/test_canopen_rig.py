"""ehs-plant's CANopen rig held to a master built only from the canopen library (its
RemoteNode, SDO client, NMT and PDO API, not the project's code): it boots, configures
and reads the emulated valve and position transducer; the valve's RPDO event timer is its
command watchdog (FAULT + EMCY 0x8250), a wrong-length SYNC is an EMCY 0x8240, 0x6042
is honoured, PDOs flow only in OPERATIONAL.

The rig serves its bus from a thread of its own, on the real clock: each step waits for
what it needs (the device operational, the rig's count of SYNCs and RPDOs handled, the
PDOs received), never for a fixed time, so a loaded machine only takes longer. The
heartbeat watch alone is a wall-clock timer (``timing``)."""

from __future__ import annotations

import time

import can
import canopen
import pytest

from canopen_rig_fixtures import channel, close, rig_on
from firmware_sim.canopen_rig import eds_path
from realclock import wait_until

VALVE, LVDT = 0x20, 0x10
ACTIVE_WORD, DISABLED_WORD = 7, 1


def _until5(condition) -> bool:
    """The rig's thread within 5 s, polled every 2 ms."""
    return wait_until(condition, 5.0, 0.002)


@pytest.fixture
def bench():
    ch = channel()
    net = canopen.Network(can.Bus(interface="virtual", channel=ch))
    net.connect()
    valve = canopen.RemoteNode(VALVE, str(eds_path("valve")))
    lvdt = canopen.RemoteNode(LVDT, str(eds_path("lvdt")))
    net.add_node(valve)
    net.add_node(lvdt)
    rig = rig_on(ch)
    yield net, valve, lvdt, rig
    close(rig)
    net.disconnect()


def _operational(rig, role: str, value: bool = True) -> None:
    """Wait until the rig's ``role`` device took the NMT state the master sent."""
    assert _until5(lambda: rig.devices[role].operational == value), (role, value)


def _syncs(net, rig, n: int) -> None:
    """``n`` SYNCs, each handled by the rig before the next goes out."""
    for _ in range(n):
        before = rig.syncs
        net.sync.transmit()
        assert _until5(lambda b=before: rig.syncs > b), rig.syncs


def _boot(net, *nodes):
    """NMT reset communication (all nodes), then every node's boot-up (heartbeat
    callbacks: ``wait_for_bootup`` one node after the other would miss the second's)."""
    booted = set()
    for n in nodes:
        n.nmt.add_heartbeat_callback(lambda state, i=n.id: state == 0 and booted.add(i))
    net.nmt.send_command(0x82)
    end = time.monotonic() + 2
    while booted != {n.id for n in nodes} and time.monotonic() < end:
        time.sleep(0.005)
    assert booted == {n.id for n in nodes}


def _map(pdo, objects, trans_type, event_timer=None):
    """Map ``objects`` ((index, subindex) pairs) into ``pdo`` and save it by SDO."""
    pdo.clear()
    for index, sub in objects:
        pdo.add_variable(index, sub)
    pdo.trans_type = trans_type
    if event_timer is not None:
        pdo.event_timer = event_timer
    pdo.enabled = True
    pdo.save()


def _configure_valve(valve, device_mode=1, event_timer_ms=10):
    valve.sdo[0x6042].raw = device_mode
    valve.rpdo.read()
    valve.tpdo.read()
    _map(valve.rpdo[1], ((0x6040, 0), (0x6300, 1)), 255, event_timer_ms)
    _map(valve.tpdo[1], ((0x6041, 0), (0x6301, 1)), 1)


def _emcy_seen(node, code, timeout=1.0):
    """An EMCY ``code`` in the library's EMCY log of ``node`` within ``timeout``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if any(e.code == code for e in node.emcy.log):
            return True
        time.sleep(0.005)
    return False


def _cycle(net, valve, word, setpoint, n=1, rig=None):
    """``n`` cycles of SYNC then the valve's RPDO; with ``rig``, each handled by it (an
    operational valve's RPDO counted) before the next."""
    for _ in range(n):
        syncs, rpdos = (rig.syncs, rig.rpdos) if rig is not None else (0, 0)
        net.sync.transmit()
        r = valve.rpdo[1]
        r["Control word"].raw = word
        r["Spool position set-point.Set-point"].raw = setpoint
        r.transmit()
        if rig is None:
            time.sleep(0.002)
            continue
        counted = rig.valve_dev.operational
        assert _until5(lambda s=syncs, r=rpdos, c=counted: rig.syncs > s and (rig.rpdos > r or not c)), \
            (rig.syncs, rig.rpdos)


def test_an_independent_master_boots_configures_and_reads_the_valve(bench):
    net, valve, lvdt, rig = bench
    _boot(net, valve, lvdt)
    assert valve.sdo[0x1000].raw & 0xFFFF == 408
    assert lvdt.sdo[0x1000].raw & 0xFFFF == 406
    assert valve.sdo[0x1018][1].raw == rig.valve_dev.raw(0x1018, 1)
    _configure_valve(valve)
    valve.rpdo.read()
    assert [(v.index, v.subindex) for v in valve.rpdo[1].map] == [(0x6040, 0), (0x6300, 1)]
    assert valve.rpdo[1].event_timer == 10
    valve.nmt.state = "OPERATIONAL"
    _operational(rig, "valve")
    _cycle(net, valve, DISABLED_WORD, 0, 3, rig)
    _cycle(net, valve, ACTIVE_WORD, 8192, 30, rig)  # 50 %
    tpdo = valve.tpdo[1]
    net.sync.transmit()  # the status after the 30 commands
    tpdo.wait_for_reception(1)
    assert tpdo["Status word"].raw & 0x0F == 0b1111  # R M H D: DEVICE_MODE_ACTIVE
    assert tpdo["Spool position actual value.Actual value"].raw > 4000  # moving to 8192
    assert valve.sdo[0x6041].raw & 0x0F == 0b1111  # the same by SDO


def test_the_position_transducer_sends_on_sync_only_in_operational(bench):
    net, valve, lvdt, rig = bench
    _boot(net, valve, lvdt)
    lvdt.tpdo.read()
    assert [(v.index, v.subindex) for v in lvdt.tpdo[1].map] == [(0x6004, 0)]
    assert lvdt.sdo[0x6005][1].raw == 10  # nm per count
    got = []
    net.subscribe(0x190, lambda cid, data, ts: got.append(bytes(data)))
    _syncs(net, rig, 5)
    time.sleep(0.02)  # (what the rig sent is received by now on a quiet machine)
    assert got == []  # PRE-OPERATIONAL: no PDO
    lvdt.nmt.state = "OPERATIONAL"
    _operational(rig, "lvdt")
    _syncs(net, rig, 5)
    assert _until5(lambda: len(got) >= 5), got
    time.sleep(0.02)
    assert len(got) == 5 and all(len(d) == 4 for d in got)
    lvdt.nmt.state = "STOPPED"
    _operational(rig, "lvdt", False)
    n = len(got)
    _syncs(net, rig, 3)
    time.sleep(0.02)
    assert len(got) == n  # an NMT stop ends them


def test_the_rpdo_event_timer_is_the_command_watchdog(bench):
    net, valve, lvdt, rig = bench
    _boot(net, valve, lvdt)
    _configure_valve(valve, event_timer_ms=10)
    valve.nmt.state = "OPERATIONAL"
    _operational(rig, "valve")
    valve.emcy.reset()
    _cycle(net, valve, ACTIVE_WORD, 0, 5, rig)
    _syncs(net, rig, 15)  # lockstep: 10 SYNCs without a command trip it
    assert _emcy_seen(valve, 0x8250)
    valve.tpdo[1].wait_for_reception(1)
    assert valve.tpdo[1]["Status word"].raw & 0x0F == 0b0001  # FAULT_DISABLED (R = 0)


def test_a_sync_of_the_wrong_length_is_refused_with_an_emcy(bench):
    net, valve, lvdt, rig = bench
    _boot(net, valve, lvdt)
    valve.emcy.reset()
    net.send_message(0x080, b"\x01")  # 0x1019 = 0: DLC 0 only
    assert _emcy_seen(valve, 0x8240)
    valve.sdo[0x1019].raw = 5  # with a counter 1..5: DLC 1 only
    valve.emcy.reset()
    lvdt.emcy.reset()
    valve.nmt.state = "OPERATIONAL"  # (0x1019 is taken at NMT start)
    _operational(rig, "valve")
    syncs = rig.syncs
    net.send_message(0x080, b"\x01")  # a good one: the EMCY condition ends
    assert _until5(lambda: rig.syncs > syncs)
    assert not _emcy_seen(valve, 0x8240, 0.05)
    net.send_message(0x080, b"")
    assert _emcy_seen(valve, 0x8240)
    net.send_message(0x080, b"\x06")  # counter beyond 0x1019
    assert _until5(lambda: rig.valve_dev.sync_refused)


def test_device_mode_other_than_bus_ignores_the_bus_setpoint(bench):
    net, valve, lvdt, rig = bench
    _boot(net, valve, lvdt)
    _configure_valve(valve, device_mode=0)
    valve.nmt.state = "OPERATIONAL"
    _operational(rig, "valve")
    _cycle(net, valve, DISABLED_WORD, 0, 2, rig)
    _cycle(net, valve, ACTIVE_WORD, 8192, 30, rig)
    assert rig.emulator.valve.state.name == "ACTIVE"
    assert abs(rig.emulator.hydraulics.spool_pct) < 1e-6  # no set-point from the bus


def test_nmt_reset_communication_restores_the_default_mapping(bench):
    net, valve, lvdt, rig = bench
    _boot(net, valve, lvdt)
    _configure_valve(valve)
    _boot(net, valve, lvdt)
    valve.tpdo.read()
    assert [(v.index, v.subindex) for v in valve.tpdo[1].map] == [(0x6041, 0)]  # the EDS's


@pytest.mark.timing  # the valve's heartbeat consumer is a wall-clock timer
def test_the_valve_watches_the_masters_heartbeat(bench):
    """Heartbeats every 20 ms against a 300 ms consumer time keep the valve ACTIVE (a
    loaded machine's stall of the sending thread stays well inside it); when they stop,
    the valve faults with EMCY 0x8130, not before 300 ms after the last one."""
    net, valve, lvdt, rig = bench
    _boot(net, valve, lvdt)
    _configure_valve(valve)
    valve.sdo[0x1016][1].raw = (1 << 16) | 300  # node 1, 300 ms
    valve.nmt.state = "OPERATIONAL"
    _operational(rig, "valve")
    _cycle(net, valve, ACTIVE_WORD, 0, 3, rig)
    for _ in range(5):  # the master's heartbeat every 20 ms: healthy
        last = time.monotonic()  # (the rig hears it at this instant or later)
        net.send_message(0x701, b"\x05")
        _cycle(net, valve, ACTIVE_WORD, 0, 1, rig)
        time.sleep(0.018)
    assert rig.emulator.valve.state.name == "ACTIVE"
    # commands go on, the heartbeat stops (the event timer's 10 ms is served every cycle)
    assert _until5(lambda: (_cycle(net, valve, ACTIVE_WORD, 0, 1, rig),
                           valve.emcy.log and any(e.code == 0x8130 for e in valve.emcy.log))[1])
    assert time.monotonic() - last >= 0.3
    assert rig.emulator.valve.state.name == "FAULT_DISABLED"
    assert 0x8250 not in rig.valve_dev.emcy_codes  # one EMCY, the heartbeat's


def test_ehs_plant_profile_canopen_serves_the_devices(capsys):
    """``ehs-plant --profile canopen`` (its main, in this thread) answers a master in
    another: boot-ups after an NMT reset, identity by SDO, then a clean exit."""
    import threading

    from firmware_sim.cli import main

    ch = channel()
    found = {}

    def master():
        net = canopen.Network(can.Bus(interface="virtual", channel=ch))
        net.connect()
        try:
            valve = canopen.RemoteNode(VALVE, str(eds_path("valve")))
            lvdt = canopen.RemoteNode(LVDT, str(eds_path("lvdt")))
            net.add_node(valve)
            net.add_node(lvdt)
            end = time.monotonic() + 20
            while time.monotonic() < end and "valve" not in found:
                try:
                    _boot(net, valve, lvdt)
                    found["valve"] = valve.sdo[0x1000].raw
                    found["lvdt"] = lvdt.sdo[0x1000].raw
                except (AssertionError, canopen.SdoCommunicationError):
                    time.sleep(0.2)  # the plant is still starting
        finally:
            net.disconnect()

    t = threading.Thread(target=master, daemon=True)
    t.start()
    rc = main(["-i", "virtual", "-c", ch, "--profile", "canopen", "--mode", "lockstep",
               "--duration", "4", "--quiet"])
    t.join(20)
    assert rc == 0
    assert found == {"valve": 0x198, "lvdt": 0x80196}
