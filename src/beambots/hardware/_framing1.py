"""The ``FF FF`` framing with a one-byte checksum: Dynamixel Protocol 1.0 and Feetech SCS/STS.

Feetech's protocol is a copy of Dynamixel Protocol 1.0's framing (ROBOTIS e-manual,
"DYNAMIXEL Protocol 1.0"; Feetech "SCS/STS communication protocol")::

    FF FF | ID | LEN | INST | PARAM ... | CHECKSUM

``LEN`` = number of params + 2 (INST and CHECKSUM); ``CHECKSUM = ~(ID + LEN + INST +
params) & 0xFF``; a status packet puts the servo's error byte where INST goes. No
byte stuffing. The two families differ only in their error bits and tables.
"""

from __future__ import annotations

from ._serialbus import CorruptPacket, Packet

__all__ = ["HEADER", "checksum", "frame", "parse"]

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
