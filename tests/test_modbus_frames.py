"""The driver's Modbus RTU framing against the specification's examples and against pymodbus, an
implementation it shares nothing with."""

from __future__ import annotations

import random
import struct

import pytest
from pymodbus.framer.rtu import FramerRTU

from drivers.modbus.frames import (
    BadReply,
    ExceptionReply,
    check_write_echo,
    crc16,
    crc_ok,
    decode,
    encode,
    read_request,
    read_words,
    write_request,
)
from drivers.modbus.map import Register


def pymodbus_frame(body: bytes) -> bytes:
    return body + FramerRTU.compute_CRC(body).to_bytes(2, "big")


def test_crc_of_the_specification_example() -> None:
    # Modbus over Serial Line v1.02, the CRC example: slave 0x11 reads 3 registers from 0x006B;
    # the CRC 0x8776 goes on the wire low byte first
    assert read_request(0x11, 0x006B, 3) == bytes.fromhex("11 03 00 6B 00 03 76 87")


def test_crc_agrees_with_pymodbus_on_random_frames() -> None:
    rng = random.Random(1)
    for _ in range(200):
        body = rng.randbytes(rng.randint(1, 40))
        assert crc16(body).to_bytes(2, "little") == pymodbus_frame(body)[-2:]


def test_write_request_is_the_application_protocol_example() -> None:
    # MODBUS Application Protocol v1.1b3, 6.12: write 0x000A, 0x0102 to registers 2 and 3
    frame = write_request(0x11, 0x0001, [0x000A, 0x0102])
    assert frame[1:-2] == bytes.fromhex("10 00 01 00 02 04 00 0A 01 02")
    assert frame == pymodbus_frame(bytes.fromhex("11 10 00 01 00 02 04 00 0A 01 02"))


def test_replies_are_checked() -> None:
    good = pymodbus_frame(bytes.fromhex("01 03 04 00 01 FF FE"))
    assert crc_ok(good)
    assert read_words(good, 2) == (1, 0xFFFE)
    with pytest.raises(BadReply, match="carries 4 bytes, expected 6"):
        read_words(good, 3)
    with pytest.raises(ExceptionReply, match="0x02 .illegal data address. to FC03"):
        read_words(pymodbus_frame(bytes.fromhex("01 83 02")), 2)
    corrupted = good[:-1] + bytes([good[-1] ^ 1])
    assert not crc_ok(corrupted)
    echo = pymodbus_frame(bytes.fromhex("01 10 00 10 00 02"))
    check_write_echo(echo, 16, 2)
    with pytest.raises(BadReply, match="echoes address 16, 2 registers; expected 17, 2"):
        check_write_echo(echo, 17, 2)


@pytest.mark.parametrize("value", [0, 1, -1, 123456789, -123456789, 2**31 - 1, -(2**31)])
@pytest.mark.parametrize("high_first", [True, False])
def test_int32_word_order(value: int, high_first: bool) -> None:
    reg = Register(address=0, type="int32")
    hi, lo = struct.unpack(">HH", struct.pack(">i", value))
    words = encode(value, reg, high_first)
    assert words == ([hi, lo] if high_first else [lo, hi])
    assert decode(tuple(words), 0, reg, high_first) == value


def test_int16_and_range() -> None:
    reg = Register(address=0, type="int16")
    assert encode(-2, reg, True) == [0xFFFE]
    assert decode((0xFFFE,), 0, reg, True) == -2
    with pytest.raises(ValueError, match="40000 does not fit a int16 register"):
        encode(40000, reg, True)
