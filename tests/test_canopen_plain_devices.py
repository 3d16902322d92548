"""The controller (its CANopen start-up, then the loop) drives devices built only from
``canopen.LocalNode`` and the project's EDS plus this test's own hooks (boot-up on NMT
reset, TPDO on SYNC from the mapping the master wrote, a valve whose status word follows
its control word): no code of the emulator, so the start-up and the PDO codecs are held to
the library's object dictionaries, not to the rig they were written with."""

from __future__ import annotations

import struct
import threading

import can
import canopen

from canopen_rig_fixtures import channel
from ehs_rt.can import FrameValidator, load_codecs
from ehs_rt.can.canopen.objects import project_eds
from ehs_rt.runtime.daemon import build_loop, control_setup, expected_frames
from ehs_rt.runtime.loop import CODEC_NEEDS
from ehs_rt.runtime.profile import open_profile
from ehs_rt.runtime.settings import settings_from_dict
from ehs_rt.runtime.supervisor import State

NODES = {"valve": 0x20, "lvdt": 0x10, "pressure": 0x11}
_FMT = {0x2: "b", 0x3: "h", 0x4: "i", 0x5: "B", 0x6: "H", 0x7: "I"}


class PlainDevice:
    """A LocalNode and the test's hooks."""

    def __init__(self, net: canopen.Network, role: str, values: dict) -> None:
        self.id = NODES[role]
        self.node = canopen.LocalNode(self.id, canopen.import_od(str(project_eds(role)), self.id))
        net.add_node(self.node)
        net.subscribe(0x000, self.on_nmt)
        net.subscribe(0x080, self.on_sync)
        self.values = values  # (index, sub) -> raw value the TPDO carries
        self.net = net
        self.syncs = 0

    def raw(self, index, sub=0):
        obj = self.node.object_dictionary[index]
        var = obj if hasattr(obj, "data_type") else obj[sub]
        return var.decode_raw(self.node.get_data(index, sub)), var

    def on_nmt(self, can_id, data, ts):
        if data[1] in (0, self.id) and data[0] == 0x82:
            self.node.nmt.send_command(0x82)  # boot-up
            self.node.nmt.send_command(0x80)  # pre-operational

    def on_sync(self, can_id, data, ts):
        if self.node.nmt.state != "OPERATIONAL":
            return
        self.syncs += 1
        cob, _ = self.raw(0x1800, 1)
        tt, _ = self.raw(0x1800, 2)
        if cob & (1 << 31) or not 1 <= tt <= 240 or self.syncs % tt:
            return
        n, _ = self.raw(0x1A00, 0)
        out = b""
        for i in range(1, n + 1):
            m, _ = self.raw(0x1A00, i)
            index, sub = m >> 16, (m >> 8) & 0xFF
            _, var = self.raw(index, sub)
            out += struct.pack("<" + _FMT[var.data_type], self.values.get((index, sub), 0))
        self.net.send_message(cob & 0x7FF, out)


def test_the_controller_drives_plain_localnode_devices():
    ch = channel()
    net = canopen.Network(can.Bus(interface="virtual", channel=ch))
    net.connect()
    valve = PlainDevice(net, "valve", {(0x6041, 0): 0x08})
    PlainDevice(net, "lvdt", {(0x6004, 0): 12345})               # 0.12345 mm
    PlainDevice(net, "pressure", {(0x7130, 1): 7200, (0x7130, 2): 6800, (0x7130, 3): 14000})

    words = []

    def on_rpdo(can_id, data, ts):  # the valve: its status word follows the control word
        word = struct.unpack_from("<H", data)[0]
        words.append(word)
        valve.values[(0x6041, 0)] = 0x08 | (word & 0x07)
    net.subscribe(0x220, on_rpdo)

    settings = settings_from_dict({"safety": {"ready_cycles": 5}, "loop": {"stats_interval_s": 0}})
    bus = can.Bus(interface="virtual", channel=ch)
    dbc = load_codecs(None, CODEC_NEEDS, "the controller")
    prof = open_profile("canopen", settings, dbc, lambda: can.Bus(interface="virtual", channel=ch))
    try:
        setup = control_setup(settings, "cfvftc-adc")
        validator = FrameValidator(prof.codecs, expected=expected_frames(settings))
        loop = build_loop(bus, prof.codecs, validator, settings, setup, profile=prof.peers)
        loop.on_cycle = prof.on_cycle
        reached = threading.Event()

        def watch(lp):
            prof.on_cycle(lp)
            if lp.sv.state == State.ACTIVE:
                reached.set()
                lp.stop()
        loop.on_cycle = watch
        res = loop.run(max_cycles=3000)
        loop.shutdown_command()
    finally:
        prof.close()
        bus.shutdown()
        net.disconnect()
    assert reached.is_set(), (res.state, res.last_fault)
    assert abs(loop.sensors.y - 12345e-8) < 1e-12
    assert abs(loop.sensors.p_a - 3.6e6) < 1e-6 and abs(loop.sensors.p_b - 3.4e6) < 1e-6
    assert abs(loop.sensors.p_s - 7e6) < 1e-6
    assert 7 in words and words[-1] == 1  # commanded ACTIVE, DISABLED at the end
    assert 9 in words  # the R-bit pulse before it
