"""Pololu Tic stepper motor controllers over TTL serial (or the USB command port).

Commands (Pololu "Tic Stepper Motor Controller User's Guide", section 8 and 9): the
compact protocol is the command byte (MSB set) then data bytes (MSB clear); the
Pololu protocol is ``0xAA``, the device number, the command with its MSB cleared,
then the same data. A new command byte abandons an unfinished command. Used here:

* ``0x8F`` Enter safe start: stops the motor and sets "safe start violation" (with
  safe start enabled, it will not move again until "exit safe start").
* ``0x86`` De-energize: the motor outputs off (sets "intentionally de-energized").
* ``0xA1`` Get variable ``offset, length``: answered with ``length`` bytes. Offset 0:
  operation state (2 de-energized, 4 soft error, 10 normal...), misc flags 1 (bit 0
  **energized**), error status (16 bits).
* ``0x8C`` Reset command timeout (what :meth:`Tic.keepalive` sends).

The disarm (:meth:`Tic.disarm`) opens the port afresh and sends every listed device
enter safe start and de-energize (no zero bytes first: zeros after a cut "set target
position" would complete it as a target of 0; our command byte abandons it instead),
then reads each device's first four variables back: misc flags bit 0 clear confirms.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from .._generated import RejectCode
from ..errors import Failed
from ..robot._components import ComponentContext
from ._cmdserial import PORT_ERRORS, PortController, open_for_disarm, read_reply
from ._motion import MotionRefused, is_armed, still_armed
from ._options import (
    RS485,
    check_baudrate,
    check_id_list,
    check_port,
    check_rs485,
    check_seconds,
    reject_unknown,
    rs485_opts,
)
from ._serialbus import NoReply

__all__ = ["ENTER_SAFE_START", "DEENERGIZE", "ENERGIZE", "EXIT_SAFE_START", "GET_VARIABLE", "RESET_COMMAND_TIMEOUT",
           "SET_TARGET_VELOCITY", "OPERATION_STATES", "ERROR_NAMES", "command", "Status", "Tic"]

log = logging.getLogger("beambots.hardware")

ENERGIZE = 0x85
DEENERGIZE = 0x86
EXIT_SAFE_START = 0x83
ENTER_SAFE_START = 0x8F
RESET_COMMAND_TIMEOUT = 0x8C
GET_VARIABLE = 0xA1
SET_TARGET_VELOCITY = 0xE3
POLOLU = 0xAA
OPERATION_STATES = {0: "reset", 2: "de-energized", 4: "soft error", 6: "waiting for ERR line", 8: "starting up",
                    10: "normal"}
ERROR_NAMES = {1 << 0: "intentionally de-energized", 1 << 1: "motor driver error", 1 << 2: "low VIN",
               1 << 3: "kill switch active", 1 << 4: "required input invalid", 1 << 5: "serial error",
               1 << 6: "command timeout", 1 << 7: "safe start violation", 1 << 8: "ERR line high"}
DEFAULT_BAUDRATE = 9600
DEFAULT_REPLY_TIMEOUT = 0.1
DEFAULT_BUDGET = 4.0
_DISARM_KEYS = ("port", "baudrate", "devices", "reply_timeout", "budget", "rs485")


def command(cmd: int, data: bytes = b"", device: int | None = None) -> bytes:
    """A command in the compact protocol (``device`` None) or the Pololu protocol."""
    if device is None:
        return bytes([cmd]) + data
    return bytes([POLOLU, device, cmd & 0x7F]) + data


def thirty_two_bits(value: int) -> bytes:
    """The Tic's 32-bit data: a byte of the four bytes' MSBs, then each byte's low 7 bits."""
    v = value & 0xFFFFFFFF
    return bytes([(v >> 7 & 1) | (v >> 14 & 2) | (v >> 21 & 4) | (v >> 28 & 8),
                  v & 0x7F, v >> 8 & 0x7F, v >> 16 & 0x7F, v >> 24 & 0x7F])


@dataclass(frozen=True)
class Status:
    """The Tic's first four variables."""

    operation_state: int
    misc_flags: int
    error_status: int

    @property
    def energized(self) -> bool:
        return bool(self.misc_flags & 1)

    def describe(self) -> str:
        errors = [n for bit, n in sorted(ERROR_NAMES.items()) if self.error_status & bit]
        return (f"state {OPERATION_STATES.get(self.operation_state, self.operation_state)}, "
                f"errors {', '.join(errors) or 'none'}")


def read_status(ser: Any, device: int | None, timeout: float) -> Status:
    def match(buf: bytearray) -> Status | None:
        if len(buf) < 4:
            return None
        return Status(buf[0], buf[1], int.from_bytes(buf[2:4], "little"))

    ser.reset_input_buffer()
    ser.write(command(GET_VARIABLE, bytes([0x00, 4]), device))
    ser.flush()
    return read_reply(ser, match, timeout, what=f"tic {'compact' if device is None else device}")


@dataclass(frozen=True)
class Plan:
    port: str
    baudrate: int
    devices: list[int] | None     # None: one Tic, compact protocol
    reply_timeout: float
    budget: float
    rs485: RS485 | None = None

    def targets(self) -> list[int | None]:
        return list(self.devices) if self.devices is not None else [None]

    def opts(self) -> dict[str, Any]:
        return {"port": self.port, "baudrate": self.baudrate, "devices": self.devices,
                "reply_timeout": self.reply_timeout, "budget": self.budget, **rs485_opts(self.rs485)}


def check_opts(opts: Any, where: str = "tic disarm opts") -> Plan:
    if not isinstance(opts, Mapping):
        raise ValueError(f"{where}: must be a mapping with port; got {type(opts).__name__}")
    reject_unknown(opts, _DISARM_KEYS, where, what="key(s)")
    devices = opts.get("devices")
    if devices is not None:
        devices = check_id_list(devices, where, key="devices", item="device number", lo=0, hi=127)
    port = check_port(opts.get("port"), where)
    return Plan(port, check_baudrate(opts.get("baudrate", DEFAULT_BAUDRATE), where),
                devices, check_seconds("reply_timeout", opts.get("reply_timeout", DEFAULT_REPLY_TIMEOUT), where),
                check_seconds("budget", opts.get("budget", DEFAULT_BUDGET), where),
                rs485=check_rs485(opts.get("rs485"), where, port=port))


def _name(device: int | None) -> str:
    return "tic" if device is None else f"device {device}"


def _describe(plan: Plan) -> str:
    return f"tic {plan.port}" + ("" if plan.devices is None else f" (devices {plan.devices})")


def disarm_tic(opts: Any) -> Failed | None:
    """Enter safe start and de-energize every device; read each one's energized flag back."""
    opened = open_for_disarm(opts, check_opts, _describe, "NOT de-energized")
    if isinstance(opened, Failed):
        return opened
    plan, what, ser = opened
    energized, unread, late, errors = [], [], [], []
    lost: str | None = None       # the device whose reply went missing
    deadline = time.monotonic() + plan.budget
    try:
        with ser:
            ser.write(b"".join(command(ENTER_SAFE_START, device=d) + command(DEENERGIZE, device=d)
                               for d in plan.targets()))
            ser.flush()
            for d in plan.targets():
                if lost is not None:
                    unread.append(_name(d))
                    continue
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    late.append(_name(d))
                    continue
                try:
                    st = read_status(ser, d, min(plan.reply_timeout, remaining))
                except NoReply:
                    # Unframed replies: a late answer would be read as the next device's.
                    lost = _name(d)
                    unread.append(lost)
                    continue
                if st.energized:
                    energized.append(f"{_name(d)} ({st.describe()})")
                elif st.error_status & ~0x81:   # other than de-energized / safe start: worth a look
                    errors.append(f"{_name(d)}: {st.describe()}")
    except PORT_ERRORS as exc:
        return Failed(f"{what}: port failed during disarm: {exc}")
    if errors:
        log.warning("%s: de-energized; %s", what, "; ".join(errors))
    problems = ([f"no answer from {lost}: {unread} not read back"] if lost is not None else []) + (
        [f"still energized: {energized}"] if energized else []) + (
        [f"{late} not read back within the {plan.budget:g} s budget"] if late else [])
    if problems:
        return Failed(f"{what}: de-energize sent but not confirmed: {'; '.join(problems)}")
    return None


class Tic(PortController):
    """Robot-level Controller owning the Tic(s) on one serial line.

    ``Controller("stepper", Tic, port="/dev/ttyACM0")`` (one Tic, compact protocol) or
    ``devices=[14, 15]`` (daisy-chained Tics, Pololu protocol). Options: ``port``,
    ``baudrate`` (9600), ``devices``, ``reply_timeout``, ``budget`` (default 80% of
    ``disarm_timeout``; one read-back per device must fit), ``check`` (read every
    device at start, default True), ``rs485`` (direction control on RTS for an RS-485
    line, as the serial servo buses; default None).
    """

    _OPTIONS: ClassVar[frozenset[str]] = frozenset(set(_DISARM_KEYS) | {"check"})

    def start(self, ctx: ComponentContext) -> None:
        plan, check = self._begin(ctx, check_opts, lambda p: len(p.targets()))
        self.plan, self.port = plan, plan.port
        if check:
            for d in plan.targets():
                self.status(d)

    def status(self, device: int | None = None) -> Status:
        with self._lock:
            return read_status(self._ser, device, self.plan.reply_timeout)

    def keepalive(self, device: int | None = None) -> None:
        """Reset command timeout (0x8C): keeps the Tic's command timeout from stopping it."""
        self._write(command(RESET_COMMAND_TIMEOUT, device=device))

    def velocity(self, steps_per_10000s: int, device: int | None = None) -> None:
        """Energize, exit safe start and set a target velocity; refused unless armed; write, then re-check."""
        if device not in self.plan.targets():
            raise ValueError(f"tic {self.port}: device {device} is not one of {self.plan.targets()}")
        if not is_armed(self._ctx.robot):
            raise MotionRefused(RejectCode.NOT_ARMED, f"tic {self.port}: motion refused: robot is not armed")
        self._write(command(ENERGIZE, device=device) + command(EXIT_SAFE_START, device=device)
                    + command(SET_TARGET_VELOCITY, thirty_two_bits(steps_per_10000s), device))
        if not still_armed(self._ctx):
            self._write(command(ENTER_SAFE_START, device=device) + command(DEENERGIZE, device=device))

    @staticmethod
    def disarm(opts: Mapping[str, Any]) -> Failed | None:
        """Enter safe start (0x8F) and de-energize (0x86) every device, then Get variable (0xA1) back.

        Returns:
            None when every device reads not energized; ``Failed`` naming the port and the
            devices still energized or not read back otherwise.
        """
        return disarm_tic(opts)
