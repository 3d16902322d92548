"""The controller's CANopen start-up (ehs_rt.runtime.canopen_startup) against the emulated
rig: it configures every device, reads the mappings back and compiles the loop's codecs
from them; each start-up fault (a node missing, a wrong device type, an SDO abort, a
mapping that reads back differently) stops it with one line naming the node and the
cause, before any PDO (no SYNC, no valve command) is on the bus."""

from __future__ import annotations

import can
import pytest

from canopen_rig_fixtures import channel, close, rig_on
from ehs_rt.can import load_codecs
from ehs_rt.can.canopen import PositionPdo, PressurePdo, SyncCodec, ValveCommandPdo, ValveStatusPdo
from ehs_rt.runtime.canopen_settings import canopen_settings
from ehs_rt.runtime.canopen_startup import StartupError, make_plan, planned_codecs, start_canopen

PDO_IDS = {0x080, 0x220, 0x190, 0x191, 0x1A0}


def _plan(hold_pct=0.0, **canopen):
    return make_plan(canopen_settings({"canopen": {"boot_timeout_s": 0.5, **canopen}}),
                     status_every=10, watchdog_s=0.01, hold_pct=hold_pct)


@pytest.fixture
def rig_channel():
    ch = channel()
    rig = rig_on(ch)
    spy = can.Bus(interface="virtual", channel=ch)
    yield ch, rig, spy
    close(rig)
    spy.shutdown()


def _sent_ids(spy):
    ids = []
    while (m := spy.recv(0.0)) is not None:
        ids.append(m.arbitration_id)
    return ids


def _start(ch, plan):
    return start_canopen(can.Bus(interface="virtual", channel=ch), load_codecs(), plan)


def test_the_start_up_configures_every_device_and_compiles_the_codecs(rig_channel):
    ch, rig, spy = rig_channel
    plan = _plan()
    link = _start(ch, plan)
    try:
        c = link.codecs
        assert isinstance(c["SYNC"], SyncCodec) and c["SYNC"].length == 0
        assert isinstance(c["Valve_Command"], ValveCommandPdo) and c["Valve_Command"].frame_id == 0x220
        assert isinstance(c["Valve_Status"], ValveStatusPdo) and c["Valve_Status"].frame_id == 0x1A0
        assert isinstance(c["LVDT_Position"], PositionPdo) and c["LVDT_Position"].step_m == pytest.approx(1e-8)
        assert isinstance(c["Pressure"], PressurePdo) and c["Pressure"].frame_id == 0x191
        planned = planned_codecs(plan, load_codecs())
        for name in ("Valve_Command", "Valve_Status", "LVDT_Position", "Pressure"):
            assert c[name].layout == planned[name].layout  # read back = what was written
        for role in ("valve", "lvdt", "pressure"):
            assert rig.devices[role].operational
        v = rig.valve_dev
        assert v.raw(0x6042) == 1 and v.raw(0x1400, 5) == 10 and v.raw(0x1800, 2) == 10
        assert v.raw(0x1400, 2) == 255 and v.raw(0x1400, 1) == 0x220 and v.raw(0x1800, 1) == 0x1A0
        assert v.raw(0x1017) == 100 and v.raw(0x1016, 1) == (1 << 16) | 0
        assert rig.devices["lvdt"].raw(0x1800, 2) == 1
        assert link.identity["valve"]["device_type"] & 0xFFFF == 408
        assert not PDO_IDS & set(_sent_ids(spy))  # the start-up sends no PDO
    finally:
        link.close()


def test_a_missing_node_is_named_and_nothing_is_commanded(rig_channel):
    ch, rig, spy = rig_channel
    with pytest.raises(StartupError, match=r"no boot-up within 0.5 s .* the position transducer "
                                           r"\(node 0x12\)"):
        _start(ch, _plan(lvdt_node=0x12))
    assert not PDO_IDS & set(_sent_ids(spy))


def test_a_wrong_device_type_is_named(rig_channel):
    ch, rig, spy = rig_channel
    with pytest.raises(StartupError, match=r"the position transducer \(node 0x11\) reports device "
                                           r"type 0x00000194 \(profile CiA 404\); expected CiA 406"):
        _start(ch, _plan(lvdt_node=0x11, pressure_node=0x10))
    assert not PDO_IDS & set(_sent_ids(spy))


def test_an_sdo_abort_stops_the_start_up_with_the_codes_meaning(rig_channel):
    ch, rig, spy = rig_channel
    rig.valve_dev.node.object_dictionary[0x6042].access_type = "ro"  # the device refuses it
    with pytest.raises(StartupError, match=r"the valve \(node 0x20\) refused writing 0x6042:00 = 1 "
                                           r"\(device mode \(set-point via the bus\)\): SDO abort "
                                           r"0x06010002 \(Attempt to write a read only object\)"):
        _start(ch, _plan())
    assert not PDO_IDS & set(_sent_ids(spy))
    assert not rig.valve_dev.operational


def test_a_mapping_that_reads_back_differently_stops_the_start_up(rig_channel):
    ch, rig, spy = rig_channel

    def keeps_its_own(index, subindex, od):  # a device that maps 0x6041 twice, whatever it was told
        return 0x60410010 if (index, subindex) == (0x1A00, 2) else None

    rig.valve_dev.node.add_read_callback(keeps_its_own)
    with pytest.raises(StartupError, match=r"the valve \(node 0x20\): TPDO1 reads back as .*mapping "
                                           r"0x6041:00, 0x6041:00; written: .*0x6041:00, 0x6301:01"):
        _start(ch, _plan())
    assert not PDO_IDS & set(_sent_ids(spy))


def test_the_axis_file_is_checked():
    from ehs_rt.config import ConfigError

    with pytest.raises(ConfigError, match="sync_counter = 1"):
        canopen_settings({"canopen": {"sync_counter": 1}})
    with pytest.raises(ConfigError, match="must differ"):
        canopen_settings({"canopen": {"valve_node": 0x10}})
    with pytest.raises(ConfigError, match="valve_eds = 'nope.dcf': no such file"):
        make_plan(canopen_settings({"canopen": {"valve_eds": "nope.dcf"}}), status_every=10,
                  watchdog_s=0.01, hold_pct=0.0)


def test_ehs_rt_run_on_a_bus_where_no_node_answers_exits_2_naming_them(capsys):
    from ehs_rt.cli import main

    ch = channel()
    spy = can.Bus(interface="virtual", channel=ch)
    try:
        rc = main(["run", "-i", "virtual", "-c", ch, "--profile", "canopen", "--duration", "1"])
        ids = set(_sent_ids(spy))
    finally:
        spy.shutdown()
    err = capsys.readouterr().err
    assert rc == 2
    assert ("no boot-up within 2 s after NMT reset communication from the valve (node 0x20), "
            "the position transducer (node 0x10), the pressure node (node 0x11)") in err
    assert ids == {0x000}  # the NMT reset, and nothing after it (no SYNC, no command)


def test_a_vendor_eds_without_an_object_the_profile_writes_is_named(rig_channel, tmp_path):
    from ehs_rt.can.canopen.objects import project_eds

    text = project_eds("valve").read_text()
    start = text.index("[6042]")
    eds = tmp_path / "vendor.eds"  # the valve's description without 0x6042
    eds.write_text(text[:start] + text[text.index("\n[", start + 1) + 1:]
                   .replace("0x6042\n", "0x6041\n"))
    ch, rig, spy = rig_channel
    plan = make_plan(canopen_settings({"canopen": {"valve_eds": "vendor.eds"}}), status_every=10,
                     watchdog_s=0.01, hold_pct=0.0, base_dir=tmp_path)
    with pytest.raises(StartupError, match=r"the valve \(node 0x20\): its EDS \(vendor.eds\) has no "
                                           r"object 0x6042"):
        _start(ch, plan)
    assert not PDO_IDS & set(_sent_ids(spy))


def test_the_hold_set_point_and_the_status_rate_come_from_the_axis_file(rig_channel):
    ch, rig, spy = rig_channel
    plan = make_plan(canopen_settings({}), status_every=5, watchdog_s=0.02, hold_pct=-5.0)
    link = _start(ch, plan)
    try:
        v = rig.valve_dev
        assert v.raw(0x6314, 1) == -819          # -5 % of 16384
        assert v.raw(0x1800, 2) == 5             # the status TPDO every 5th SYNC
        assert v.raw(0x1400, 5) == 20            # the command watchdog [ms]
    finally:
        link.close()
