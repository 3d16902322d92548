"""The rig as CANopen devices (``ehs-plant --profile canopen``): the same plant, sensors and
valve as :class:`firmware_sim.emulator.Emulator`, served as a CiA 408 valve (node 0x20), a
CiA 406 position transducer (node 0x10) and a CiA 404 pressure node (node 0x11).

Each device is a ``canopen.LocalNode`` built from the project's EDS (``ehs_rt/data/canopen``):
the library serves SDO, the NMT slave, boot-up, heartbeat and EMCY through a
``canopen.Network`` on the rig's bus, which the rig feeds from its own receive (no
notifier thread: the rig is one node set with one thread, or none when a harness drives
it frame by frame). What the library lacks is here:

- TPDOs on SYNC, only in OPERATIONAL, from the mapping and transmission type the master
  wrote (0x1800 / 0x1A00): the position value 0x6004, the pressures 0x7130:1..3, the valve's
  status word 0x6041 and spool actual value 0x6301:1 (every n-th SYNC, or on a change of
  the status word for transmission type 254/255);
- the valve's RPDO (0x1400 / 0x1600): control word 0x6040 and spool set-point 0x6300:1
  into the valve's CiA 408 state machine (the emulator's DSM), the set-point only with
  device mode 0x6042 = 1 (set-point from the bus); the RPDO's event timer (0x1400:5) is
  the valve's command watchdog: no RPDO for that long -> FAULT_DISABLED and EMCY 0x8250;
- a SYNC whose length is not the one 0x1019 implies (DLC 0 without a counter, DLC 1 with
  a counter 1..N), or a counter outside 1..N: the SYNC is refused and the node sends EMCY
  0x8240 (once, until a good SYNC); an RPDO of the wrong length: EMCY 0x8210;
- the valve's heartbeat consumer (0x1016:1): no heartbeat of that node for that long,
  once the first has come -> FAULT_DISABLED and EMCY 0x8130;
- NMT reset (communication / node): the communication objects back to the EDS defaults,
  a boot-up, PRE-OPERATIONAL.

Inside, the emulator is unchanged: the rig hands it its own DBC frames (SYNC, Valve_Command)
and turns the DBC frames it sends (LVDT_Position, Pressure) into the TPDOs above; its
Valve_Status and heartbeats are not sent (the status TPDO and the LocalNodes' heartbeats
replace them). docs/canopen.md and docs/firmware_sim.md describe it.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import can
import canopen

from ehs_rt.can import load_codecs
from ehs_rt.can.canopen import STATUS_WORD, PdoLayout, layout_of
from ehs_rt.can.canopen import objects as co
from ehs_rt.can.canopen.objects import EDS_FILES
from ehs_rt.can.cia408 import ValveFaultCode
from firmware_sim.emulator import sync_arrival
from firmware_sim.frames import TxFrame

log = logging.getLogger("firmware_sim.canopen")

NODE_IDS = {"lvdt": int(co.NodeRole.LVDT), "pressure": int(co.NodeRole.PRESSURE),
            "valve": int(co.NodeRole.VALVE)}
_COMM_FIRST, _COMM_LAST = 0x1000, 0x1FFF
#: EMCY code of each valve fault (CiA 301 table 21)
VALVE_EMCY = {ValveFaultCode.COMMAND_WATCHDOG: co.EMCY_RPDO_TIMEOUT,
              ValveFaultCode.COMMAND_E2E: co.EMCY_PDO_LENGTH,
              ValveFaultCode.SPOOL_STUCK: co.EMCY_DEVICE_HARDWARE,
              ValveFaultCode.ESTOP: co.EMCY_GENERIC,
              ValveFaultCode.INTERNAL: co.EMCY_GENERIC}
_REG_GENERIC, _REG_COMMUNICATION = 0x01, 0x10


def eds_path(role: str) -> Path:
    """The project's EDS of ``role`` ("valve", "lvdt", "pressure"), which the controller reads too."""
    return co.project_eds(role)


@dataclass(frozen=True)
class PdoConfig:
    """One PDO as its device's object dictionary says (read when the node goes OPERATIONAL)."""

    cob_id: int
    enabled: bool
    trans_type: int
    event_timer_ms: int
    layout: PdoLayout

    @property
    def on_sync(self) -> bool:
        return co.TT_SYNC_EVERY <= self.trans_type <= co.TT_SYNC_MAX


class EmulatedDevice:
    """One CANopen device of the rig: a ``canopen.LocalNode`` and its NMT behaviour."""

    def __init__(self, role: str, network: canopen.Network, node_id: int | None = None) -> None:
        self.role = role
        self.node_id = NODE_IDS[role] if node_id is None else node_id
        self.node = canopen.LocalNode(self.node_id, canopen.import_od(str(eds_path(role)),
                                                                      self.node_id))
        network.add_node(self.node)
        network.subscribe(co.NMT_ID, self._on_nmt)  # after the LocalNode's own handler
        self.operational = False
        self.tpdo: PdoConfig | None = None
        self.rpdo: PdoConfig | None = None
        self.sync_overflow = 0
        self.syncs = 0                  #: SYNCs accepted while OPERATIONAL
        self.sync_refused = False       #: the last SYNC was refused (length / counter)
        self.emcy_codes: list[int] = []  #: EMCYs sent (for the status line and tests)
        self._emcy_active: set[int] = set()
        self.on_operational: Callable[[EmulatedDevice], None] | None = None
        #: latest values of mapped objects (what an SDO upload of them reads)
        self.process: dict[tuple[int, int], int] = {}
        self.node.add_read_callback(self._read_process)

    # ---- NMT -----------------------------------------------------------------------------
    def boot(self) -> None:
        """Power-on: boot-up message, then PRE-OPERATIONAL (heartbeat from 0x1017)."""
        self.node.nmt.send_command(co.NMT_RESET_COMMUNICATION)
        self.node.nmt.send_command(co.NMT_PRE_OPERATIONAL)

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) != 2 or data[1] not in (0, self.node_id):
            return
        cmd = data[0]
        if cmd in (co.NMT_RESET_COMMUNICATION, co.NMT_RESET_NODE):
            self.operational = False
            store = self.node.data_store
            for index in [i for i in store if cmd == co.NMT_RESET_NODE
                          or _COMM_FIRST <= i <= _COMM_LAST]:
                del store[index]
            self._emcy_active.clear()
            self.boot()
            log.info("node 0x%02X (%s): reset, boot-up sent", self.node_id, self.role)
        elif cmd == co.NMT_START:
            self._compile()
            self.syncs = 0
            self.operational = True
            log.info("node 0x%02X (%s): OPERATIONAL", self.node_id, self.role)
            if self.on_operational is not None:
                self.on_operational(self)
        elif cmd in (co.NMT_STOP, co.NMT_PRE_OPERATIONAL):
            self.operational = False

    # ---- the object dictionary -----------------------------------------------------------
    def raw(self, index: int, subindex: int = 0) -> int:
        """An object's present value (data store, else the EDS default)."""
        obj = self.node.object_dictionary[index]
        var = obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[subindex]
        return int(var.decode_raw(self.node.get_data(index, subindex)))

    def has(self, index: int) -> bool:
        return index in self.node.object_dictionary

    def _pdo(self, comm: int, mapping: int) -> PdoConfig | None:
        if not self.has(comm):
            return None
        cob = self.raw(comm, 1)
        words = [self.raw(mapping, i) for i in range(1, self.raw(mapping, 0) + 1)]
        entries = [(m >> 16, (m >> 8) & 0xFF, m & 0xFF) for m in words]
        return PdoConfig(cob & 0x7FF, not cob & co.PDO_COB_INVALID, self.raw(comm, 2),
                         self.raw(comm, 5), layout_of(self.node.object_dictionary, entries))

    def _compile(self) -> None:
        self.tpdo = self._pdo(co.OD_TPDO_COMM, co.OD_TPDO_MAP)
        self.rpdo = self._pdo(co.OD_RPDO_COMM, co.OD_RPDO_MAP)
        self.sync_overflow = self.raw(co.OD_SYNC_COUNTER_OVERFLOW)

    def _read_process(self, index: int, subindex: int, od: Any) -> int | None:
        return self.process.get((index, subindex))

    # ---- SYNC and EMCY -------------------------------------------------------------------
    def accept_sync(self, data: bytes | bytearray) -> bool:
        """CiA 301's SYNC consumer: the length 0x1019 implies, the counter 1..N."""
        n = self.sync_overflow
        ok = (len(data) == 0) if n == 0 else (len(data) == 1 and 1 <= data[0] <= n)
        self.sync_refused = not ok
        if not ok:
            self.emcy(co.EMCY_SYNC_LENGTH, _REG_GENERIC | _REG_COMMUNICATION)
        else:
            self._emcy_active.discard(co.EMCY_SYNC_LENGTH)
            if self.operational:
                self.syncs += 1
        return ok

    def emcy(self, code: int, register: int = _REG_GENERIC) -> None:
        """Send EMCY ``code`` once while it stays active."""
        if code in self._emcy_active:
            return
        self._emcy_active.add(code)
        self.emcy_codes.append(code)
        self.node.emcy.send(code, register)
        log.warning("node 0x%02X (%s): EMCY 0x%04X (%s)", self.node_id, self.role, code,
                    co.emcy_meaning(code))

    def emcy_reset(self) -> None:
        if self._emcy_active:
            self._emcy_active.clear()
            self.node.emcy.reset()


class _TxPdo:
    """A TPDO's frame around a preallocated buffer."""

    def __init__(self, cfg: PdoConfig) -> None:
        self.cfg = cfg
        self.data = bytearray(cfg.layout.length)
        # (a TxFrame: python-can's virtual bus deep-copies it cheaply for each receiver)
        self.msg = TxFrame(arbitration_id=cfg.cob_id, is_extended_id=False, data=self.data)
        self.keys = [e.key for e in cfg.layout.entries]


class _DbcSide:
    """The bus the inner emulator sees: its sends come back to the rig."""

    def __init__(self, rig: CanopenRig) -> None:
        self.rig = rig

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.rig._from_emulator(msg)

    def recv(self, timeout: float | None = None) -> None:  # the rig receives, never the emulator
        return None


class CanopenRig:
    """The emulator's rig as three CANopen devices.

    :param bus: the rig's bus: SYNC, the RPDO, NMT and SDO requests in; TPDOs, SDO
        responses, boot-ups, heartbeats and EMCYs out.
    :param make_emulator: builds the inner :class:`~firmware_sim.emulator.Emulator` on the
        bus it is given (mode, period, faults, plant as for the DBC profile).
    """

    def __init__(self, bus: can.BusABC, make_emulator: Callable[[Any], Any]) -> None:
        self.bus = bus
        network = self.network = canopen.Network(bus)  # fed by handle(), no notifier
        self.emulator = make_emulator(_DbcSide(self))
        emu = self.emulator
        self.lockstep = emu.lockstep
        self.period = emu.period
        self.devices = {role: EmulatedDevice(role, network) for role in EDS_FILES}
        self.valve_dev = self.devices["valve"]
        for d in self.devices.values():
            d.on_operational = self._operational
        self.sync_id = co.SYNC_ID  # what SynchronousEmulatorBus stamps
        self._dbc = load_codecs()
        self._sync = self._dbc["SYNC"]
        self._cmd = self._dbc["Valve_Command"]
        self._lvdt = self._dbc["LVDT_Position"]
        self._pres = self._dbc["Pressure"]
        self._i_cw = self._cmd.index("ControlWord")
        self._i_sp = self._cmd.index("SpoolSetpoint")
        self._i_hold = self._cmd.index("HoldSetpoint")
        self._cmd_counter = 0
        self._tx: dict[str, _TxPdo | None] = dict.fromkeys(EDS_FILES)
        self._spool_ref = co.SPOOL_FULL_SCALE
        self._step_m = self.devices["lvdt"].raw(co.OD_MEASURING_STEP, 1) * 1e-9
        self._device_mode = 0
        self._hold_pct = 0.0
        self._valve_faulted = False
        self._last_sw = -1
        self._hb_id, self._hb_limit, self._hb_seen = -1, 0.0, math.nan
        self._next_event = math.inf
        self.syncs = 0
        self.rpdos = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    # ---- life cycle ----------------------------------------------------------------------
    def boot(self) -> None:
        """Power on the three devices (boot-up messages, PRE-OPERATIONAL)."""
        for d in self.devices.values():
            d.boot()

    def _operational(self, dev: EmulatedDevice) -> None:
        """NMT Start of a device: its TPDO as configured; the valve's RPDO event timer
        becomes the command watchdog, its device mode, reference and hold set-point are
        taken from its dictionary."""
        cfg = dev.tpdo
        self._tx[dev.role] = _TxPdo(cfg) if cfg is not None and cfg.enabled else None
        if dev is self.valve_dev:
            self._valve_operational(dev)

    def _valve_operational(self, dev: EmulatedDevice) -> None:
        rpdo = dev.rpdo
        ms = rpdo.event_timer_ms if rpdo is not None and rpdo.enabled else 0
        self.emulator.valve.set_watchdog(
            round(ms * 1e-3 / self.period) if self.lockstep else ms * 1e-3)
        self._device_mode = dev.raw(co.OD_VALVE_DEVICE_MODE)
        self._spool_ref = dev.raw(co.OD_SPOOL_REFERENCE, 1) or co.SPOOL_FULL_SCALE
        self._hold_pct = dev.raw(co.OD_SPOOL_HOLD_SETPOINT, 1) * 100.0 / self._spool_ref
        self._last_sw = -1
        consumer = dev.raw(co.OD_CONSUMER_HEARTBEAT, 1) if dev.has(co.OD_CONSUMER_HEARTBEAT) else 0
        node, ms = (consumer >> 16) & 0x7F, consumer & 0xFFFF
        self._hb_id = co.HEARTBEAT_BASE + node if node and ms else -1
        self._hb_limit = ms * 1e-3
        self._hb_seen = math.nan  # CiA 301: the watch starts with the first heartbeat

    # ---- frames in -----------------------------------------------------------------------
    def handle(self, msg: can.Message, now: float) -> None:
        """One frame from the bus at ``now`` [s]: SYNC, the valve's RPDO; then the timers."""
        fid = msg.arbitration_id
        rpdo = self.valve_dev.rpdo
        if fid == co.SYNC_ID and not msg.is_remote_frame:
            self._on_sync(msg, now)
        elif rpdo is not None and fid == rpdo.cob_id:
            self._on_rpdo(msg, now)
        elif fid == self._hb_id:
            self._hb_seen = now  # the master's heartbeat (0x1016:1)
        elif not msg.is_error_frame:
            self.network.notify(fid, msg.data, msg.timestamp)  # NMT, SDO: the LocalNodes
        self.tick(now)

    def serve_queued(self) -> None:
        """Handle the service frames (NMT, SDO) queued on the rig's bus, for a harness that
        hands the loop's frames to :meth:`handle` directly (they never reach the bus)."""
        while (msg := self.bus.recv(0.0)) is not None:
            self.handle(msg, time.monotonic())

    def _on_sync(self, msg: can.Message, now: float) -> None:
        if self._thread is None:
            self.serve_queued()
        for d in self.devices.values():
            d.accept_sync(msg.data)
        self.syncs += 1
        s = self._sync
        s.values[0] = self.syncs & 0xFF
        s.pack(self.syncs & 0xFF)
        s.msg.timestamp = msg.timestamp
        self.emulator.handle(s.msg, now)  # the plant moves; the sensors' frames come back
        v = self.valve_dev
        tx = self._tx["valve"]
        if tx is not None and v.operational and not v.sync_refused and tx.cfg.on_sync \
                and v.syncs % tx.cfg.trans_type == 0:
            self._send_valve(tx)

    def _on_rpdo(self, msg: can.Message, now: float) -> None:
        v = self.valve_dev
        if not v.operational:
            return  # CiA 301: PDOs are processed in OPERATIONAL only
        rpdo = v.rpdo
        assert rpdo is not None
        if len(msg.data) != rpdo.layout.length:
            v.emcy(co.EMCY_PDO_LENGTH, _REG_GENERIC | _REG_COMMUNICATION)
            return
        raw = rpdo.layout.decode(msg.data)
        word = raw.get((co.OD_VALVE_CONTROL_WORD, 0), 0)
        sp = raw.get((co.OD_SPOOL_SETPOINT, 1), 0) if self._device_mode == co.DEVICE_MODE_BUS else 0
        v.process.update(raw)
        c = self._cmd
        c.values[self._i_cw] = word & 0x0F
        c.values[self._i_sp] = min(max(sp * 100.0 / self._spool_ref, -100.0), 100.0)
        c.values[self._i_hold] = min(max(self._hold_pct, -100.0), 100.0)
        c.pack(self._cmd_counter)
        self._cmd_counter = (self._cmd_counter + 1) & 0xFF
        self.rpdos += 1
        self.emulator.handle(c.msg, now)

    # ---- frames out ----------------------------------------------------------------------
    def _from_emulator(self, msg: can.Message) -> None:
        fid = msg.arbitration_id
        if fid == self._lvdt.frame_id:
            self._send_sensor("lvdt", self._lvdt, msg)
        elif fid == self._pres.frame_id:
            self._send_sensor("pressure", self._pres, msg)
        # Valve_Status and the DBC heartbeats: replaced by the status TPDO and the
        # LocalNodes' heartbeats

    def _send_sensor(self, role: str, codec: Any, msg: can.Message) -> None:
        d = self.devices[role]
        tx = self._tx[role]
        if tx is None or not d.operational or d.sync_refused:
            return
        cfg = tx.cfg
        if cfg.on_sync and d.syncs % cfg.trans_type:
            return
        if codec.unpack(msg.data):
            return  # an injected E2E fault of the DBC frame: the device sends nothing
        vals = codec.values
        p = d.process
        if role == "lvdt":
            if vals[codec.index("SensorFault")]:
                return
            p[(co.OD_POSITION_VALUE, 0)] = round(vals[0] / self._step_m)
        else:
            for sub, i in ((1, 0), (2, 1), (3, 2)):
                p[(co.OD_AI_PV_INT16, sub)] = round(vals[i] / co.EMULATED_PA_PER_COUNT)
        self._send(tx, p)

    def _send_valve(self, tx: _TxPdo) -> None:
        emu = self.emulator
        p = self.valve_dev.process
        sw = STATUS_WORD[emu.valve.state]
        p[(co.OD_VALVE_STATUS_WORD, 0)] = sw
        p[(co.OD_SPOOL_ACTUAL, 1)] = round(emu.hydraulics.spool_pct * self._spool_ref / 100.0)
        self._last_sw = sw
        self._send(tx, p)

    def _send(self, tx: _TxPdo, values: dict[tuple[int, int], int]) -> None:
        tx.cfg.layout.struct.pack_into(tx.data, 0, *(values.get(k, 0) for k in tx.keys))
        try:
            self.bus.send(tx.msg)
        except can.CanError:
            self.emulator.stats.tx_errors += 1

    # ---- timers --------------------------------------------------------------------------
    def tick(self, now: float) -> None:
        """The emulator's timers; the valve's fault -> EMCY; its event-driven status TPDO."""
        emu = self.emulator
        emu.tick(now)
        v = self.valve_dev
        if now - self._hb_seen > self._hb_limit and v.operational and not emu.valve.dsm.faulted:
            # the master's heartbeat is lost: the valve goes to its fail-safe state
            emu.valve.fault(ValveFaultCode.COMMAND_WATCHDOG)
            v.emcy(co.EMCY_HEARTBEAT, _REG_GENERIC | _REG_COMMUNICATION)
            self._hb_seen = math.nan
            self._valve_faulted = True  # (its EMCY is the heartbeat's, sent)
        faulted = emu.valve.dsm.faulted
        if faulted and not self._valve_faulted:
            v.emcy(VALVE_EMCY.get(emu.valve.fault_code, co.EMCY_GENERIC))
        elif not faulted and self._valve_faulted:
            v.emcy_reset()
        self._valve_faulted = faulted
        tx = self._tx["valve"]
        if tx is not None and v.operational and not tx.cfg.on_sync:
            sw = STATUS_WORD[emu.valve.state]
            timer = tx.cfg.event_timer_ms * 1e-3
            if sw != self._last_sw or (timer > 0 and now >= self._next_event):
                self._send_valve(tx)
                self._next_event = now + timer if timer > 0 else math.inf

    def next_due(self, now: float) -> float:
        return min(self.emulator.next_due(now), self._next_event)

    # ---- thread --------------------------------------------------------------------------
    def run(self, duration: float | None = None) -> None:
        """Serve the PDO bus in the calling thread until :meth:`stop` (or ``duration`` s)."""
        end = math.inf if duration is None else time.monotonic() + duration
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= end:
                break
            msg = self.bus.recv(min(max(self.next_due(now) - now, 0.0), 0.01, end - now))
            now = time.monotonic()
            if msg is not None:
                self.handle(msg, sync_arrival(msg, now, co.SYNC_ID))
            else:
                self.tick(now)

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._main, name="ehs-plant-canopen", daemon=True)
        self._thread.start()

    def _main(self) -> None:
        try:
            self.run()
        except BaseException as exc:
            self.error = exc
            log.exception("CANopen rig thread stopped by an error")

    def stop(self, timeout: float = 2.0) -> None:
        """End the rig's thread (idempotent); the devices stay powered (heartbeats)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def power_off(self) -> None:
        """Stop the thread and the devices' heartbeats."""
        self.stop()
        for d in self.devices.values():
            d.node.nmt.stop_heartbeat()

    # the emulator's attributes a harness reads (trace, stats, status line)
    def trace_array(self) -> Any:
        return self.emulator.trace_array()

    def status_line(self) -> str:
        return self.emulator.status_line() + f" | canopen syncs {self.syncs} rpdos {self.rpdos}"

    @property
    def stats(self) -> Any:
        return self.emulator.stats

    def __getattr__(self, name: str) -> Any:  # plant, valve, hydraulics, ... of the emulator
        if name == "emulator":
            raise AttributeError(name)
        return getattr(self.emulator, name)
