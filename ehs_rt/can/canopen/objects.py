"""CANopen ids and objects the CANopen profile uses (CiA 301, CiA 408, CiA 406, CiA 404).

Only numbers and their meaning: no ``canopen`` import (the CAN layer's per-cycle codecs
must not need the library). docs/canopen.md has the tables.
"""

from __future__ import annotations

from enum import IntEnum
from pathlib import Path

# ---- CiA 301 communication ids (the predefined connection set) --------------------------
NMT_ID = 0x000            #: NMT module control (command, node id)
SYNC_ID = 0x080           #: SYNC
EMCY_BASE = 0x080         #: EMCY of node n: 0x080 + n
TPDO1_BASE = 0x180        #: TPDO1 of node n: 0x180 + n
RPDO1_BASE = 0x200        #: RPDO1 of node n: 0x200 + n
SDO_TX_BASE = 0x580       #: SDO server -> client of node n
SDO_RX_BASE = 0x600       #: SDO client -> server of node n
HEARTBEAT_BASE = 0x700    #: heartbeat / boot-up of node n

#: NMT command specifiers (CiA 301 7.2.8.3.1)
NMT_START, NMT_STOP, NMT_PRE_OPERATIONAL = 0x01, 0x02, 0x80
NMT_RESET_NODE, NMT_RESET_COMMUNICATION = 0x81, 0x82

#: NMT states in a heartbeat
HB_BOOTUP, HB_STOPPED, HB_OPERATIONAL, HB_PRE_OPERATIONAL = 0x00, 0x04, 0x05, 0x7F

# ---- CiA 301 objects -------------------------------------------------------------------
OD_DEVICE_TYPE = 0x1000          #: low 16 bits: the device profile number
OD_ERROR_REGISTER = 0x1001
OD_SYNC_COUNTER_OVERFLOW = 0x1019  #: 0: SYNC without counter; 2..240: counter 1..N
OD_CONSUMER_HEARTBEAT = 0x1016   #: sub n: node id << 16 | time [ms]
OD_PRODUCER_HEARTBEAT = 0x1017   #: [ms]
OD_IDENTITY = 0x1018             #: 1 vendor id, 2 product code, 3 revision, 4 serial
OD_RPDO_COMM = 0x1400            #: + n-1: 1 COB-ID, 2 transmission type, 5 event timer [ms]
OD_RPDO_MAP = 0x1600
OD_TPDO_COMM = 0x1800            #: + n-1: 1 COB-ID, 2 transmission type, 5 event timer [ms]
OD_TPDO_MAP = 0x1A00
PDO_COB_INVALID = 1 << 31        #: COB-ID bit 31: the PDO does not exist / is disabled

#: PDO transmission types (CiA 301 7.5.2.35/36)
TT_SYNC_EVERY = 1                #: 1..240: on every n-th SYNC
TT_SYNC_MAX = 240
TT_EVENT = 255                   #: event-driven (device profile), event timer = timeout (RPDO)

#: SYNC counter overflow values CiA 301 allows besides 0
SYNC_COUNTER_MIN, SYNC_COUNTER_MAX = 2, 240

# ---- device profiles -------------------------------------------------------------------
PROFILE_VALVE = 408              #: CiA 408 fluid power (proportional valves)
PROFILE_ENCODER = 406            #: CiA 406 encoders
PROFILE_MEASURING = 404          #: CiA 404 measuring devices

# CiA 408 valve objects
OD_VALVE_CONTROL_WORD = 0x6040   #: UNSIGNED16, bits D H M R
OD_VALVE_STATUS_WORD = 0x6041    #: UNSIGNED16, bits D H M R (R = 0: a fault state)
OD_VALVE_DEVICE_MODE = 0x6042    #: INTEGER8, 1 = set-point input via the bus
OD_SPOOL_SETPOINT = 0x6300       #: INTEGER16, sub 1 (16384 = 100 % by default)
OD_SPOOL_ACTUAL = 0x6301         #: INTEGER16, sub 1
OD_SPOOL_REFERENCE = 0x6311      #: INTEGER16, sub 1: the value of 100 % (16384)
OD_SPOOL_HOLD_SETPOINT = 0x6314  #: INTEGER16, sub 1: spool set-point in HOLD
DEVICE_MODE_BUS = 1

# CiA 406 encoder
OD_POSITION_VALUE = 0x6004       #: INTEGER32 here (a linear, centre-zero transducer)
OD_MEASURING_STEP = 0x6005       #: sub 1: position step [nm]

# CiA 404 measuring device: analogue inputs
OD_AI_PV_INT16 = 0x7130          #: sub n: process value of channel n (INTEGER16)
#: the emulated pressure node's unit of 0x7130 [Pa] (its EDS: 0.5 kPa, the DBC's resolution)
EMULATED_PA_PER_COUNT = 500.0

SPOOL_FULL_SCALE = 16384         #: counts of 100 % of the spool stroke (CiA 408)


class NodeRole(IntEnum):
    """The three devices of the axis, by their default node id."""

    LVDT = 0x10
    PRESSURE = 0x11
    VALVE = 0x20


#: the controller's own node id (its heartbeat 0x701, Controller_Status = TPDO1 0x181)
CONTROLLER_NODE_ID = 1

#: EMCY error codes used here (CiA 301 table 21 and 7.2.7.1)
EMCY_ERROR_RESET = 0x0000
EMCY_GENERIC = 0x1000
EMCY_DEVICE_HARDWARE = 0x5000
EMCY_HEARTBEAT = 0x8130           #: life guard or heartbeat error
EMCY_PDO_LENGTH = 0x8210          #: PDO not processed due to a length error
EMCY_SYNC_LENGTH = 0x8240         #: unexpected SYNC data length
EMCY_RPDO_TIMEOUT = 0x8250        #: RPDO timeout

EMCY_MEANINGS = {
    EMCY_ERROR_RESET: "error reset / no error",
    EMCY_GENERIC: "generic error",
    EMCY_DEVICE_HARDWARE: "device hardware",
    EMCY_HEARTBEAT: "life guard or heartbeat error",
    EMCY_PDO_LENGTH: "PDO not processed due to a length error",
    EMCY_SYNC_LENGTH: "unexpected SYNC data length",
    EMCY_RPDO_TIMEOUT: "RPDO timeout",
}


def emcy_meaning(code: int) -> str:
    """CiA 301's name of an EMCY error code (its class when the code is not listed)."""
    if code in EMCY_MEANINGS:
        return EMCY_MEANINGS[code]
    classes = {0x1: "generic", 0x2: "current", 0x3: "voltage", 0x4: "temperature",
               0x5: "device hardware", 0x6: "device software", 0x7: "additional modules",
               0x8: "monitoring / communication", 0x9: "external error", 0xF: "additional functions",
               0xFF: "device specific"}
    hi = code >> 12
    return classes.get(code >> 8 if code >> 8 == 0xFF else hi, "unknown") + " error"


#: the project's EDS files (package data), by device role
EDS_FILES = {"valve": "valve_cia408.eds", "lvdt": "position_cia406.eds",
             "pressure": "pressure_cia404.eds"}


def project_eds(role: str) -> Path:
    """The project's minimal EDS of ``role`` ("valve", "lvdt", "pressure")."""
    return Path(__file__).resolve().parent.parent.parent / "data" / "canopen" / EDS_FILES[role]
