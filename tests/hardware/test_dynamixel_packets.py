"""Protocol 2.0 packets byte for byte: e-manual worked examples and dynamixel_sdk."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st
from sdk_port import sdk_bytes

from beambots.hardware import dynamixel as dxl
from beambots.hardware._serialbus import CorruptPacket, Packet, Status

sdk = pytest.importorskip("dynamixel_sdk")
from dynamixel_sdk.protocol2_packet_handler import Protocol2PacketHandler  # noqa: E402


# Worked examples from the ROBOTIS e-manual, "DYNAMIXEL Protocol 2.0", section 5
# (instruction details). Each packet is header, id, length, instruction, params, CRC.
def test_ping_example():
    # 5.1.3 Ping ID 1: FF FF FD 00 | 01 | 03 00 | 01 | 19 4E
    assert dxl.ping_packet(1) == bytes.fromhex("FFFFFD00 01 0300 01 194E")


def test_read_example():
    # 5.2.3 Read ID 1 Present Position (132 = 0x84, 4 bytes): params 84 00 04 00, CRC 1D 15
    assert dxl.read_packet(1, dxl.ADDR_PRESENT_POSITION, 4) == bytes.fromhex("FFFFFD00 01 0700 02 84000400 1D15")


def test_write_example():
    # 5.3.3 Write ID 1 Goal Position (116 = 0x74) = 512 (00 02 00 00), CRC CA 89
    assert (dxl.write_packet(1, dxl.ADDR_GOAL_POSITION, (512).to_bytes(4, "little"))
            == bytes.fromhex("FFFFFD00 01 0900 03 7400 00020000 CA89"))


def test_sync_write_example():
    # 5.11.3 Sync Write Goal Position: id 1 <- 150 (0x96), id 2 <- 170 (0xAA); length 0x11; CRC 82 87
    pkt = dxl.sync_write_packet(dxl.ADDR_GOAL_POSITION, 4, {1: (150).to_bytes(4, "little"),
                                                             2: (170).to_bytes(4, "little")})
    assert pkt == bytes.fromhex("FFFFFD00 FE 1100 83 7400 0400 01 96000000 02 AA000000 8287")


def test_status_examples_parse():
    # 5.1.3 ping status: model 0x0406 (1030), firmware 0x26; 5.2.3 read status: 0x000000A6.
    ping = bytearray.fromhex("FFFFFD00 01 0700 55 00 0604 26 655D")
    read = bytearray.fromhex("FFFFFD00 01 0800 55 00 A6000000 8CC0")
    assert dxl.to_status(dxl.parse_packet(ping)) == Status(1, 0, bytes.fromhex("060426"))
    assert dxl.to_status(dxl.parse_packet(read)) == Status(1, 0, bytes.fromhex("A6000000"))


def test_crc_table_is_polynomial_0x8005():
    # The table is the e-manual's; check every entry against the polynomial bit by bit.
    def entry(i: int) -> int:
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else crc << 1
        return crc & 0xFFFF
    assert list(dxl._CRC_TABLE) == [entry(i) for i in range(256)]


@given(st.binary(max_size=64))
def test_crc_equals_sdk(data):
    assert dxl.crc16(data) == Protocol2PacketHandler().updateCRC(0, list(data), len(data))


def test_packets_equal_sdk():
    h = Protocol2PacketHandler()
    assert dxl.ping_packet(7) == sdk_bytes(h.ping, 7)
    assert dxl.read_packet(3, 132, 4) == sdk_bytes(h.readTx, 3, 132, 4)
    assert dxl.write_packet(3, 64, b"\x01") == sdk_bytes(h.write1ByteTxOnly, 3, 64, 1)
    assert dxl.write_packet(3, 116, (4095).to_bytes(4, "little")) == sdk_bytes(h.write4ByteTxOnly, 3, 116, 4095)
    params = [1, 0, 2, 0, 9, 0]
    assert (dxl.sync_write_packet(64, 1, {1: b"\x00", 2: b"\x00", 9: b"\x00"})
            == sdk_bytes(h.syncWriteTxOnly, 64, 1, params, len(params)))


def test_stuffing_equals_sdk():
    # A goal position whose bytes are FF FF FD: the params must be stuffed.
    # dynamixel_sdk 4.1's txPacket drops the result of addStuffing when stuffing
    # changes the length (it rebinds a local list), so its *transmitted* packet is
    # unstuffed; compare against its addStuffing + updateCRC, which follow the manual.
    data = [0xFF, 0xFF, 0xFD, 0x00]
    ours = dxl.write_packet(1, 116, bytes(data))
    h = Protocol2PacketHandler()
    raw = [0xFF, 0xFF, 0xFD, 0x00, 1, 9, 0, dxl.INST_WRITE, 116, 0, *data, 0, 0]
    stuffed = h.addStuffing(raw)
    crc = h.updateCRC(0, stuffed, len(stuffed) - 2)
    assert ours == bytes(stuffed[:-2]) + crc.to_bytes(2, "little")
    assert ours[7:-2] == bytes.fromhex("03 7400 FFFFFDFD 00")
    assert int.from_bytes(ours[5:7], "little") == 1 + 2 + 4 + 1 + 2   # the stuffed FD counts
    assert dxl.parse_packet(bytearray(ours)) == Packet(1, dxl.INST_WRITE, bytes.fromhex("7400 FFFFFD00"))


@given(st.binary(max_size=40))
def test_stuff_unstuff_round_trip(body):
    stuffed = dxl.stuff(body)
    assert dxl.unstuff(stuffed) == body
    assert b"\xff\xff\xfd" not in stuffed.replace(b"\xff\xff\xfd\xfd", b"")


@given(st.integers(0, 252), st.integers(0, 0xFF), st.binary(max_size=30))
def test_status_round_trip_with_error_byte(servo_id, error, params):
    pkt = dxl.status_packet(servo_id, error, params)
    assert dxl.packet_reader().feed(pkt) == [Packet(servo_id, dxl.INST_STATUS, bytes([error]) + params)]
    assert dxl.to_status(dxl.parse_packet(bytearray(pkt))) == Status(servo_id, error, params)


def test_error_byte_alert_bit_and_number():
    st_ = dxl.to_status(dxl.parse_packet(bytearray(dxl.status_packet(1, 0x80 | 7))))
    assert st_.error & dxl.ERROR_ALERT and dxl.ERROR_NAMES[st_.error & 0x7F] == "access error"


def test_corrupt_crc_is_reported_and_stream_resyncs():
    good = dxl.status_packet(2, 0, b"\x01")
    bad = bytearray(dxl.status_packet(1, 0, b"\x01"))
    bad[-1] ^= 0x01
    out = dxl.packet_reader().feed(b"\x00\x13" + bytes(bad) + good)
    assert isinstance(out[0], CorruptPacket) and "crc" in str(out[0])
    assert out[1:] == [Packet(2, dxl.INST_STATUS, b"\x00\x01")]


def test_reader_handles_byte_at_a_time():
    pkt = dxl.sync_write_packet(64, 1, {1: b"\x00", 2: b"\x00"})
    r = dxl.packet_reader()
    got = [p for b in pkt for p in r.feed(bytes([b]))]
    assert got == [Packet(0xFE, dxl.INST_SYNC_WRITE, bytes.fromhex("4000 0100 01 00 02 00"))]


def test_sync_write_rejects_wrong_data_length():
    with pytest.raises(ValueError, match="id 2"):
        dxl.sync_write_packet(64, 1, {1: b"\x00", 2: b"\x00\x00"})
