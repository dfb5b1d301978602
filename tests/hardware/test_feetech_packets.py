"""Feetech SCS/STS packets byte for byte: worked by hand from the protocol, and vs scservo_sdk."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st
from sdk_port import sdk_bytes

from beambots.hardware import feetech as ft
from beambots.hardware._serialbus import CorruptPacket, Packet, Status

# Worked by hand from Feetech's "SCS/STS communication protocol": packet is
# FF FF ID LEN INST PARAMS CHK with LEN = params + 2 and CHK = ~(ID+LEN+INST+params) & 0xFF.


def test_ping_by_hand():
    # id 1, LEN 2, INST 01: ~(01+02+01) = ~0x04 = 0xFB
    assert ft.ping_packet(1) == bytes.fromhex("FFFF 01 02 01 FB")


def test_read_present_position_by_hand():
    # id 1, LEN 4, INST 02, addr 0x38, 2 bytes: ~(01+04+02+38+02) = ~0x41 = 0xBE
    assert ft.read_packet(1, ft.ADDR_PRESENT_POSITION, 2) == bytes.fromhex("FFFF 01 04 02 38 02 BE")


def test_write_torque_enable_by_hand():
    # id 1, LEN 4, INST 03, addr 0x28, value 1: ~(01+04+03+28+01) = ~0x31 = 0xCE
    assert ft.write_packet(1, ft.ADDR_TORQUE_ENABLE, b"\x01") == bytes.fromhex("FFFF 01 04 03 28 01 CE")


def test_sync_write_torque_off_by_hand():
    # broadcast FE, LEN 8 (addr, len, 2 x (id, value) = 6 params + 2), INST 83:
    # FE+08+83+28+01+01+00+02+00 = 0x1B5 -> low byte 0xB5 -> ~ = 0x4A
    assert (ft.sync_write_packet(ft.ADDR_TORQUE_ENABLE, 1, {1: b"\x00", 2: b"\x00"})
            == bytes.fromhex("FFFF FE 08 83 28 01 01 00 02 00 4A"))


def test_status_by_hand():
    # ping reply from id 1, no error: FF FF 01 02 00 ~(01+02+00)=FC
    assert ft.status_packet(1, 0) == bytes.fromhex("FFFF 01 02 00 FC")
    assert ft.to_status(ft.parse_packet(bytearray.fromhex("FFFF 01 02 00 FC"))) == Status(1, 0, b"")


scs = pytest.importorskip("scservo_sdk")


def test_packets_equal_scservo_sdk():
    h = scs.PacketHandler(0)   # 0: STS (little-endian words)
    assert ft.ping_packet(5) == sdk_bytes(h.ping, 5)
    assert ft.read_packet(5, 56, 2) == sdk_bytes(h.readTx, 5, 56, 2)
    assert ft.write_packet(5, 40, b"\x01") == sdk_bytes(h.write1ByteTxOnly, 5, 40, 1)
    assert ft.write_packet(5, 42, (2048).to_bytes(2, "little")) == sdk_bytes(h.write2ByteTxOnly, 5, 42, 2048)
    params = [1, 0, 2, 0, 9, 0]
    assert (ft.sync_write_packet(40, 1, {1: b"\x00", 2: b"\x00", 9: b"\x00"})
            == sdk_bytes(h.syncWriteTxOnly, 40, 1, params, len(params)))


@given(st.integers(0, 253), st.integers(0, 0x7F), st.binary(max_size=30))
def test_status_round_trip_with_error_byte(servo_id, error, params):
    pkt = ft.status_packet(servo_id, error, params)
    assert ft.packet_reader().feed(pkt) == [Packet(servo_id, error, params)]


def test_corrupt_checksum_is_reported_and_stream_resyncs():
    bad = bytearray(ft.status_packet(1, 0, b"\x05"))
    bad[-1] ^= 0x10
    good = ft.status_packet(2, 0x20, b"")   # overload error bit
    out = ft.packet_reader().feed(b"\x07" + bytes(bad) + good)
    assert isinstance(out[0], CorruptPacket) and "checksum" in str(out[0])
    assert [ft.to_status(p) for p in out[1:]] == [Status(2, 0x20, b"")]
    assert ft.ERROR_NAMES[0x20] == "overload"


def test_extra_ff_before_header_is_skipped():
    assert ft.packet_reader().feed(b"\xff" + ft.ping_packet(3)) == [Packet(3, ft.INST_PING, b"")]
