"""Pololu Maestro servo controllers (Micro and Mini Maestro) over their serial port.

Commands (Pololu "Maestro Servo Controller User's Guide", section 5): the compact
protocol is the command byte (MSB set) then data bytes (MSB clear); the Pololu
protocol is ``0xAA``, the device number (default 12), the command byte with its MSB
cleared, then the same data bytes. Used here:

* Set Target ``0x84, channel, target & 0x7F, target >> 7 & 0x7F``: the target in
  quarter-microseconds; **0 stops the pulses** on a servo channel.
* Get Position ``0x90, channel``: answered with 2 bytes, low then high: the pulse
  width the Maestro transmits now (0: no pulses).
* Get Errors ``0xA1``: answered with the 2-byte error register (and clears it).
* Stop Script ``0xA4``: a running user script would keep setting targets.

The disarm (:meth:`Maestro.disarm`) opens the port afresh, sends two zero bytes (a
command cut by a killed writer takes them as data: any target made of zeros is 0,
off), stops the script, sets every listed channel's target to 0, reads the error
register (logged, and cleared), then reads every channel's position back: 0 is
confirmed. The replies carry no framing, so after one missing reply the stream
cannot be trusted: the channels after it are named unconfirmed.

When the process is gone, the Maestro's own **serial timeout** (a setting, Maestro
Control Center, Serial Settings) raises its timeout error, which sends every
channel to its home position: set each channel's home to "Off" so that is no pulses.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from ..errors import Failed
from ..robot._components import Actuator, ComponentContext
from ._cmdserial import PORT_ERRORS, PortController, open_for_disarm, read_reply
from ._motion import guard_target, still_armed
from ._options import (
    RS485,
    check_baudrate,
    check_bool,
    check_id_list,
    check_int,
    check_port,
    check_positive,
    check_rs485,
    check_seconds,
    reject_unknown,
    rs485_opts,
)
from ._serialbus import NoReply

__all__ = ["SET_TARGET", "GET_POSITION", "GET_ERRORS", "STOP_SCRIPT", "POLOLU", "ERROR_NAMES", "command",
           "set_target", "get_position", "get_errors", "stop_script", "Maestro", "Servo"]

log = logging.getLogger("beambots.hardware")

SET_TARGET = 0x84
GET_POSITION = 0x90
GET_ERRORS = 0xA1
STOP_SCRIPT = 0xA4
POLOLU = 0xAA                  # Pololu protocol start byte (also the baud-detect byte)
DEFAULT_DEVICE = 12
MAX_CHANNEL = 23               # Mini Maestro 24
MAX_TARGET = 0x3FFF            # 14 bits in two 7-bit data bytes
DEFAULT_BAUDRATE = 9600
DEFAULT_REPLY_TIMEOUT = 0.1
DEFAULT_BUDGET = 4.0
ERROR_NAMES = {1 << 0: "serial signal", 1 << 1: "serial overrun", 1 << 2: "serial RX buffer full",
               1 << 3: "serial CRC", 1 << 4: "serial protocol", 1 << 5: "serial timeout", 1 << 6: "script stack",
               1 << 7: "script call stack", 1 << 8: "script program counter"}
PROTOCOLS = ("compact", "pololu")
_DISARM_KEYS = ("port", "baudrate", "channels", "protocol", "device", "reply_timeout", "budget", "rs485")


def command(cmd: int, data: bytes = b"", *, protocol: str = "compact", device: int = DEFAULT_DEVICE) -> bytes:
    """One command in the compact or the Pololu protocol."""
    if protocol == "pololu":
        return bytes([POLOLU, device, cmd & 0x7F]) + data
    return bytes([cmd]) + data


def set_target(channel: int, target: int, **proto: Any) -> bytes:
    """Set Target: ``target`` in quarter-microseconds (0: no pulses)."""
    if not 0 <= target <= MAX_TARGET:
        raise ValueError(f"maestro channel {channel}: target {target} is outside 0..{MAX_TARGET}")
    return command(SET_TARGET, bytes([channel, target & 0x7F, target >> 7 & 0x7F]), **proto)


def get_position(channel: int, **proto: Any) -> bytes:
    return command(GET_POSITION, bytes([channel]), **proto)


def get_errors(**proto: Any) -> bytes:
    return command(GET_ERRORS, **proto)


def stop_script(**proto: Any) -> bytes:
    return command(STOP_SCRIPT, **proto)


def describe_errors(bits: int) -> str:
    """The error register by name: ``0x0010 (serial protocol)``."""
    names = [n for bit, n in sorted(ERROR_NAMES.items()) if bits & bit]
    return f"0x{bits:04x} ({', '.join(names) or 'unknown'})"


def _word(ser: Any, packet: bytes, timeout: float, what: str) -> int:
    def match(buf: bytearray) -> int | None:
        return int.from_bytes(buf[:2], "little") if len(buf) >= 2 else None

    ser.reset_input_buffer()
    ser.write(packet)
    ser.flush()
    return read_reply(ser, match, timeout, what=what)


@dataclass(frozen=True)
class Plan:
    """Checked disarm opts."""

    port: str
    baudrate: int
    channels: list[int]
    protocol: str
    device: int
    reply_timeout: float
    budget: float
    rs485: RS485 | None = None

    def proto(self) -> dict[str, Any]:
        return {"protocol": self.protocol, "device": self.device}

    def opts(self) -> dict[str, Any]:
        return {"port": self.port, "baudrate": self.baudrate, "channels": list(self.channels),
                "protocol": self.protocol, "device": self.device, "reply_timeout": self.reply_timeout,
                "budget": self.budget, **rs485_opts(self.rs485)}


def check_opts(opts: Any, where: str = "maestro disarm opts") -> Plan:
    """Validate disarm opts; ValueError naming the bad key and the expected form."""
    if not isinstance(opts, Mapping):
        raise ValueError(f"{where}: must be a mapping with port, channels; got {type(opts).__name__}")
    reject_unknown(opts, _DISARM_KEYS, where, what="key(s)")
    channels = check_id_list(opts.get("channels"), where, key="channels", item="channel", lo=0, hi=MAX_CHANNEL,
                             listed="channel numbers")
    protocol = opts.get("protocol", "compact")
    if protocol not in PROTOCOLS:
        raise ValueError(f"{where}: protocol must be one of {', '.join(PROTOCOLS)}, got {protocol!r}")
    device = opts.get("device", DEFAULT_DEVICE)
    if isinstance(device, bool) or not isinstance(device, int) or not 0 <= device <= 127:
        raise ValueError(f"{where}: device must be the Maestro's device number 0..127, got {device!r}")
    port = check_port(opts.get("port"), where)
    return Plan(port, check_baudrate(opts.get("baudrate", DEFAULT_BAUDRATE), where),
                list(channels), protocol, device,
                check_seconds("reply_timeout", opts.get("reply_timeout", DEFAULT_REPLY_TIMEOUT), where),
                check_seconds("budget", opts.get("budget", DEFAULT_BUDGET), where),
                rs485=check_rs485(opts.get("rs485"), where, port=port))


def disarm_maestro(opts: Any) -> Failed | None:
    """Stop the script and every listed channel's pulses on a fresh port; read each position back."""
    opened = open_for_disarm(opts, check_opts, lambda p: f"maestro {p.port} (channels {p.channels})",
                             "pulses NOT stopped")
    if isinstance(opened, Failed):
        return opened
    plan, what, ser = opened
    p = plan.proto()
    pulsing, unread, late = [], [], []
    silent: int | None = None
    try:
        with ser:
            ser.write(b"\x00\x00" + stop_script(**p) + b"".join(set_target(c, 0, **p) for c in plan.channels))
            ser.flush()
            deadline = time.monotonic() + plan.budget
            try:
                errors = _word(ser, get_errors(**p), min(plan.reply_timeout, plan.budget), f"{what} Get Errors")
                if errors:
                    log.warning("%s: error register %s (read and cleared by the disarm)", what, describe_errors(errors))
            except NoReply:
                silent = -1
            for c in plan.channels:
                remaining = deadline - time.monotonic()
                if silent is not None:
                    unread.append(c)
                    continue
                if remaining <= 0:
                    late.append(c)
                    continue
                try:
                    position = _word(ser, get_position(c, **p), min(plan.reply_timeout, remaining), what)
                except NoReply:
                    silent = c
                    unread.append(c)
                    continue
                if position != 0:
                    pulsing.append(f"{c} ({position / 4:g} us)")
    except PORT_ERRORS as exc:
        return Failed(f"{what}: port failed during disarm: {exc}")
    problems = []
    if silent == -1:
        problems.append(f"no answer to Get Errors: channels {unread} not read back")
    elif silent is not None:
        # Unframed replies: a late answer would be taken for the next channel's.
        problems.append(f"no answer for channel {silent}: channels {unread} not read back")
    if pulsing:
        problems.append(f"still pulsing: channels {pulsing}")
    if late:
        problems.append(f"channels {late} not read back within the {plan.budget:g} s budget")
    if problems:
        return Failed(f"{what}: target 0 sent but not confirmed: {'; '.join(problems)}")
    return None


class Maestro(PortController):
    """Robot-level Controller owning one Pololu Maestro on a serial port.

    ``Controller("servos", Maestro, port="/dev/ttyACM0", channels=[0, 1, 2])``.

    Options:
        port: the Maestro's command port (USB) or a UART.
        channels: every servo channel the robot drives (the disarm stops and confirms them).
        protocol: ``"compact"`` (default) or ``"pololu"`` (with ``device``, default 12).
        baudrate: for a UART (default 9600); ignored on the USB command port.
        reply_timeout, budget: as the serial servo buses; ``(len(channels) + 1) *
            reply_timeout`` must fit in the budget (default 80% of ``disarm_timeout``).
        check: read the error register at start and crash when the Maestro is silent
            (default True). The disarm is registered first.
        rs485: RS-485 direction control on RTS for a UART on a half-duplex bus (as
            the serial servo buses; default None).
    """

    _OPTIONS: ClassVar[frozenset[str]] = frozenset({"port", "channels", "protocol", "device", "baudrate",
                                                    "reply_timeout", "budget", "check", "rs485"})

    def start(self, ctx: ComponentContext) -> None:
        """Check the options, register the disarm, open the port, check the Maestro answers."""
        plan, check = self._begin(ctx, check_opts, lambda p: len(p.channels) + 1)
        self.plan = plan
        self.port, self.channels = plan.port, plan.channels
        if check:
            errors = self.errors()
            if errors:
                log.warning("Maestro %s: error register %s at start", plan.port, describe_errors(errors))

    def errors(self) -> int:
        """Read (and clear) the error register. Any thread."""
        with self._lock:
            return _word(self._ser, get_errors(**self.plan.proto()), self.plan.reply_timeout, f"maestro {self.port}")

    def position(self, channel: int) -> int:
        """A channel's pulse width now, in quarter-microseconds (0: no pulses). Any thread."""
        with self._lock:
            return _word(self._ser, get_position(channel, **self.plan.proto()), self.plan.reply_timeout,
                         f"maestro {self.port}")

    def set_target(self, channel: int, quarter_us: int) -> None:
        """Set one channel's target for a caller that checked armed; write, then re-check.

        If the robot left ``armed`` while we wrote, the channel's pulses stop at once.
        """
        if channel not in self.channels:
            raise ValueError(f"maestro {self.port}: channel {channel} is not one of {self.channels}")
        self._write(set_target(channel, quarter_us, **self.plan.proto()))
        if not still_armed(self._ctx):
            self._write(set_target(channel, 0, **self.plan.proto()))

    @staticmethod
    def disarm(opts: Mapping[str, Any]) -> Failed | None:
        """Stop Script, Set Target 0 on every channel, Get Errors, then Get Position per channel.

        Args:
            opts: ``{"port", "baudrate", "channels", "protocol", "device", "reply_timeout", "budget"}``.

        Returns:
            None when every channel reads position 0 (no pulses); ``Failed`` naming the
            port and the channels still pulsing or not read back otherwise.
        """
        return disarm_maestro(opts)


class Servo(Actuator):
    """A hobby servo on one Maestro channel.

    Options: ``maestro`` (the controller's name), ``channel``, ``center_us`` (the pulse
    of joint position 0, default 1500), ``us_per_rad`` (default 1000/pi: 1000..2000 us
    over 180 degrees), ``clamp`` (default False). Registers no disarm: the Maestro does.
    """

    _OPTIONS: ClassVar[frozenset[str]] = frozenset({"maestro", "channel", "center_us", "us_per_rad", "clamp"})

    def start(self, ctx: ComponentContext) -> None:
        o = ctx.options
        where = f"maestro Servo {'/'.join(ctx.path)}"
        reject_unknown(o, self._OPTIONS, where)
        if not isinstance(o.get("maestro"), str):
            raise ValueError(f"{where}: maestro must name a controller of the robot, got {o.get('maestro')!r}")
        self.channel = check_int("channel", o.get("channel"), where)
        self.center_us = check_positive("center_us", o.get("center_us", 1500), where)
        self.us_per_rad = check_positive("us_per_rad", o.get("us_per_rad", 1000 / math.pi), where)
        self.clamp = check_bool("clamp", o.get("clamp", False), where)
        self.maestro = ctx.robot.controller(o["maestro"])
        if not isinstance(self.maestro, Maestro):
            raise ValueError(f"{where}: controller {o['maestro']!r} is a {type(self.maestro).__name__}, "
                             f"expected a Maestro")
        if self.channel not in self.maestro.channels:
            raise ValueError(f"{where}: channel {self.channel} is not in Maestro {o['maestro']!r} channels "
                             f"{self.maestro.channels}; add it there so the disarm covers it")
        self._ctx = ctx

    def move_to(self, position: float) -> float:
        """Move to ``position`` (rad); refused unless armed and within the joint limits."""
        target = guard_target(self._ctx, position, clamp=self.clamp)
        self.maestro.set_target(self.channel, round(4 * (self.center_us + target * self.us_per_rad)))
        return target
