"""The CAN layer: the DBC contract, precompiled fast codecs with E2E protection, receive
validation, bus opening and bus-load arithmetic. Knows frames, not control.

Example::

    from ehs_rt.can import load_codecs, FrameValidator, Reject
    codecs = load_codecs()                     # dbc/ehs.dbc
    cmd = codecs["Valve_Command"]
    cmd.values[cmd.index("SpoolSetpoint")] = 12.5
    cmd.pack(k & 0xFF); bus.send(cmd.msg)

See ``docs/can.md`` for the frame table, E2E, scalings and decoding traffic.
"""

from ehs_rt.can.bus import (DEFAULT_BITRATE, BusOpenError, BusOptions, effective_bitrate, open_bus,
                            resolve_config)
from ehs_rt.can.busload import (DEFAULT_LIMIT, BusLoadError, BusLoadReport, MessageLoad,
                                check_bus_load, compute_bus_load, frame_bits)
from ehs_rt.can.codec import DEFAULT_DBC, Codec, Codecs, DbcError, SignalSpec, load_codecs, load_dbc
from ehs_rt.can.crc import crc8_j1850, data_id, e2e_crc
from ehs_rt.can.reject import REASONS, Reject
from ehs_rt.can.validator import FrameValidator

__all__ = [
    "DEFAULT_BITRATE", "DEFAULT_DBC", "DEFAULT_LIMIT", "REASONS",
    "BusLoadError", "BusLoadReport", "BusOpenError", "BusOptions", "Codec", "Codecs", "DbcError",
    "FrameValidator", "MessageLoad", "Reject", "SignalSpec",
    "check_bus_load", "compute_bus_load",
    "crc8_j1850", "data_id", "e2e_crc", "effective_bitrate", "frame_bits", "load_codecs",
    "load_dbc", "open_bus", "resolve_config",
]
