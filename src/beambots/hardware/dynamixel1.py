"""Dynamixel Protocol 1.0 on pyserial (AX-12A, AX-18A, MX series on 1.0 firmware, RX, EX).

Packet layout (ROBOTIS e-manual, "DYNAMIXEL Protocol 1.0")::

    FF FF | ID | LEN | INST | PARAM ... | CHECKSUM

the same framing Feetech copied (see beambots.hardware._framing1): ``LEN`` =
params + 2, ``CHECKSUM = ~(ID + LEN + INST + params) & 0xFF``, no stuffing, one-byte
addresses. A status packet carries an error BITMASK where the instruction goes (bit
0 input voltage, 1 angle limit, 2 overheating, 3 range, 4 checksum, 5 overload, 6
instruction). Bits 0, 1, 2 and 5 describe the servo (its Alarm Shutdown register
decides which of them drop torque); bits 3, 4 and 6 mean the request was refused.

Control table (e-manual, AX-12A / MX-28 "Control Table"): model number at 0 (2
bytes), torque enable at 24, goal position at 30 and present position at 36 (2
bytes each, 0..1023 on AX, 0..4095 on MX). Unlike 2.0, a ping answers with no
data, so the model is read from address 0.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

from ..errors import Failed
from . import _framing1
from ._serialbus import BusServo, Protocol, SerialServoBus, Table, describe_bits, disarm_bus

__all__ = [
    "BROADCAST_ID", "MAX_ID", "INST_PING", "INST_READ", "INST_WRITE", "INST_SYNC_WRITE",
    "ADDR_MODEL_NUMBER", "ADDR_TORQUE_ENABLE", "ADDR_GOAL_POSITION", "ADDR_PRESENT_POSITION",
    "ERROR_VOLTAGE", "ERROR_ANGLE", "ERROR_OVERHEAT", "ERROR_RANGE", "ERROR_CHECKSUM", "ERROR_OVERLOAD",
    "ERROR_INSTRUCTION", "ERROR_NAMES", "AX", "MX", "TABLES", "describe_error", "instruction_packet",
    "status_packet", "ping_packet", "read_packet", "write_packet", "sync_write_packet", "parse_packet",
    "packet_reader", "to_status", "PROTOCOL", "Dynamixel1Bus", "Servo",
]

BROADCAST_ID = 0xFE          # 254: every servo acts, none replies
MAX_ID = 0xFD                # 253: highest unicast id in Protocol 1.0

INST_PING = 0x01
INST_READ = 0x02             # addr(1) len(1)
INST_WRITE = 0x03            # addr(1) data...
INST_SYNC_WRITE = 0x83       # addr(1) len(1) then (id, data) per servo

ADDR_MODEL_NUMBER = 0        # 2 bytes, little-endian
ADDR_TORQUE_ENABLE = 24      # 1 byte
ADDR_GOAL_POSITION = 30      # 2 bytes
ADDR_PRESENT_POSITION = 36   # 2 bytes, read-only

ERROR_VOLTAGE = 0x01
ERROR_ANGLE = 0x02
ERROR_OVERHEAT = 0x04
ERROR_RANGE = 0x08
ERROR_CHECKSUM = 0x10
ERROR_OVERLOAD = 0x20
ERROR_INSTRUCTION = 0x40
ERROR_NAMES = {ERROR_VOLTAGE: "input voltage", ERROR_ANGLE: "angle limit", ERROR_OVERHEAT: "overheating",
               ERROR_RANGE: "range", ERROR_CHECKSUM: "checksum", ERROR_OVERLOAD: "overload",
               ERROR_INSTRUCTION: "instruction"}
_ALERTS = ERROR_VOLTAGE | ERROR_ANGLE | ERROR_OVERHEAT | ERROR_OVERLOAD

AX = Table("AX", torque=ADDR_TORQUE_ENABLE, goal=ADDR_GOAL_POSITION, present=ADDR_PRESENT_POSITION,
           goal_width=2, size=50)
MX = Table("MX (1.0)", torque=ADDR_TORQUE_ENABLE, goal=ADDR_GOAL_POSITION, present=ADDR_PRESENT_POSITION,
           goal_width=2, size=74)
# Model numbers from the e-manual's model pages.
TABLES: dict[int, Table] = {
    12: AX, 18: AX, 300: AX,                       # AX-12A, AX-18A, AX-12W
    29: MX, 310: MX, 320: MX, 360: MX,             # MX-28, MX-64, MX-106, MX-12W
    24: AX, 28: AX, 64: AX, 107: MX,               # RX-24F, RX-28, RX-64, EX-106+
}


def describe_error(error: int) -> str:
    """A Protocol 1.0 status error byte (each bit one condition)."""
    return describe_bits(error, ERROR_NAMES)


_FRAMING = _framing1.Framing1("dynamixel1")
checksum = _framing1.checksum
# The packet builders and the parser, as the drivers, simulators and SDK cross-checks use them.
(instruction_packet, status_packet, ping_packet, read_packet, write_packet, sync_write_packet,
 parse_packet, packet_reader, to_status) = _FRAMING.builders()


PROTOCOL = _FRAMING.protocol(max_id=MAX_ID, broadcast_id=BROADCAST_ID, tables=TABLES, default_model=12,
                             model_address=ADDR_MODEL_NUMBER, default_baudrate=1_000_000, alert_mask=_ALERTS,
                             describe_error=describe_error)


class Dynamixel1Bus(SerialServoBus):
    """Robot-level Controller owning one Dynamixel Protocol 1.0 bus.

    ``Controller("bus", Dynamixel1Bus, port="/dev/ttyUSB0", ids=[1, 2], baudrate=1_000_000)``;
    options as :class:`beambots.hardware._serialbus.SerialServoBus` (AX-12A ships at
    1 Mbps, MX at 57600: give ``baudrate``).
    """

    protocol: ClassVar[Protocol] = PROTOCOL

    @staticmethod
    def disarm(opts: Mapping[str, Any]) -> Failed | None:
        """Torque off (address 24 = 0): broadcast, then one sync write, on a fresh port; then confirm.

        Args:
            opts: as :meth:`beambots.hardware.dynamixel.DynamixelBus.disarm`.

        Returns:
            None when every id read back torque off, else ``Failed`` naming port and ids.
        """
        return disarm_bus(PROTOCOL, opts)


class Servo(BusServo):
    """A Protocol 1.0 servo driven through its :class:`Dynamixel1Bus`.

    Options as :class:`beambots.hardware._serialbus.BusServo`; for an AX-12A give
    ``ticks_per_rev=1228`` (1024 ticks over 300 degrees) and ``center=512``.
    """

    bus_type: ClassVar[type] = Dynamixel1Bus
