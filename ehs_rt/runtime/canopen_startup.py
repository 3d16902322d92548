"""Start-up of the CANopen profile, before the loop and never on its path (docs/canopen.md).

With the ``canopen`` library, on its own python-can bus object (never the loop's: two
readers of one bus object would split the frames):

1. NMT reset communication (all nodes), then every configured node's boot-up within
   ``[canopen] boot_timeout_s`` (else: a start-up error naming the missing node);
2. identity: 0x1000 (device profile 408 / 406 / 404), 0x1018 (vendor, product, revision,
   serial; the vendor checked when ``[canopen] vendor_id`` is set);
3. configuration by SDO: the valve's device mode 0x6042 = 1 (set-point from the bus), its
   hold set-point 0x6314:1, RPDO1 = 0x6040 + 0x6300:1 with transmission type 255 and the
   event timer as the command watchdog (``[valve] watchdog_s``), TPDO1 = 0x6041 + 0x6301:1
   every ``[loop] status_every`` SYNCs; the position TPDO (0x6004) and the pressure TPDO
   (0x7130:1..3: P_A, P_B, P_S) on every SYNC; on every node 0x1019 (the SYNC counter), 0x1017
   (heartbeat producer) and 0x1016:1 (consumer of the controller's heartbeat);
4. the mappings read back (the library's PDO API) and compared with what was written; the
   loop's codecs compiled from what was read (:mod:`ehs_rt.can.canopen.pdo`), the position
   step from 0x6005:1 and the valve's 100 % from 0x6311:1 when the devices have them;
5. NMT Start per node, then every node's OPERATIONAL heartbeat.

Every step is logged (logger ``ehs_rt.canopen``); an SDO abort, a timeout or a read-back
that differs stops the start-up with :class:`StartupError` naming the node, the object
and the abort code's meaning, before any PDO (no valve command) is sent. The network stays
open afterwards for the monitor (:mod:`ehs_rt.runtime.canopen_monitor`: EMCYs,
heartbeats), which the loop reads after each cycle through its ``on_cycle`` hook, as it
reads ``request_reset``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import can
import canopen

from ehs_rt.can.canopen import (PdoLayout, layout_of, PositionPdo, PressurePdo, ProfileCodecs,
                                SyncCodec, ValveCommandPdo, ValveStatusPdo)
from ehs_rt.can.canopen import objects as co
from ehs_rt.can.canopen.receive import receive_only
from ehs_rt.config import ConfigError
from ehs_rt.runtime.canopen_monitor import ROLES, CanopenMonitor, Heartbeats, node_name, state_name
from ehs_rt.runtime.canopen_settings import CanopenSettings

log = logging.getLogger("ehs_rt.canopen")

_PROFILE = {"valve": co.PROFILE_VALVE, "lvdt": co.PROFILE_ENCODER,
            "pressure": co.PROFILE_MEASURING}
#: pressure channels: P_A, P_B, P_S (CiA 404 AI process values, INTEGER16)
PRESSURE_CHANNELS = ((co.OD_AI_PV_INT16, 1), (co.OD_AI_PV_INT16, 2), (co.OD_AI_PV_INT16, 3))


class StartupError(ConfigError):
    """The CANopen start-up stopped (a node missing, wrong, refusing): one line that names
    the node and the cause. A ``ConfigError``: the CLI prints it and exits 2."""


@dataclass(frozen=True)
class PdoPlan:
    """One PDO as the start-up writes it."""

    kind: str                    #: "TPDO" or "RPDO"
    cob_id: int
    trans_type: int
    event_timer_ms: int
    entries: tuple[tuple[int, int, int], ...]  #: (index, subindex, bits)

    @property
    def comm(self) -> int:
        return co.OD_TPDO_COMM if self.kind == "TPDO" else co.OD_RPDO_COMM

    @property
    def mapping(self) -> int:
        return co.OD_TPDO_MAP if self.kind == "TPDO" else co.OD_RPDO_MAP

    def describe(self) -> str:
        m = ", ".join(f"0x{i:04X}:{s:02X}" for i, s, _ in self.entries)
        return (f"{self.kind}1 COB-ID 0x{self.cob_id:03X}, transmission type {self.trans_type}, "
                f"event timer {self.event_timer_ms} ms, mapping {m}")


@dataclass(frozen=True)
class StartupPlan:
    """What the start-up writes to each node (from the axis file's tables)."""

    node_ids: Mapping[str, int]
    eds: Mapping[str, Path]
    pdos: Mapping[str, tuple[PdoPlan, ...]]
    sdo_writes: Mapping[str, tuple[tuple[int, int, int, str], ...]]  #: (index, sub, value, what)
    settings: CanopenSettings


def make_plan(cs: CanopenSettings, *, status_every: int, watchdog_s: float | None,
              hold_pct: float, base_dir: Path | None = None) -> StartupPlan:
    """The start-up's writes: the objects of the module's docstring.

    :param status_every: ``[loop] status_every`` (the valve's status TPDO every N SYNCs).
    :param watchdog_s: the valve's command watchdog [s] (its RPDO event timer; None: off).
    :param hold_pct: ``[safety] hold_setpoint`` [%] (the valve's 0x6314:1).
    """
    ids = {"valve": cs.valve_node, "lvdt": cs.lvdt_node, "pressure": cs.pressure_node}
    eds = {}
    for role in ROLES:
        given = getattr(cs, f"{role}_eds")
        p = co.project_eds(role) if not given else Path(given)
        if given and not p.is_absolute() and base_dir is not None:
            p = base_dir / p
        if not p.is_file():
            raise ConfigError(f"[canopen] {role}_eds = {given!r}: no such file")
        eds[role] = p
    if not 1 <= status_every <= co.TT_SYNC_MAX:
        raise ConfigError(f"[loop] status_every = {status_every} cannot be a TPDO transmission "
                          f"type under the CANopen profile; valid: 1..{co.TT_SYNC_MAX}")
    timer_ms = 0 if not watchdog_s else max(1, round(watchdog_s * 1e3))
    v, lv, pr = ids["valve"], ids["lvdt"], ids["pressure"]
    pdos = {
        "valve": (PdoPlan("RPDO", co.RPDO1_BASE + v, co.TT_EVENT, timer_ms,
                          ((co.OD_VALVE_CONTROL_WORD, 0, 16), (co.OD_SPOOL_SETPOINT, 1, 16))),
                  PdoPlan("TPDO", co.TPDO1_BASE + v, status_every, 0,
                          ((co.OD_VALVE_STATUS_WORD, 0, 16), (co.OD_SPOOL_ACTUAL, 1, 16)))),
        "lvdt": (PdoPlan("TPDO", co.TPDO1_BASE + lv, co.TT_SYNC_EVERY, 0,
                         ((co.OD_POSITION_VALUE, 0, 32),)),),
        "pressure": (PdoPlan("TPDO", co.TPDO1_BASE + pr, co.TT_SYNC_EVERY, 0,
                             tuple((i, s, 16) for i, s in PRESSURE_CHANNELS)),),
    }
    hold_raw = round(max(-100.0, min(100.0, hold_pct)) * co.SPOOL_FULL_SCALE / 100.0)
    common = ((co.OD_SYNC_COUNTER_OVERFLOW, 0, cs.sync_counter, "SYNC counter overflow"),
              (co.OD_PRODUCER_HEARTBEAT, 0, cs.heartbeat_ms, "producer heartbeat time"),
              (co.OD_CONSUMER_HEARTBEAT, 1, (co.CONTROLLER_NODE_ID << 16) | cs.consumer_ms,
               "consumer heartbeat time of the controller"))
    writes = {
        "valve": ((co.OD_VALVE_DEVICE_MODE, 0, co.DEVICE_MODE_BUS, "device mode (set-point via the bus)"),
                  (co.OD_SPOOL_HOLD_SETPOINT, 1, hold_raw, "hold set-point")) + common,
        "lvdt": common,
        "pressure": common,
    }
    return StartupPlan(ids, eds, pdos, writes, cs)


@dataclass
class CanopenLink:
    """What the start-up hands over: the loop's codecs, the network, the monitor."""

    codecs: ProfileCodecs
    network: canopen.Network
    monitor: CanopenMonitor
    identity: dict[str, dict[str, int]] = field(default_factory=dict)

    def close(self) -> None:
        self.monitor.close()
        self.network.disconnect()


def open_network(bus: can.BusABC) -> canopen.Network:
    """A ``canopen.Network`` on ``bus`` (a bus object of its own), connected."""
    net = canopen.Network(bus)
    net.connect()
    return net


class CanopenStartup:
    """The start-up sequence of the module's docstring on one ``canopen.Network``."""

    def __init__(self, network: canopen.Network, plan: StartupPlan) -> None:
        self.network = network
        self.plan = plan
        self.hb = Heartbeats()
        self.nodes: dict[str, canopen.RemoteNode] = {}
        for role in ROLES:
            node = canopen.RemoteNode(plan.node_ids[role], str(plan.eds[role]))
            node.sdo.RESPONSE_TIMEOUT = plan.settings.sdo_timeout_s
            network.add_node(node)
            node.nmt.add_heartbeat_callback(self.hb.callback(role))
            self.nodes[role] = node

    def _who(self, role: str) -> str:
        return node_name(role, self.plan.node_ids[role])

    # ---- SDO with named errors ---------------------------------------------------------
    def _var(self, role: str, index: int, sub: int) -> Any:
        node = self.nodes[role]
        if index not in node.object_dictionary:
            raise StartupError(f"{self._who(role)}: its EDS ({self.plan.eds[role].name}) has no "
                               f"object 0x{index:04X}, which the CANopen profile needs")
        obj = node.sdo[index]
        return obj if isinstance(obj, canopen.sdo.base.Variable) else obj[sub]

    def _transfer(self, role: str, index: int, sub: int, value: int | None, what: str) -> int:
        """One SDO upload (``value`` None) or download, an abort or a timeout named."""
        obj = f"0x{index:04X}:{sub:02X}"
        doing = f"reading {obj}" if value is None else f"writing {obj} = {value} ({what})"
        try:
            var = self._var(role, index, sub)
            if value is None:
                return int(var.raw)
            var.raw = value
            return value
        except canopen.SdoAbortedError as exc:
            raise StartupError(f"{self._who(role)} refused {doing}: SDO abort "
                               f"{_abort(exc)}") from None
        except canopen.SdoCommunicationError as exc:
            raise StartupError(f"{self._who(role)} did not answer {doing}: {exc}") from None

    def read(self, role: str, index: int, sub: int = 0) -> int:
        value = self._transfer(role, index, sub, None, "")
        log.debug("%s: read 0x%04X:%02X = 0x%X", self._who(role), index, sub, value)
        return value

    def write(self, role: str, index: int, sub: int, value: int, what: str) -> None:
        log.info("%s: write 0x%04X:%02X = %d (0x%X) %s", self._who(role), index, sub, value,
                 value & 0xFFFFFFFF, what)
        self._transfer(role, index, sub, value, what)

    # ---- the steps ---------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Steps 1-5; returns what the loop's codecs are compiled from."""
        cs = self.plan.settings
        self.reset_and_wait_bootups(cs.boot_timeout_s)
        identity = {role: self.check_identity(role) for role in ROLES}
        for role in ROLES:
            self.configure(role)
        layouts = {role: self.read_back(role) for role in ROLES}
        scaling = self.read_scaling()
        self.start_and_wait(cs.state_timeout_s)
        return {"layouts": layouts, "identity": identity, **scaling}

    def reset_and_wait_bootups(self, timeout: float) -> None:
        log.info("NMT reset communication (all nodes)")
        self.network.nmt.send_command(co.NMT_RESET_COMMUNICATION)
        hb = self.hb
        if not hb.wait(lambda: hb.booted >= set(ROLES), timeout):
            missing = [r for r in ROLES if r not in hb.booted]
            raise StartupError(
                "no boot-up within %g s after NMT reset communication from %s; check the "
                "node's power, node id, bit rate and termination (the others answered: %s)"
                % (timeout, ", ".join(self._who(r) for r in missing),
                   ", ".join(self._who(r) for r in ROLES if r in hb.booted) or "none"))
        for role in ROLES:
            log.info("%s: boot-up", self._who(role))

    def check_identity(self, role: str) -> dict[str, int]:
        dt = self.read(role, co.OD_DEVICE_TYPE)
        profile = dt & 0xFFFF
        if profile != _PROFILE[role]:
            raise StartupError(f"{self._who(role)} reports device type 0x{dt:08X} (profile CiA "
                               f"{profile}); expected CiA {_PROFILE[role]}: is the node id right?")
        ident = {"device_type": dt}
        for sub, name in ((1, "vendor_id"), (2, "product_code"), (3, "revision"), (4, "serial")):
            ident[name] = self.read(role, co.OD_IDENTITY, sub)
        vendor = self.plan.settings.vendor_id
        if vendor and ident["vendor_id"] != vendor:
            raise StartupError(f"{self._who(role)} reports vendor id 0x{ident['vendor_id']:08X}; "
                               f"[canopen] vendor_id = 0x{vendor:08X}")
        log.info("%s: device type 0x%08X (CiA %d), vendor 0x%08X, product 0x%08X, revision "
                 "0x%08X, serial %d", self._who(role), dt, profile, ident["vendor_id"],
                 ident["product_code"], ident["revision"], ident["serial"])
        return ident

    def configure(self, role: str) -> None:
        node = self.nodes[role]
        for index, sub, value, what in self.plan.sdo_writes[role]:
            if index not in node.object_dictionary:
                if index == co.OD_SYNC_COUNTER_OVERFLOW and value == 0:
                    continue  # a device without 0x1019 takes SYNC without a counter
                if index == co.OD_CONSUMER_HEARTBEAT:
                    log.info("%s: no 0x1016 (it does not watch the controller)", self._who(role))
                    continue
            self.write(role, index, sub, value, what)
        for pdo in self.plan.pdos[role]:
            self._write_pdo(role, pdo)

    def _write_pdo(self, role: str, p: PdoPlan) -> None:
        """CiA 301's sequence: disable (COB-ID bit 31), transmission type, event timer,
        mapping count 0, the entries, the count, enable."""
        name = f"{p.kind}1"
        self.write(role, p.comm, 1, p.cob_id | co.PDO_COB_INVALID, f"{name} COB-ID (disabled)")
        self.write(role, p.comm, 2, p.trans_type, f"{name} transmission type")
        self.write(role, p.comm, 5, p.event_timer_ms, f"{name} event timer [ms]")
        self.write(role, p.mapping, 0, 0, f"{name} mapping: none")
        for i, (index, sub, bits) in enumerate(p.entries, 1):
            self.write(role, p.mapping, i, index << 16 | sub << 8 | bits,
                       f"{name} mapping {i}: 0x{index:04X}:{sub:02X}, {bits} bits")
        self.write(role, p.mapping, 0, len(p.entries), f"{name} mapping: {len(p.entries)} objects")
        self.write(role, p.comm, 1, p.cob_id, f"{name} COB-ID (enabled)")

    def read_back(self, role: str) -> dict[str, PdoLayout]:
        """Each PDO as the device reports it (the library's PDO API), checked against the
        plan; the layouts the loop's codecs are compiled from."""
        node = self.nodes[role]
        out = {}
        for p in self.plan.pdos[role]:
            maps = node.tpdo if p.kind == "TPDO" else node.rpdo
            m = maps[1]
            try:
                m.read()
            except canopen.SdoAbortedError as exc:
                raise StartupError(f"{self._who(role)} refused reading back its {p.kind}1: SDO "
                                   f"abort {_abort(exc)}") from None
            got = tuple((v.index, v.subindex, v.length) for v in m.map)
            timer = m.event_timer if m.event_timer is not None else 0
            cob = (m.cob_id or 0) & 0x7FF
            if (got, m.trans_type, cob, bool(m.enabled)) != (p.entries, p.trans_type, p.cob_id, True) \
                    or (p.kind == "RPDO" and timer != p.event_timer_ms):
                back = PdoPlan(p.kind, cob, m.trans_type or 0, timer, got)
                raise StartupError(f"{self._who(role)}: {p.kind}1 reads back as "
                                   f"{back.describe()}{'' if m.enabled else ' (disabled)'}; "
                                   f"written: {p.describe()}")
            out[p.kind] = layout_of(node.object_dictionary, got)
            log.info("%s: %s read back", self._who(role), p.describe())
        return out

    def read_scaling(self) -> dict[str, float]:
        cs = self.plan.settings
        if cs.position_step_nm > 0:
            step_nm = cs.position_step_nm
            log.info("%s: position step %g nm ([canopen] position_step_nm)", self._who("lvdt"), step_nm)
        else:
            step_nm = float(self.read("lvdt", co.OD_MEASURING_STEP, 1))
            log.info("%s: position step %g nm (0x6005:01)", self._who("lvdt"), step_nm)
            if step_nm <= 0:
                raise StartupError(f"{self._who('lvdt')} reports a position step of {step_nm} nm")
        full = co.SPOOL_FULL_SCALE
        if co.OD_SPOOL_REFERENCE in self.nodes["valve"].object_dictionary:
            full = self.read("valve", co.OD_SPOOL_REFERENCE, 1)
            log.info("%s: 100 %% = %d counts (0x6311:01)", self._who("valve"), full)
            if full <= 0:
                raise StartupError(f"{self._who('valve')} reports 100 % = {full} counts")
        return {"step_m": step_nm * 1e-9, "full_scale": full}

    def start_and_wait(self, timeout: float) -> None:
        hb = self.hb
        with hb.cond:
            hb.state.clear()
        for role in ROLES:
            log.info("%s: NMT start", self._who(role))
            self.nodes[role].nmt.send_command(co.NMT_START)
        if self.plan.settings.heartbeat_ms == 0:
            log.info("no heartbeats configured: OPERATIONAL not confirmed")
            return
        if not hb.wait(lambda: all(hb.state.get(r) == co.HB_OPERATIONAL for r in ROLES), timeout):
            bad = [r for r in ROLES if hb.state.get(r) != co.HB_OPERATIONAL]
            raise StartupError("not OPERATIONAL within %g s after NMT start: %s" % (
                timeout, ", ".join(f"{self._who(r)} ({state_name(hb.state.get(r))})" for r in bad)))
        for role in ROLES:
            log.info("%s: OPERATIONAL", self._who(role))


def compile_codecs(dbc_codecs: Mapping[str, Any], found: Mapping[str, Any],
                   plan: StartupPlan) -> ProfileCodecs:
    """The loop's codecs from the read-back layouts (:mod:`ehs_rt.can.canopen.pdo`)."""
    lay = found["layouts"]
    ids = plan.node_ids
    cs = plan.settings
    return ProfileCodecs(dbc_codecs, [
        SyncCodec(cs.sync_counter),
        ValveCommandPdo(co.RPDO1_BASE + ids["valve"], lay["valve"]["RPDO"], found["full_scale"]),
        ValveStatusPdo(co.TPDO1_BASE + ids["valve"], lay["valve"]["TPDO"], found["full_scale"]),
        PositionPdo(co.TPDO1_BASE + ids["lvdt"], lay["lvdt"]["TPDO"], found["step_m"]),
        PressurePdo(co.TPDO1_BASE + ids["pressure"], lay["pressure"]["TPDO"], PRESSURE_CHANNELS,
                    cs.pressure_pa_per_count),
    ])


def start_canopen(bus: can.BusABC, dbc_codecs: Mapping[str, Any], plan: StartupPlan) -> CanopenLink:
    """Run the start-up on ``bus`` (its own bus object) and hand over to the loop.

    :raises StartupError: naming the node and the cause; the network is closed then.
    """
    net = open_network(bus)
    try:
        su = CanopenStartup(net, plan)
        found = su.run()
        codecs = compile_codecs(dbc_codecs, found, plan)
    except BaseException:
        net.disconnect()
        raise
    cs = plan.settings
    monitor = CanopenMonitor(su.nodes, su.hb, plan.node_ids, cs.heartbeat_ms * 1e-3 * cs.heartbeat_factor)
    # from here the network only monitors: its EMCYs and heartbeats
    ids = plan.node_ids.values()
    receive_only(bus, [co.EMCY_BASE + n for n in ids] + [co.HEARTBEAT_BASE + n for n in ids])
    log.info("start-up done: handing over to the loop")
    return CanopenLink(codecs, net, monitor, found["identity"])


def _abort(exc: Any) -> str:
    return f"0x{exc.code:08X} ({canopen.SdoAbortedError.CODES.get(exc.code, 'no meaning in CiA 301')})"


def planned_codecs(plan: StartupPlan, dbc_codecs: Mapping[str, Any]) -> ProfileCodecs:
    """The codecs :func:`compile_codecs` builds when every PDO reads back as planned and the
    devices have the project's EDS (10 nm position step, 100 % = 16384)."""
    layouts: dict[str, dict[str, PdoLayout]] = {}
    for role in ROLES:
        od = canopen.import_od(str(plan.eds[role]), plan.node_ids[role])
        for p in plan.pdos[role]:
            layouts.setdefault(role, {})[p.kind] = layout_of(od, p.entries)
    step_nm = plan.settings.position_step_nm or 10.0
    return compile_codecs(dbc_codecs, {"layouts": layouts, "step_m": step_nm * 1e-9,
                                       "full_scale": co.SPOOL_FULL_SCALE}, plan)
