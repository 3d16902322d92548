"""The CANopen profile's frames (CiA 301 SYNC, CiA 408 / 406 / 404 PDOs): ids, objects and
the hand-written per-cycle codecs, compiled from PDO mappings. No ``canopen`` import: the
library is the start-up's (:mod:`ehs_rt.runtime.canopen_startup`), never the cycle's.
See docs/canopen.md.
"""

from ehs_rt.can.canopen.cia408 import STATUS_WORD, device_state
from ehs_rt.can.canopen.pdo import (MappedObject, PdoLayout, PositionPdo, PressurePdo,
                                    ProfileCodecs, SyncCodec, ValveCommandPdo, ValveStatusPdo,
                                    layout_of)

__all__ = ["STATUS_WORD", "MappedObject", "PdoLayout", "PositionPdo", "PressurePdo",
           "ProfileCodecs", "SyncCodec", "ValveCommandPdo", "ValveStatusPdo", "device_state",
           "layout_of"]
