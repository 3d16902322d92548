"""The emulator's outgoing frames: messages that copy cheaply, and sensor frames packed by a
numba kernel from a table derived from the codecs.

python-can's ``virtual`` bus hands every receiver ``copy.deepcopy(msg)``. For a plain
``can.Message`` that is slow (``Message.__deepcopy__`` deep-copies the ``bytearray``
payload through ``__reduce_ex__`` and rebuilds the message through its keyword
constructor). :class:`TxFrame` is a ``can.Message`` whose ``__deepcopy__`` builds the same
copy directly, several times faster (figures: docs/firmware_sim.md): a new message with
every attribute and its own ``bytearray`` copy of the payload. The bus, its API and the
frame are unchanged.

:func:`frame_table` turns a codec's signal list (``ehs_rt.can.Codec.signals``, from the
DBC) into a float table, and :func:`pack_frame` (njit) packs physical values into the
codec's own ``data`` buffer from it: scaled and rounded as the codec rounds (half to even,
``(value - offset) / scale``), Counter, CRC-8 SAE J1850 over the data id and bytes 0..6.
A value whose raw integer does not fit its field (or NaN, inf) is refused, and the caller
packs that frame with the codec (which saturates and counts it, or raises for NaN), so
every frame on the bus carries exactly the codec's bytes.
"""

from __future__ import annotations

from collections.abc import Mapping

import can
import numpy as np

from ehs_rt._jit import njit
from ehs_rt.can.codec import COUNTER, CRC, Codec
from ehs_rt.can.crc import CRC8_TABLE, XOR_OUT, crc8_j1850, data_id

_new_message = can.Message.__new__


class TxFrame(can.Message):
    """A ``can.Message`` whose deep copy is cheap (see the module docstring); the emulator
    sends one per frame id, its ``data`` the codec's preallocated buffer."""

    __slots__ = ()

    def __deepcopy__(self, memo: dict | None) -> TxFrame:
        m = _new_message(TxFrame)
        m.timestamp = self.timestamp
        m.arbitration_id = self.arbitration_id
        m.is_extended_id = self.is_extended_id
        m.is_remote_frame = self.is_remote_frame
        m.is_error_frame = self.is_error_frame
        # python-can channels are names or numbers (immutable); deep-copy anything else
        ch = self.channel
        m.channel = ch if ch is None or type(ch) in (str, int) else _deepcopy(ch, memo)
        m.dlc = self.dlc
        m.data = bytearray(self.data)
        m.is_fd = self.is_fd
        m.is_rx = self.is_rx
        m.bitrate_switch = self.bitrate_switch
        m.error_state_indicator = self.error_state_indicator
        return m


def _deepcopy(obj, memo):
    import copy

    return copy.deepcopy(obj, memo)


def tx_frame(codec: Codec) -> TxFrame:
    """A :class:`TxFrame` for ``codec``'s frame id wrapping ``codec.data`` (no copy)."""
    return TxFrame(arbitration_id=codec.frame_id, is_extended_id=False, data=codec.data)


#: CRC-8 SAE J1850 bytewise table (a compile-time constant of the kernel)
_CRC8 = np.frombuffer(CRC8_TABLE, dtype=np.uint8).copy()

# header row of a frame table: number of signals, CRC after the data id
H_NSIG, H_SEED = 0, 1
# signal rows: source (io slot, or SRC_COUNTER / SRC_CRC), bit position, bits, raw limits,
# scale, offset
R_SRC, R_START, R_LEN, R_LO, R_HI, R_SCALE, R_OFFSET = range(7)
SRC_COUNTER, SRC_CRC = -1.0, -2.0
_ROW = 7


def frame_table(codecs: tuple[Codec, ...], sources: tuple[Mapping[str, int], ...],
                zero_slot: int) -> np.ndarray:
    """Pack tables of E2E frames: (n_frames, 1 + max signals, 7) float64.

    :param codecs: the frames' codecs (8-byte frames with Counter and CRC).
    :param sources: per frame, signal name -> io slot holding its physical value.
    :param zero_slot: io slot that holds 0.0, for signals the emulator does not set
        (their codec value stays 0 too).
    :raises ValueError: for a frame the kernel cannot pack (not E2E, a field beyond bit 55).
    """
    rows = 1 + max(len(c.signals) for c in codecs)
    tab = np.zeros((len(codecs), rows, _ROW))
    for f, (codec, src) in enumerate(zip(codecs, sources)):
        if not codec.e2e or codec.length != 8:
            raise ValueError(f"{codec.name}: the sensor kernel packs 8-byte E2E frames only")
        unknown = set(src) - set(codec.signal_names)
        if unknown:
            raise ValueError(f"{codec.name} has no signal {sorted(unknown)[0]!r}")
        # the CRC register after the data id (crc8_j1850 undoes its final XOR)
        seed = crc8_j1850(data_id(codec.frame_id)) ^ XOR_OUT
        tab[f, 0, H_NSIG], tab[f, 0, H_SEED] = len(codec.signals), seed
        for j, s in enumerate(codec.signals, start=1):
            if s.name == CRC:
                where = SRC_CRC
            elif s.name == COUNTER:
                where = SRC_COUNTER
            else:
                where = float(src.get(s.name, zero_slot))
                if s.start + s.length > 48:
                    raise ValueError(f"{codec.name}.{s.name} reaches into the Counter byte")
            tab[f, j] = (where, s.start, s.length, s.raw_min, s.raw_max, s.scale, s.offset)
    return tab


@njit
def pack_frame(buf: np.ndarray, tab: np.ndarray, f: int, io: np.ndarray, counter: int) -> bool:
    """Pack frame ``f`` of ``tab`` into ``buf`` (8 uint8) from the physical values in
    ``io``, with Counter ``counter`` and the CRC. False (``buf`` then undefined) if a raw
    value does not fit its field: the caller packs that frame with the codec instead."""
    n = int(tab[f, 0, H_NSIG])
    word = 0
    for j in range(1, n + 1):
        row = tab[f, j]
        src = row[R_SRC]
        if src == SRC_CRC:
            continue
        if src == SRC_COUNTER:
            raw = counter & 255
        else:
            x = np.rint((io[int(src)] - row[R_OFFSET]) / row[R_SCALE])  # half to even, as round()
            if not row[R_LO] <= x <= row[R_HI]:  # also NaN
                return False
            raw = int(x)
        length = int(row[R_LEN])
        word |= (raw & ((1 << length) - 1)) << int(row[R_START])
    crc = int(tab[f, 0, H_SEED])
    for b in range(7):
        byte = (word >> (8 * b)) & 255
        buf[b] = byte
        crc = _CRC8[crc ^ byte]
    buf[7] = crc ^ XOR_OUT
    return True
