"""The ``FF FF`` framing with a one-byte checksum: Dynamixel Protocol 1.0 and Feetech SCS/STS.

Feetech's protocol is a copy of Dynamixel Protocol 1.0's framing (ROBOTIS e-manual,
"DYNAMIXEL Protocol 1.0"; Feetech "SCS/STS communication protocol")::

    FF FF | ID | LEN | INST | PARAM ... | CHECKSUM

``LEN`` = number of params + 2 (INST and CHECKSUM); ``CHECKSUM = ~(ID + LEN + INST +
params) & 0xFF``; a status packet puts the servo's error byte where INST goes. No
byte stuffing. The two families differ only in their error bits and tables.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

from ._serialbus import CorruptPacket, Packet, PacketReader, Protocol, Status, sync_write_params

__all__ = ["HEADER", "checksum", "frame", "parse", "Builders", "Framing1"]

INST_PING = 0x01      # the instruction codes both families share
INST_READ = 0x02      # addr(1) len(1)
INST_WRITE = 0x03     # addr(1) data...
INST_SYNC_WRITE = 0x83
BROADCAST_ID = 0xFE

HEADER = b"\xff\xff"


def checksum(body: bytes) -> int:
    """Checksum of ID..last param: ``~sum & 0xFF``."""
    return ~sum(body) & 0xFF


def frame(family: str, servo_id: int, instruction: int, params: bytes = b"") -> bytes:
    """One packet: FF FF, id, length, instruction (or error byte), params, checksum."""
    if not 0 <= servo_id <= 0xFE:
        raise ValueError(f"{family} id {servo_id!r} must be 0..254")
    if len(params) > 250:
        raise ValueError(f"{family} packet: {len(params)} params do not fit one packet (max 250)")
    body = bytes([servo_id, len(params) + 2, instruction]) + bytes(params)
    return HEADER + body + bytes([checksum(body)])


def parse(family: str, buf: bytearray) -> Packet | CorruptPacket | None:
    """Take one packet off the front of ``buf``; None if incomplete.

    Garbage before a header is dropped; a bad checksum or length consumes the header
    and returns a CorruptPacket, so the next call resynchronises.
    """
    while True:
        start = buf.find(HEADER)
        if start < 0:
            keep = 1 if buf.endswith(b"\xff") else 0
            del buf[:len(buf) - keep]
            return None
        del buf[:start]
        if len(buf) < 4:
            return None
        if buf[2] == 0xFF:
            # FF FF FF: the header starts one byte later.
            del buf[:1]
            continue
        length = buf[3]
        if length < 2:
            del buf[:2]
            return CorruptPacket(f"{family} packet length {length} is too short")
        total = 4 + length
        if len(buf) < total:
            return None
        pkt = bytes(buf[:total])
        want, got = pkt[-1], checksum(pkt[2:-1])
        if want != got:
            del buf[:2]
            return CorruptPacket(f"{family} packet from id {pkt[2]}: checksum 0x{want:02x} != computed 0x{got:02x}")
        del buf[:total]
        return Packet(pkt[2], pkt[4], pkt[5:-1])


class Builders(NamedTuple):
    """One family's packet builders and parser, in the order a module binds them."""

    instruction_packet: Callable[..., bytes]
    status_packet: Callable[..., bytes]
    ping_packet: Callable[[int], bytes]
    read_packet: Callable[[int, int, int], bytes]
    write_packet: Callable[[int, int, bytes], bytes]
    sync_write_packet: Callable[[int, int, Mapping[int, bytes]], bytes]
    parse_packet: Callable[[bytearray], Packet | CorruptPacket | None]
    packet_reader: Callable[[], PacketReader]
    to_status: Callable[[Packet], Status]


@dataclass(frozen=True)
class Framing1:
    """The packet builders and parser of one family on this framing (one-byte addresses)."""

    family: str

    def instruction_packet(self, servo_id: int, instruction: int, params: bytes = b"") -> bytes:
        return frame(self.family, servo_id, instruction, params)

    def status_packet(self, servo_id: int, error: int, params: bytes = b"") -> bytes:
        """A status packet: the error byte sits in INST's place."""
        return frame(self.family, servo_id, error, params)

    def ping_packet(self, servo_id: int) -> bytes:
        return frame(self.family, servo_id, INST_PING)

    def read_packet(self, servo_id: int, address: int, length: int) -> bytes:
        return frame(self.family, servo_id, INST_READ, bytes([address, length]))

    def write_packet(self, servo_id: int, address: int, data: bytes) -> bytes:
        return frame(self.family, servo_id, INST_WRITE, bytes([address]) + bytes(data))

    def sync_write_packet(self, address: int, length: int, items: Mapping[int, bytes]) -> bytes:
        """Sync Write (broadcast): the same register of many servos in one packet, no replies."""
        return frame(self.family, BROADCAST_ID, INST_SYNC_WRITE,
                     sync_write_params(bytes([address, length]), length, items))

    def parse_packet(self, buf: bytearray) -> Packet | CorruptPacket | None:
        return parse(self.family, buf)

    def packet_reader(self) -> PacketReader:
        return PacketReader(self.parse_packet)

    @staticmethod
    def to_status(packet: Packet) -> Status:
        """A decoded packet read as a status packet (its INST byte is the error byte)."""
        return Status(packet.id, packet.instruction, packet.params)

    def builders(self) -> Builders:
        """The builders and parser, for a family module to bind under their own names."""
        return Builders(self.instruction_packet, self.status_packet, self.ping_packet, self.read_packet,
                        self.write_packet, self.sync_write_packet, self.parse_packet, self.packet_reader,
                        self.to_status)

    def protocol(self, **family: Any) -> Protocol:
        """The family's :class:`Protocol` on this framing: ``family`` gives the rest (ids, tables...)."""
        return Protocol(family=self.family, ping=self.ping_packet, read=self.read_packet, write=self.write_packet,
                        sync_write=self.sync_write_packet, reader=self.packet_reader, to_status=self.to_status,
                        **family)
