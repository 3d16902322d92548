"""Why a received frame was not accepted (codes returned by ``Codec.unpack`` and counted by
:class:`ehs_rt.can.validator.FrameValidator`)."""

from __future__ import annotations

import enum


class Reject(enum.IntEnum):
    """Receive verdict of one frame; ``OK`` (0) is falsy, every reason is truthy."""

    OK = 0
    #: data length differs from the DBC length of the message
    DLC = 1
    #: E2E CRC-8 over data id and bytes 0..6 does not match byte 7
    CRC = 2
    #: counter is not the expected one (SYNC answer for another cycle, repeated or out of sequence)
    COUNTER = 3
    #: a signal lies outside its DBC [min|max]
    RANGE = 4
    #: a remote, error or CAN FD frame with one of our (11-bit) ids
    FRAME = 5


#: the reasons a frame can be rejected for (``Reject.OK`` excluded)
REASONS: tuple[Reject, ...] = tuple(r for r in Reject if r is not Reject.OK)
