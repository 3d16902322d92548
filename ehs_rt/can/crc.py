"""E2E protection: CRC-8 SAE J1850 and the per-message data id (AUTOSAR E2E profile 1 style).

The CRC of an 8-byte frame covers the *data id* followed by data bytes 0..6 and is stored
in byte 7. The data id is the 11-bit frame id as two bytes, low byte first, then high byte
(E2E profile 1 "both" mode): 0x181 and 0x281 share their low byte, so a low-byte-only id
would not tell Controller_Status from Controller_Estimates.

CRC-8 SAE J1850: polynomial 0x1D, initial value 0xFF, final xor 0xFF, no reflection;
``crc8_j1850(b"123456789") == 0x4B``.

The hot path never runs the bytewise loop. The CRC is affine over GF(2) for a fixed
length, so ``crc(id, d0..d6) = K_id ^ L0[d0] ^ ... ^ L6[d6]`` where ``K_id`` is the CRC of
the data id followed by seven zero bytes and ``L_p[b]`` is the (linear) contribution of
byte value ``b`` at data position ``p``. :func:`field_table` merges adjacent positions
into one 16-bit table, so a codec needs one lookup per 8- or 16-bit struct field; the
tables are ``bytes`` objects, so a signed field indexes with its negative value directly
(Python's negative index is the two's complement position).
"""

from __future__ import annotations

import functools

import numpy as np

POLY = 0x1D
INIT = 0xFF
XOR_OUT = 0xFF
#: bytes covered by the CRC after the data id (bytes 0..6 of an 8-byte frame)
PROTECTED_BYTES = 7


def _make_table() -> bytes:
    table = bytearray(256)
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ POLY) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table[i] = c
    return bytes(table)


#: bytewise lookup table of the polynomial (shift-register step for one input byte)
CRC8_TABLE = _make_table()


def crc8_j1850(data: bytes | bytearray | memoryview, crc: int = INIT) -> int:
    """CRC-8 SAE J1850 of ``data`` (init 0xFF, xor-out 0xFF): ``b"123456789"`` -> 0x4B.

    Reference implementation for tests and tools; codecs use precomputed tables.
    """
    t = CRC8_TABLE
    for b in data:
        crc = t[crc ^ b]
    return crc ^ XOR_OUT


def data_id(frame_id: int) -> bytes:
    """The two data-id bytes of an 11-bit frame id: low byte, then high byte."""
    if not 0 <= frame_id <= 0x7FF:
        raise ValueError(f"frame id 0x{frame_id:X} is not an 11-bit id (0..0x7FF)")
    return bytes((frame_id & 0xFF, frame_id >> 8))


def e2e_crc(frame_id: int, data: bytes | bytearray | memoryview) -> int:
    """The CRC byte of a frame: CRC-8 SAE J1850 over the data id and ``data[0:7]``."""
    return crc8_j1850(data_id(frame_id) + bytes(data[:PROTECTED_BYTES]))


def id_constant(frame_id: int) -> int:
    """``K_id``: CRC of the data id followed by seven zero bytes."""
    return crc8_j1850(data_id(frame_id) + bytes(PROTECTED_BYTES))


@functools.cache
def _position_table(pos: int) -> np.ndarray:
    """Linear contribution ``L_pos[b]`` of byte value b at data position ``pos`` (0..6)."""
    zero = crc8_j1850(bytes(2 + PROTECTED_BYTES))
    out = np.empty(256, dtype=np.uint8)
    for b in range(256):
        frame = bytearray(2 + PROTECTED_BYTES)
        frame[2 + pos] = b
        out[b] = crc8_j1850(frame) ^ zero
    return out


@functools.cache
def field_table(offset: int, width: int) -> bytes:
    """CRC contribution of a little-endian unsigned field of ``width`` bytes (1 or 2)
    starting at data byte ``offset``; index with the field's raw value (a negative
    two's-complement value indexes from the end, which is the same entry)."""
    if width == 1 and 0 <= offset < PROTECTED_BYTES:
        return _position_table(offset).tobytes()
    if width == 2 and 0 <= offset < PROTECTED_BYTES - 1:
        lo, hi = _position_table(offset), _position_table(offset + 1)
        # index = b_lo | b_hi << 8  ->  row b_hi, column b_lo
        return np.bitwise_xor.outer(hi, lo).ravel().tobytes()
    raise ValueError(f"no CRC table for a {width}-byte field at byte {offset}")
