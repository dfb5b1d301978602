"""Dynamixel Protocol 1.0 packets byte for byte: e-manual examples and dynamixel_sdk's
Protocol 1.0 packet handler, and the simulator against the SDK as an independent client."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st
from sdk_port import patient_port, sdk_bytes

from beambots.hardware import dynamixel1 as dxl1
from beambots.hardware._serialbus import CorruptPacket, Packet, Status
from beambots.testing import SimulatedDynamixel1Bus

sdk = pytest.importorskip("dynamixel_sdk")
from dynamixel_sdk.protocol1_packet_handler import Protocol1PacketHandler  # noqa: E402


# Worked examples from the ROBOTIS e-manual, "DYNAMIXEL Protocol 1.0", instruction details.
def test_ping_example():
    assert dxl1.ping_packet(1) == bytes.fromhex("FFFF 01 02 01 FB")


def test_read_example():
    # read the internal temperature (43 = 0x2B, 1 byte) of ID 1
    assert dxl1.read_packet(1, 0x2B, 1) == bytes.fromhex("FFFF 01 04 02 2B 01 CC")


def test_write_example():
    # write 1 at address 3 of ID 1 (~(01+04+03+03+01) = 0xF3)
    assert dxl1.write_packet(1, 3, b"\x01") == bytes.fromhex("FFFF 01 04 03 03 01 F3")


def test_torque_enable_is_at_24_for_ax_and_mx():
    assert dxl1.ADDR_TORQUE_ENABLE == 24
    assert {dxl1.TABLES[m].torque for m in (12, 18, 29, 310, 320)} == {24}


def test_packets_equal_the_sdk_protocol1_handler():
    h = Protocol1PacketHandler()
    assert dxl1.ping_packet(7) == sdk_bytes(h.ping, 7)
    assert dxl1.read_packet(3, 36, 2) == sdk_bytes(h.readTx, 3, 36, 2)
    assert dxl1.write_packet(3, 24, b"\x00") == sdk_bytes(h.write1ByteTxOnly, 3, 24, 0)
    assert dxl1.write_packet(3, 30, (512).to_bytes(2, "little")) == sdk_bytes(h.write2ByteTxOnly, 3, 30, 512)
    assert dxl1.write_packet(dxl1.BROADCAST_ID, 24, b"\x00") == sdk_bytes(h.write1ByteTxOnly, 0xFE, 24, 0)
    params = [1, 0, 2, 0, 9, 0]
    assert (dxl1.sync_write_packet(24, 1, {1: b"\x00", 2: b"\x00", 9: b"\x00"})
            == sdk_bytes(h.syncWriteTxOnly, 24, 1, params, len(params)))


@given(st.integers(0, 253), st.integers(0, 0x7F), st.binary(max_size=30))
def test_status_round_trip(servo_id, error, params):
    pkt = dxl1.status_packet(servo_id, error, params)
    assert dxl1.to_status(dxl1.packet_reader().feed(pkt)[0]) == Status(servo_id, error, params)


def test_error_bits_split_into_alerts_and_refusals():
    assert dxl1.describe_error(dxl1.ERROR_OVERHEAT | dxl1.ERROR_OVERLOAD) == "0x24 (overheating, overload)"
    alerts = dxl1.PROTOCOL.alert_mask
    assert not alerts & (dxl1.ERROR_RANGE | dxl1.ERROR_CHECKSUM | dxl1.ERROR_INSTRUCTION)
    assert alerts & dxl1.ERROR_VOLTAGE and alerts & dxl1.ERROR_OVERHEAT


def test_corrupt_checksum_is_reported_and_stream_resyncs():
    bad = bytearray(dxl1.status_packet(1, 0, b"\x05"))
    bad[-1] ^= 0x10
    out = dxl1.packet_reader().feed(bytes(bad) + dxl1.ping_packet(2))
    assert isinstance(out[0], CorruptPacket) and "dynamixel1" in str(out[0])
    assert out[1] == Packet(2, dxl1.INST_PING, b"")


def test_simulator_answers_the_sdk_as_an_independent_client():
    with SimulatedDynamixel1Bus(ids=[3], models={3: 29}) as sim:
        port = patient_port(sdk, sim.port)
        try:
            h = sdk.PacketHandler(1.0)
            model, result, error = h.ping(port, 3)
            assert (model, result, error) == (29, sdk.COMM_SUCCESS, 0)
            assert h.write1ByteTxRx(port, 3, 24, 1) == (sdk.COMM_SUCCESS, 0)
            assert sim.servos[3].torque_enabled
            assert h.write1ByteTxRx(port, 3, 24, 0) == (sdk.COMM_SUCCESS, 0)
            assert not sim.servos[3].torque_enabled
        finally:
            port.closePort()
