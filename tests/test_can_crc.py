"""E2E CRC-8 SAE J1850 and the per-position tables the codecs use."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from ehs_rt.can import crc8_j1850, data_id, e2e_crc
from ehs_rt.can.crc import field_table, id_constant


def _bitwise(data: bytes) -> int:
    """Textbook MSB-first shift register: poly 0x1D, init 0xFF, xor-out 0xFF."""
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def test_check_value() -> None:
    assert crc8_j1850(b"123456789") == 0x4B
    assert crc8_j1850(b"") == 0x00  # init 0xFF xor-out 0xFF
    assert crc8_j1850(b"\x00\x00\x00\x00") == 0x59  # AUTOSAR SWS CRC library example
    assert crc8_j1850(b"\xf2\x01\x83") == 0x37


@given(st.binary(max_size=16))
def test_table_driven_equals_bitwise(data: bytes) -> None:
    assert crc8_j1850(data) == _bitwise(data)


@given(st.integers(0, 0x7FF), st.binary(min_size=7, max_size=7))
def test_affine_decomposition_used_by_the_codecs(frame_id: int, data: bytes) -> None:
    """crc(id, d0..d6) = K_id ^ L01[d0 d1] ^ L23[d2 d3] ^ L4[d4] ^ L56[d5 d6]."""
    want = _bitwise(data_id(frame_id) + data)
    assert e2e_crc(frame_id, data + b"\xAA") == want  # byte 7 is not covered
    got = (id_constant(frame_id)
           ^ field_table(0, 2)[int.from_bytes(data[0:2], "little")]
           ^ field_table(2, 2)[int.from_bytes(data[2:4], "little")]
           ^ field_table(4, 1)[data[4]]
           ^ field_table(5, 2)[int.from_bytes(data[5:7], "little")])
    assert got == want
    # a signed 16-bit field indexes the table with its negative value
    v = int.from_bytes(data[2:4], "little", signed=True)
    assert field_table(2, 2)[v] == field_table(2, 2)[v & 0xFFFF]


def test_data_id_is_low_then_high_byte() -> None:
    assert data_id(0x181) == b"\x81\x01" and data_id(0x281) == b"\x81\x02"
    frame = bytes(7)
    assert e2e_crc(0x181, frame) != e2e_crc(0x281, frame)
