"""``[bus]`` (which profile the bus speaks) and ``[canopen]`` (the CANopen profile's nodes,
start-up and scalings): docs/canopen.md.

Example ``axis.toml``::

    [bus]
    profile = "canopen"      # or "dbc" (the default: dbc/ehs.dbc, E2E-protected frames)

    [canopen]
    valve_node = 0x20
    valve_eds = "moog_d636.dcf"   # a vendor's DCF / EDS, relative to this file ("" = the project's)
    sync_counter = 0              # 0x1019: 0 = SYNC without a counter (DLC 0), 2..240
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

from ehs_rt.config import ConfigError, from_table, param, validate

#: the tables this module reads (registered in pyproject.toml)
PROFILE_TABLES = ("bus", "canopen")
PROFILES = ("dbc", "canopen")


@dataclass(frozen=True)
class BusSettings:
    """``[bus]``: the frame profile, chosen once at start-up."""

    profile: str = param("dbc", choices=PROFILES,
                         doc="dbc: dbc/ehs.dbc's frames with E2E CRC and counter; canopen: "
                             "CiA 301 SYNC and PDOs of CiA 408 / 406 / 404 devices")

    def __post_init__(self) -> None:
        validate(self, "bus")


@dataclass(frozen=True)
class CanopenSettings:
    """``[canopen]``: the devices, their start-up and the scalings not read from them."""

    valve_node: int = param(0x20, "", ge=1, le=127, doc="the CiA 408 valve's node id")
    lvdt_node: int = param(0x10, "", ge=1, le=127, doc="the CiA 406 position transducer's node id")
    pressure_node: int = param(0x11, "", ge=1, le=127, doc="the CiA 404 pressure node's node id")
    valve_eds: str = param("", doc="EDS / DCF of the valve (\"\": the project's)")
    lvdt_eds: str = param("", doc="EDS / DCF of the position transducer (\"\": the project's)")
    pressure_eds: str = param("", doc="EDS / DCF of the pressure node (\"\": the project's)")
    vendor_id: int = param(0, "", ge=0, doc="0x1018:1 every node must report (0: not checked)")
    sync_counter: int = param(0, "", ge=0, le=240,
                              doc="0x1019 of every node: 0 = SYNC without a counter (DLC 0), "
                                  "2..240 = counter 1..N (DLC 1)")
    heartbeat_ms: int = param(100, "ms", ge=0, le=65535,
                              doc="the nodes' producer heartbeat time 0x1017 (0: none, not checked)")
    heartbeat_factor: float = param(3.0, "", ge=1.5, le=20,
                                    doc="a node silent for this many heartbeat times is a fault")
    consumer_ms: int = param(0, "ms", ge=0, le=65535,
                             doc="the nodes' consumer time 0x1016:1 of the controller's "
                                 "heartbeat (0: not watched; the valve's RPDO timeout "
                                 "watches the controller every cycle)")
    boot_timeout_s: float = param(2.0, "s", gt=0, le=60,
                                  doc="wait this long for every boot-up after NMT reset communication")
    sdo_timeout_s: float = param(0.5, "s", gt=0, le=60,
                                 doc="wait this long for each SDO response (then one retry)")
    state_timeout_s: float = param(1.0, "s", gt=0, le=60,
                                   doc="wait this long for every node's OPERATIONAL heartbeat")
    position_step_nm: float = param(0.0, "nm", ge=0,
                                    doc="position value step (0: read from 0x6005:1)")
    pressure_pa_per_count: float = param(500.0, "Pa", gt=0,
                                         doc="one count of the pressure process values "
                                             "0x7130:1..3 (P_A, P_B, P_S)")

    def __post_init__(self) -> None:
        validate(self, "canopen")
        if self.sync_counter == 1:
            raise ConfigError("[canopen] sync_counter = 1 is invalid; valid: 0 (no counter) or "
                              "2..240 (CiA 301 0x1019)")
        nodes = (self.valve_node, self.lvdt_node, self.pressure_node)
        if len(set(nodes)) != 3:
            raise ConfigError("[canopen] valve_node, lvdt_node and pressure_node must differ; "
                              f"got 0x{nodes[0]:02X}, 0x{nodes[1]:02X}, 0x{nodes[2]:02X}")
        if 1 in nodes:
            raise ConfigError("[canopen] node id 1 is the controller's own; choose 2..127")


def bus_settings(raw: Mapping[str, Any], profile: str | None = None) -> BusSettings:
    """``[bus]`` of an axis file, ``profile`` (a command-line choice) replacing its key."""
    over = {} if profile is None else {"profile": profile}
    return from_table(BusSettings, raw.get("bus"), "bus", **over)


def canopen_settings(raw: Mapping[str, Any]) -> CanopenSettings:
    """``[canopen]`` of an axis file."""
    return from_table(CanopenSettings, raw.get("canopen"), "canopen")
