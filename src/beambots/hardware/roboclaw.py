"""BasicMicro RoboClaw motor controllers in packet serial mode.

Packet serial (RoboClaw Series User Manual, "Packet Serial"): ``address`` (0x80..0x87),
``command``, data (big-endian), then a CRC16 over address, command and data:
CRC-CCITT, polynomial 0x1021, initial value 0, MSB first, sent high byte first. A
valid write-only command is acknowledged with one byte ``0xFF``; an invalid one gets
nothing. A read answers its data then a CRC16 over the sent address and command and
the data received. A gap over 10 ms between bytes discards a packet. Commands used:

* 34 Drive M1 / M2 With Signed Duty Cycle: two signed 16-bit duties (-32767..32767).
* 48 Read Motor PWMs: M1 and M2 PWM, signed 16-bit each (0: not driving).
* 14 / 15 Set / Read Serial Timeout: in 100 ms units (0..255); when no serial byte
  arrives for that long, both motors stop by themselves.

The disarm (:meth:`RoboClaw.disarm`) opens the port afresh, stays quiet for the
packet timeout (a packet a killed writer cut off is then discarded), sends duty 0
on both channels to every address and waits for each acknowledgement (one resend
after a silent reply timeout, which is itself longer than the packet timeout), then
reads each address's PWMs until both are 0 (a default duty acceleration ramps them
down), within its budget.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from .._generated import RejectCode
from ..errors import DriverError, Failed
from ..robot._components import Actuator, ComponentContext
from ._cmdserial import PORT_ERRORS, PortController, open_for_disarm, read_reply
from ._motion import MotionRefused, is_armed, still_armed
from ._options import (
    RS485,
    check_baudrate,
    check_id_list,
    check_int,
    check_port,
    check_rs485,
    check_seconds,
    reject_unknown,
    rs485_opts,
)
from ._serialbus import CorruptPacket, NoReply

__all__ = ["MIXED_DUTY", "READ_PWMS", "SET_SERIAL_TIMEOUT", "READ_SERIAL_TIMEOUT", "ACK", "crc16", "packet",
           "duty_packet", "RoboClaw", "Motor"]

log = logging.getLogger("beambots.hardware")

SET_SERIAL_TIMEOUT = 14
READ_SERIAL_TIMEOUT = 15
MIXED_DUTY = 34
READ_PWMS = 48
ACK = 0xFF
MAX_DUTY = 32767
PACKET_TIMEOUT = 0.010        # a gap this long between bytes discards a packet
DEFAULT_BAUDRATE = 38400      # the packet serial factory setting
DEFAULT_REPLY_TIMEOUT = 0.05  # s; longer than the packet timeout, so a resend starts a fresh packet
DEFAULT_BUDGET = 4.0
_DISARM_KEYS = ("port", "baudrate", "addresses", "reply_timeout", "budget", "rs485")


def crc16(data: bytes) -> int:
    """The RoboClaw CRC16: CRC-CCITT, polynomial 0x1021, initial 0, MSB first (the manual's C code)."""
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = (crc << 1) ^ 0x1021 if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def packet(address: int, command: int, data: bytes = b"") -> bytes:
    """A write packet: address, command, data, CRC16 (high byte first)."""
    body = bytes([address, command]) + bytes(data)
    return body + struct.pack(">H", crc16(body))


def duty_packet(address: int, m1: int, m2: int) -> bytes:
    """Command 34: signed duty for both channels in one packet (0, 0 stops both)."""
    for name, d in (("m1", m1), ("m2", m2)):
        if not -MAX_DUTY <= d <= MAX_DUTY:
            raise ValueError(f"roboclaw 0x{address:02x}: {name} duty {d} is outside -{MAX_DUTY}..{MAX_DUTY}")
    return packet(address, MIXED_DUTY, struct.pack(">hh", m1, m2))


def _ack(ser: Any, data: bytes, timeout: float, what: str) -> None:
    def match(buf: bytearray) -> bool | None:
        return True if ACK in buf else None

    ser.reset_input_buffer()
    ser.write(data)
    ser.flush()
    read_reply(ser, match, timeout, what=what)


def read(ser: Any, address: int, command: int, length: int, timeout: float) -> bytes:
    """Send a read command and return its ``length`` data bytes, CRC checked.

    Raises NoReply (short or no reply) or CorruptPacket (CRC mismatch).
    """
    sent = bytes([address, command])

    def match(buf: bytearray) -> bytes | None:
        if len(buf) < length + 2:
            return None
        data, crc = bytes(buf[:length]), struct.unpack(">H", buf[length:length + 2])[0]
        if crc16(sent + data) != crc:
            raise CorruptPacket(f"roboclaw 0x{address:02x} command {command}: CRC 0x{crc:04x}, "
                                f"expected 0x{crc16(sent + data):04x}")
        return data

    ser.reset_input_buffer()
    ser.write(sent)
    ser.flush()
    return read_reply(ser, match, timeout, what=f"roboclaw 0x{address:02x} command {command}")


def read_pwms(ser: Any, address: int, timeout: float) -> tuple[int, int]:
    m1, m2 = struct.unpack(">hh", read(ser, address, READ_PWMS, 4, timeout))
    return int(m1), int(m2)


@dataclass(frozen=True)
class Plan:
    """Checked disarm opts."""

    port: str
    baudrate: int
    addresses: list[int]
    reply_timeout: float
    budget: float
    rs485: RS485 | None = None

    def opts(self) -> dict[str, Any]:
        return {"port": self.port, "baudrate": self.baudrate, "addresses": list(self.addresses),
                "reply_timeout": self.reply_timeout, "budget": self.budget, **rs485_opts(self.rs485)}


def check_opts(opts: Any, where: str = "roboclaw disarm opts") -> Plan:
    """Validate disarm opts; ValueError naming the bad key and the expected form."""
    if not isinstance(opts, Mapping):
        raise ValueError(f"{where}: must be a mapping with port, addresses; got {type(opts).__name__}")
    reject_unknown(opts, _DISARM_KEYS, where, what="key(s)")
    addresses = check_id_list(opts.get("addresses", [0x80]), where, key="addresses", item="address", lo=0x80,
                              hi=0x87, listed="packet serial addresses", plural="addresses",
                              span="0x80..0x87 (128..135)")
    rt = check_seconds("reply_timeout", opts.get("reply_timeout", DEFAULT_REPLY_TIMEOUT), where)
    if rt <= PACKET_TIMEOUT:
        raise ValueError(f"{where}: reply_timeout {rt:g} s must be longer than the RoboClaw's 10 ms packet timeout "
                         f"(a resend must start a fresh packet)")
    port = check_port(opts.get("port"), where)
    return Plan(port, check_baudrate(opts.get("baudrate", DEFAULT_BAUDRATE), where),
                list(addresses), rt, check_seconds("budget", opts.get("budget", DEFAULT_BUDGET), where),
                rs485=check_rs485(opts.get("rs485"), where, port=port))


def _describe(plan: Plan) -> str:
    return f"roboclaw {plan.port} (addresses {[hex(a) for a in plan.addresses]})"


def disarm_roboclaw(opts: Any) -> Failed | None:
    """Duty 0 on both channels of every address, acknowledged, then PWMs read back until 0."""
    opened = open_for_disarm(opts, check_opts, _describe, "motors NOT stopped")
    if isinstance(opened, Failed):
        return opened
    plan, what, ser = opened
    unacked: list[str] = []
    silent: list[str] = []
    corrupt: list[str] = []
    driving: list[str] = []
    late: list[str] = []
    deadline = time.monotonic() + plan.budget
    try:
        with ser:
            time.sleep(PACKET_TIMEOUT * 1.2)   # the manual's resync: a cut packet is discarded
            for a in plan.addresses:
                for attempt in (1, 2):
                    try:
                        _ack(ser, duty_packet(a, 0, 0), plan.reply_timeout, f"roboclaw 0x{a:02x}")
                        break
                    except NoReply:
                        if attempt == 2:
                            unacked.append(hex(a))
            for a in plan.addresses:
                while True:
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        late.append(hex(a))
                        break
                    try:
                        m1, m2 = read_pwms(ser, a, min(plan.reply_timeout, remaining))
                    except NoReply:
                        silent.append(hex(a))
                        break
                    except CorruptPacket:
                        corrupt.append(hex(a))
                        break
                    if (m1, m2) == (0, 0):
                        break
                    if deadline - time.monotonic() <= plan.reply_timeout:
                        driving.append(f"{hex(a)} (M1 {m1 / 327.67:.1f}%, M2 {m2 / 327.67:.1f}%)")
                        break
    except PORT_ERRORS as exc:
        return Failed(f"{what}: port failed during disarm: {exc}")
    acked_but_silent = [a for a in silent if a not in unacked]
    problems = ([f"duty 0 not acknowledged by {unacked}"] if unacked else []) + (
        [f"no PWM read-back from {acked_but_silent}"] if acked_but_silent else []) + (
        [f"corrupt replies from {corrupt}"] if corrupt else []) + ([f"still driving: {driving}"] if driving else []) + (
        [f"{late} not read back within the {plan.budget:g} s budget"] if late else [])
    if problems:
        return Failed(f"{what}: duty 0 sent but not confirmed: {'; '.join(problems)}")
    return None


class RoboClaw(PortController):
    """Robot-level Controller owning the RoboClaws on one serial port (USB or a TTL/RS-232 bus).

    ``Controller("drive", RoboClaw, port="/dev/ttyACM0", addresses=[0x80], serial_timeout=0.3)``.

    Options: ``port``, ``addresses`` (default ``[0x80]``), ``baudrate`` (38400),
    ``reply_timeout`` (default 0.05 s, must exceed the 10 ms packet timeout), ``budget``
    (default 80% of ``disarm_timeout``; ``3 * len(addresses) * reply_timeout`` must fit),
    ``serial_timeout`` (seconds, 0.1..25.5: set on every address at start and read
    back; the process-death layer), ``check`` (read every address's PWMs at start,
    default True), ``rs485`` (direction control on RTS for an RS-485 bus, as the
    serial servo buses; default None). The disarm is registered before anything talks
    to a controller.
    """

    _OPTIONS: ClassVar[frozenset[str]] = frozenset(set(_DISARM_KEYS) | {"serial_timeout", "check"})

    def start(self, ctx: ComponentContext) -> None:
        timeout = ctx.options.get("serial_timeout")
        where = f"RoboClaw {'/'.join(ctx.path)}"
        ticks = None
        if timeout is not None:
            seconds = check_seconds("serial_timeout", timeout, where)
            ticks = round(seconds * 10)
            if not 1 <= ticks <= 255 or not math.isclose(ticks / 10, seconds):
                raise ValueError(f"{where}: serial_timeout {seconds:g} s must be 0.1..25.5 s in 0.1 s steps")
        plan, check = self._begin(ctx, check_opts, lambda p: 3 * len(p.addresses), own=("serial_timeout",))
        self.plan, self.port, self.addresses = plan, plan.port, plan.addresses
        if check:
            for a in plan.addresses:
                self.pwms(a)
        if ticks is not None:
            for a in plan.addresses:
                with self._lock:
                    _ack(self._ser, packet(a, SET_SERIAL_TIMEOUT, bytes([ticks])), plan.reply_timeout,
                         f"roboclaw 0x{a:02x}")
                    back = read(self._ser, a, READ_SERIAL_TIMEOUT, 1, plan.reply_timeout)[0]
                if back != ticks:
                    raise DriverError(f"{where}: address 0x{a:02x} serial timeout reads {back / 10:g} s, "
                                      f"wrote {ticks / 10:g} s")

    def pwms(self, address: int) -> tuple[int, int]:
        """Read one controller's M1 and M2 PWM (signed, +-32767). Any thread."""
        with self._lock:
            return read_pwms(self._ser, address, self.plan.reply_timeout)

    def set_duty(self, address: int, m1: int, m2: int) -> None:
        """Both channels' duty on one address; refused unless armed; write, then re-check."""
        if address not in self.addresses:
            raise ValueError(f"roboclaw {self.port}: address 0x{address:02x} is not one of "
                             f"{[hex(a) for a in self.addresses]}")
        if not is_armed(self._ctx.robot):
            raise MotionRefused(RejectCode.NOT_ARMED, f"roboclaw {self.port} 0x{address:02x}: duty refused: "
                                f"robot is not armed")
        with self._lock:
            _ack(self._ser, duty_packet(address, m1, m2), self.plan.reply_timeout, f"roboclaw 0x{address:02x}")
        if not still_armed(self._ctx):
            with self._lock:
                _ack(self._ser, duty_packet(address, 0, 0), self.plan.reply_timeout, f"roboclaw 0x{address:02x}")

    @staticmethod
    def disarm(opts: Mapping[str, Any]) -> Failed | None:
        """Duty 0 on M1 and M2 of every address (command 34), acknowledged; PWMs (48) read back to 0.

        Returns:
            None when every address reads both PWMs 0; ``Failed`` naming the port and the
            addresses that did not acknowledge, answer, or stop.
        """
        return disarm_roboclaw(opts)


class Motor(Actuator):
    """One RoboClaw channel: ``roboclaw`` (the controller's name), ``address``, ``channel`` (1 or 2).

    ``drive(duty)`` with duty in -1..1 (the other channel's duty is kept). Registers no
    disarm: the controller does.
    """

    _OPTIONS: ClassVar[frozenset[str]] = frozenset({"roboclaw", "address", "channel"})

    def start(self, ctx: ComponentContext) -> None:
        o = ctx.options
        where = f"roboclaw Motor {'/'.join(ctx.path)}"
        reject_unknown(o, self._OPTIONS, where)
        self.address = check_int("address", o.get("address", 0x80), where)
        self.channel = check_int("channel", o.get("channel"), where)
        if self.channel not in (1, 2):
            raise ValueError(f"{where}: channel must be 1 (M1) or 2 (M2), got {self.channel!r}")
        self.roboclaw = ctx.robot.controller(o.get("roboclaw"))
        if not isinstance(self.roboclaw, RoboClaw):
            raise ValueError(f"{where}: controller {o.get('roboclaw')!r} is not a RoboClaw")
        if self.address not in self.roboclaw.addresses:
            raise ValueError(f"{where}: address 0x{self.address:02x} is not in the RoboClaw's addresses "
                             f"{[hex(a) for a in self.roboclaw.addresses]}; add it there so the disarm covers it")
        self._ctx = ctx

    def drive(self, duty: float) -> None:
        """Drive at ``duty`` (-1..1); refused unless armed."""
        if isinstance(duty, bool) or not isinstance(duty, (int, float)) or not -1 <= duty <= 1:
            raise MotionRefused(RejectCode.INVALID_TARGET, f"roboclaw Motor {'/'.join(self._ctx.path)}: duty "
                                f"{duty!r} must be a number in -1..1")
        m1, m2 = self.roboclaw.pwms(self.address)
        value = round(duty * MAX_DUTY)
        self.roboclaw.set_duty(self.address, value if self.channel == 1 else m1, value if self.channel == 2 else m2)
