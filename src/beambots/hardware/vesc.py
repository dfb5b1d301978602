"""VESC motor controllers over their UART (or USB) command port.

Framing (VESC firmware ``packet.c``): a payload of up to 255 bytes is sent as
``0x02, len, payload, crc16 (high, low), 0x03``; a longer one as ``0x03, len (2
bytes), payload, crc, 0x03``. The CRC is CRC16-XMODEM (CRC-CCITT 0x1021, initial 0)
over the payload. The payload's first byte is the command (``COMM_PACKET_ID``):

* ``COMM_SET_CURRENT`` (6): int32 motor current in mA, big-endian. **0 releases
  the motor** (no current, no brake: it coasts).
* ``COMM_GET_VALUES`` (4): answered with the realtime values (firmware 3 and later):
  FET and motor temperature (int16 / 10), average motor current (int32 / 100),
  input current, id, iq (int32 / 100 each), duty now (int16 / 1000), rpm (int32),
  input voltage (int16 / 10), amp and watt hours, tachometers, then the fault code.
* ``COMM_ALIVE`` (30): resets the app timeout without commanding anything.

The disarm (:meth:`Vesc.disarm`) opens the port afresh, sends zeros (a packet cut by
a killed writer is filled, fails its CRC and is dropped; zeros never start a
packet), ``COMM_SET_CURRENT 0``, then ``COMM_GET_VALUES``: confirmed when the duty
is 0 and the motor current within ``CURRENT_TOLERANCE`` of 0. A silent or corrupt
reply is retried once (the set-current is resent with it), then named.
"""

from __future__ import annotations

import binascii
import logging
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from .._generated import RejectCode
from ..errors import Failed
from ..robot._components import ComponentContext
from ._cmdserial import PORT_ERRORS, PortController, open_for_disarm, read_packet
from ._motion import MotionRefused, is_armed, still_armed
from ._options import RS485, check_baudrate, check_port, check_rs485, check_seconds, reject_unknown, rs485_opts
from ._serialbus import CorruptPacket, NoReply

__all__ = ["COMM_GET_VALUES", "COMM_SET_CURRENT", "COMM_ALIVE", "crc16", "frame", "unframe", "set_current",
           "Values", "parse_values", "Vesc"]

log = logging.getLogger("beambots.hardware")

COMM_GET_VALUES = 4
COMM_SET_DUTY = 5
COMM_SET_CURRENT = 6
COMM_ALIVE = 30
CURRENT_TOLERANCE = 0.2     # A: the current sensor's offset at rest
MAX_PAYLOAD = 512           # the firmware's largest payload
DEFAULT_BAUDRATE = 115200
DEFAULT_REPLY_TIMEOUT = 0.1
DEFAULT_BUDGET = 4.0
_RESYNC = MAX_PAYLOAD + 8   # zeros: fill the longest packet a cut header can announce
_DISARM_KEYS = ("port", "baudrate", "reply_timeout", "budget", "rs485")


def crc16(data: bytes) -> int:
    """CRC16-XMODEM: CRC-CCITT, polynomial 0x1021, initial value 0."""
    return binascii.crc_hqx(data, 0)


def frame(payload: bytes) -> bytes:
    """Frame one payload (short form up to 255 bytes, long form above)."""
    if not payload or len(payload) > MAX_PAYLOAD:
        raise ValueError(f"vesc: payload of {len(payload)} bytes (1..{MAX_PAYLOAD})")
    head = bytes([2, len(payload)]) if len(payload) < 256 else bytes([3]) + struct.pack(">H", len(payload))
    return head + payload + struct.pack(">H", crc16(payload)) + b"\x03"


def unframe(buf: bytearray, *, whole: bool = False) -> bytes | CorruptPacket | None:
    """Take one packet's payload off the front of ``buf``; None while incomplete.

    Bytes before a start byte are dropped; a bad length, terminator or CRC gives a
    CorruptPacket and drops one byte, so the stream resynchronises, or, with
    ``whole``, the whole announced packet, as the firmware does (the simulator's
    setting: a cut packet then swallows what follows it).
    """
    while buf and buf[0] not in (2, 3):
        del buf[:1]
    if len(buf) < 3:
        return None
    head = 2 if buf[0] == 2 else 3
    length = buf[1] if head == 2 else struct.unpack_from(">H", buf, 1)[0]
    if not 1 <= length <= MAX_PAYLOAD:
        del buf[:1]
        return CorruptPacket(f"vesc: payload length {length}")
    end = head + length + 3
    if len(buf) < end:
        return None
    payload, crc = bytes(buf[head:head + length]), struct.unpack_from(">H", buf, head + length)[0]
    if buf[end - 1] != 3 or crc16(payload) != crc:
        del buf[:end if whole else 1]
        return CorruptPacket(f"vesc: CRC 0x{crc:04x}, expected 0x{crc16(payload):04x}")
    del buf[:end]
    return payload


def set_current(amps: float) -> bytes:
    """``COMM_SET_CURRENT`` payload: the current in mA (0 releases the motor)."""
    return struct.pack(">Bi", COMM_SET_CURRENT, round(amps * 1000))


@dataclass(frozen=True)
class Values:
    """What the disarm reads from ``COMM_GET_VALUES``."""

    motor_current: float
    duty: float
    rpm: int
    fault: int


def parse_values(payload: bytes) -> Values:
    """Decode a ``COMM_GET_VALUES`` reply (firmware 3+ layout); CorruptPacket if too short."""
    if len(payload) < 54 or payload[0] != COMM_GET_VALUES:
        raise CorruptPacket(f"vesc: COMM_GET_VALUES reply of {len(payload)} bytes")
    current = struct.unpack_from(">i", payload, 5)[0] / 100
    duty = struct.unpack_from(">h", payload, 21)[0] / 1000
    rpm = struct.unpack_from(">i", payload, 23)[0]
    return Values(current, duty, rpm, payload[53])


def read_values(ser: Any, timeout: float) -> Values:
    ser.reset_input_buffer()
    ser.write(frame(bytes([COMM_GET_VALUES])))
    ser.flush()
    return read_packet(ser, unframe, lambda payload: parse_values(payload) if payload[0] == COMM_GET_VALUES else None,
                       timeout, what="vesc COMM_GET_VALUES")


@dataclass(frozen=True)
class Plan:
    port: str
    baudrate: int
    reply_timeout: float
    budget: float
    rs485: RS485 | None = None

    def opts(self) -> dict[str, Any]:
        return {"port": self.port, "baudrate": self.baudrate, "reply_timeout": self.reply_timeout,
                "budget": self.budget, **rs485_opts(self.rs485)}


def check_opts(opts: Any, where: str = "vesc disarm opts") -> Plan:
    if not isinstance(opts, Mapping):
        raise ValueError(f"{where}: must be a mapping with port; got {type(opts).__name__}")
    reject_unknown(opts, _DISARM_KEYS, where, what="key(s)")
    port = check_port(opts.get("port"), where)
    return Plan(port, check_baudrate(opts.get("baudrate", DEFAULT_BAUDRATE), where),
                check_seconds("reply_timeout", opts.get("reply_timeout", DEFAULT_REPLY_TIMEOUT), where),
                check_seconds("budget", opts.get("budget", DEFAULT_BUDGET), where),
                rs485=check_rs485(opts.get("rs485"), where, port=port))


def disarm_vesc(opts: Any) -> Failed | None:
    """Current 0 (release) on a fresh port, then COMM_GET_VALUES: duty 0 and no motor current."""
    opened = open_for_disarm(opts, check_opts, lambda p: f"vesc {p.port}", "motor NOT released")
    if isinstance(opened, Failed):
        return opened
    plan, what, ser = opened
    problem = ""
    values = None
    try:
        with ser:
            for _attempt in (1, 2):
                ser.write(bytes(_RESYNC) + frame(set_current(0)))
                ser.flush()
                try:
                    values = read_values(ser, min(plan.reply_timeout, plan.budget / 2))
                    break
                except NoReply:
                    problem = "no answer to COMM_GET_VALUES"
                except CorruptPacket as exc:
                    problem = f"corrupt reply ({exc})"
    except PORT_ERRORS as exc:
        return Failed(f"{what}: port failed during disarm: {exc}")
    if values is None:
        return Failed(f"{what}: current 0 sent but not confirmed: {problem}")
    if values.fault:
        log.warning("%s: released; fault code %d", what, values.fault)
    if abs(values.duty) > 0.0005 or abs(values.motor_current) > CURRENT_TOLERANCE:
        return Failed(f"{what}: current 0 sent but not confirmed: still driving (duty {values.duty:g}, "
                      f"motor current {values.motor_current:g} A)")
    return None


class Vesc(PortController):
    """Robot-level Controller owning one VESC on a serial port.

    ``Controller("wheel", Vesc, port="/dev/ttyACM0")``. Options: ``port``, ``baudrate``
    (115200), ``reply_timeout`` (default 0.1 s; two tries must fit the budget),
    ``budget`` (default 80% of ``disarm_timeout``), ``check`` (read the values at start,
    default True), ``rs485`` (direction control on RTS, as the serial servo buses;
    default None). ``set_current(amps)`` is refused unless armed; ``alive()`` sends
    ``COMM_ALIVE`` to keep the VESC's app timeout from releasing the motor.
    """

    _OPTIONS: ClassVar[frozenset[str]] = frozenset(set(_DISARM_KEYS) | {"check"})

    def start(self, ctx: ComponentContext) -> None:
        plan, check = self._begin(ctx, check_opts, lambda p: 2)
        self.plan, self.port = plan, plan.port
        if check:
            self.values()

    def values(self) -> Values:
        """Read the realtime values. Any thread."""
        with self._lock:
            return read_values(self._ser, self.plan.reply_timeout)

    def alive(self) -> None:
        """``COMM_ALIVE``: reset the app timeout (commands nothing)."""
        self._write(frame(bytes([COMM_ALIVE])))

    def set_current(self, amps: float) -> None:
        """Motor current in A; refused unless armed; write, then re-check (then release)."""
        if not is_armed(self._ctx.robot):
            raise MotionRefused(RejectCode.NOT_ARMED, f"vesc {self.port}: current refused: robot is not armed")
        self._write(frame(set_current(amps)))
        if not still_armed(self._ctx):
            self._write(frame(set_current(0)))

    @staticmethod
    def disarm(opts: Mapping[str, Any]) -> Failed | None:
        """``COMM_SET_CURRENT 0`` (release), then ``COMM_GET_VALUES`` read back.

        Returns:
            None when the VESC reads duty 0 and no motor current; ``Failed`` naming the
            port otherwise.
        """
        return disarm_vesc(opts)
