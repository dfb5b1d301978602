"""Hiwonder / LewanSoul LX-16A and LX-224 serial bus servos on pyserial.

Packet layout (LewanSoul "Bus Servo Communication Protocol")::

    55 55 | ID | LEN | CMD | PARAM ... | CHECKSUM

``LEN`` = number of params + 3 (LEN, CMD and CHECKSUM); ``CHECKSUM = ~(ID + LEN + CMD
+ params) & 0xFF``. Ids are 0..253; 254 is the broadcast id (every servo acts, none
answers). The servos answer read commands only, with a packet of the same shape and
the same CMD; write commands are never acknowledged. Commands used here:

* ``SERVO_MOVE_TIME_WRITE`` (1): position 0..1000 (0..240 degrees) and time in ms,
  little-endian words; moving loads the servo.
* ``SERVO_LOAD_OR_UNLOAD_WRITE`` (31): 0 unloads (no torque output), 1 loads.
* ``SERVO_LOAD_OR_UNLOAD_READ`` (32): answered with one byte, 0 unloaded, 1 loaded.

The disarm (:meth:`LX16ABus.disarm`) opens the port afresh, sends zeros (a packet
cut mid-way by a killed writer is filled and fails its checksum; zeros never form
a header), a broadcast unload, an unload to every listed id, then reads each id's
load state back, within its budget.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from ..errors import Failed
from ..robot._components import Actuator, ComponentContext
from ._cmdserial import PORT_ERRORS, PortController, open_for_disarm, read_packet
from ._motion import guard_target, still_armed
from ._options import (
    RS485,
    check_baudrate,
    check_bool,
    check_id_list,
    check_int,
    check_port,
    check_rs485,
    check_seconds,
    reject_unknown,
)
from ._serialbus import CorruptPacket, NoReply, Packet

__all__ = ["HEADER", "BROADCAST_ID", "MAX_ID", "SERVO_MOVE_TIME_WRITE", "SERVO_LOAD_OR_UNLOAD_WRITE",
           "SERVO_LOAD_OR_UNLOAD_READ", "checksum", "packet", "parse_packet", "unload_packet", "load_read_packet",
           "move_packet", "LX16ABus", "Servo"]

log = logging.getLogger("beambots.hardware")

HEADER = b"\x55\x55"
BROADCAST_ID = 0xFE
MAX_ID = 0xFD
SERVO_MOVE_TIME_WRITE = 1
SERVO_LOAD_OR_UNLOAD_WRITE = 31
SERVO_LOAD_OR_UNLOAD_READ = 32
MAX_LEN = 7                    # the longest packet of the protocol: 4 params + 3
DEFAULT_BAUDRATE = 115200      # the servos' only rate
DEFAULT_REPLY_TIMEOUT = 0.1    # s per id; a 7-byte reply takes 0.6 ms at 115200 baud
DEFAULT_BUDGET = 4.0           # s: 80% of the default 5 s callback timeout
_RESYNC = 0x110                # zeros before a disarm: fill any cut packet (its length is at most 255)
_DISARM_KEYS = ("port", "baudrate", "ids", "reply_timeout", "broadcast", "budget", "power_sense", "rs485")


def checksum(body: bytes) -> int:
    """``~(ID + LEN + CMD + params) & 0xFF`` of the bytes after the header."""
    return ~sum(body) & 0xFF


def packet(servo_id: int, cmd: int, params: bytes = b"") -> bytes:
    """One packet: header, id, length, command, params, checksum."""
    body = bytes([servo_id, len(params) + 3, cmd]) + bytes(params)
    return HEADER + body + bytes([checksum(body)])


def unload_packet(servo_id: int) -> bytes:
    """``SERVO_LOAD_OR_UNLOAD_WRITE`` 0: the servo stops driving its motor."""
    return packet(servo_id, SERVO_LOAD_OR_UNLOAD_WRITE, b"\x00")


def load_read_packet(servo_id: int) -> bytes:
    """``SERVO_LOAD_OR_UNLOAD_READ``: the servo answers 0 (unloaded) or 1 (loaded)."""
    return packet(servo_id, SERVO_LOAD_OR_UNLOAD_READ)


def move_packet(servo_id: int, position: int, time_ms: int = 0) -> bytes:
    """``SERVO_MOVE_TIME_WRITE``: go to ``position`` (0..1000) in ``time_ms`` (0..30000)."""
    if not 0 <= position <= 1000:
        raise ValueError(f"lx16a id {servo_id}: position {position} is outside 0..1000")
    if not 0 <= time_ms <= 30000:
        raise ValueError(f"lx16a id {servo_id}: time {time_ms} ms is outside 0..30000")
    return packet(servo_id, SERVO_MOVE_TIME_WRITE, position.to_bytes(2, "little") + time_ms.to_bytes(2, "little"))


def parse_packet(buf: bytearray, *, whole: bool = False) -> Packet | CorruptPacket | None:
    """Take one packet off the front of ``buf``; None when no complete packet is there.

    Garbage before a header is dropped. A bad length or checksum gives a
    :class:`CorruptPacket`; one byte is dropped so the stream resynchronises, or,
    with ``whole``, the packet its length field claimed, as a servo's firmware does
    (the simulator's setting: a cut packet then swallows what follows it).
    ``Packet.instruction`` is the command byte.
    """
    while True:
        start = buf.find(HEADER)
        if start < 0:
            del buf[:max(0, len(buf) - 1)]   # keep a trailing 0x55: half a header
            return None
        del buf[:start]
        if len(buf) < 4:
            return None
        length = buf[3]
        if not 3 <= length <= MAX_LEN:
            del buf[:1]
            return CorruptPacket(f"lx16a: packet length {length} outside 3..{MAX_LEN}")
        end = 2 + length + 1
        if len(buf) < end:
            return None
        body, chk = bytes(buf[2:end - 1]), buf[end - 1]
        if checksum(body) != chk:
            del buf[:end if whole else 1]
            return CorruptPacket(f"lx16a id {body[0]}: checksum 0x{chk:02x}, expected 0x{checksum(body):02x}")
        del buf[:end]
        return Packet(body[0], body[2], body[3:])


def read_load_state(ser: Any, servo_id: int, timeout: float) -> int:
    """Ask one servo whether it is loaded: 0 unloaded, 1 loaded.

    Our own request coming back (a one-wire adapter with TX and RX tied) has no
    params and is skipped. Raises NoReply, or CorruptPacket when only corrupt
    packets arrived.
    """
    def pick(item: Packet) -> int | None:
        if item.id == servo_id and item.instruction == SERVO_LOAD_OR_UNLOAD_READ and len(item.params) == 1:
            return item.params[0]
        return None

    ser.write(load_read_packet(servo_id))
    ser.flush()
    return read_packet(ser, parse_packet, pick, timeout, what=f"lx16a id {servo_id}")


# -- the stateless disarm --------------------------------------------------------------


@dataclass(frozen=True)
class Plan:
    """Checked disarm opts."""

    port: str
    baudrate: int
    ids: list[int]
    reply_timeout: float
    broadcast: bool
    budget: float
    power_sense: Mapping[str, Any] | None
    rs485: RS485 | None = None

    def opts(self) -> dict[str, Any]:
        out: dict[str, Any] = {"port": self.port, "baudrate": self.baudrate, "ids": list(self.ids),
                               "reply_timeout": self.reply_timeout, "broadcast": self.broadcast, "budget": self.budget}
        if self.power_sense is not None:
            out["power_sense"] = dict(self.power_sense)
        if self.rs485 is not None:
            out["rs485"] = self.rs485.opts()
        return out


def check_opts(opts: Any, where: str = "lx16a disarm opts") -> Plan:
    """Validate disarm opts; ValueError naming the bad key and the expected form."""
    from .estop import check_contact

    if not isinstance(opts, Mapping):
        raise ValueError(f"{where}: must be a mapping with port, ids; got {type(opts).__name__}")
    reject_unknown(opts, _DISARM_KEYS, where, what="key(s)")
    sense = opts.get("power_sense")
    port = check_port(opts.get("port"), where)
    return Plan(port, check_baudrate(opts.get("baudrate", DEFAULT_BAUDRATE), where),
                check_id_list(opts.get("ids"), where, key="ids", item="servo id", lo=0, hi=MAX_ID),
                check_seconds("reply_timeout", opts.get("reply_timeout", DEFAULT_REPLY_TIMEOUT), where),
                check_bool("broadcast", opts.get("broadcast", True), where),
                check_seconds("budget", opts.get("budget", DEFAULT_BUDGET), where),
                None if sense is None else check_contact(sense, where),
                check_rs485(opts.get("rs485"), where, port=port))


def disarm_lx16a(opts: Any) -> Failed | None:
    """Unload every servo on a freshly opened port, then read each listed id's load state back.

    Silence fails the disarm (unconfirmed is not safe), except when ``power_sense``
    reads open and NO id answered (the e-stop cut the servos' power), as on the other
    serial buses.
    """
    import time

    opened = open_for_disarm(opts, check_opts, lambda p: f"lx16a bus {p.port} (ids {p.ids})", "servos NOT unloaded")
    if isinstance(opened, Failed):
        return opened
    plan, what, ser = opened
    silent, corrupt, loaded, late = [], [], [], []
    answered = 0
    try:
        with ser:
            packets = [unload_packet(i) for i in plan.ids]
            if plan.broadcast:
                packets.insert(0, unload_packet(BROADCAST_ID))
            ser.write(bytes(_RESYNC) + b"".join(packets))
            ser.flush()
            deadline = time.monotonic() + plan.budget
            for i in plan.ids:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    late.append(i)
                    continue
                try:
                    state = read_load_state(ser, i, min(plan.reply_timeout, remaining))
                except NoReply:
                    silent.append(i)
                    continue
                except CorruptPacket:
                    corrupt.append(i)
                    continue
                answered += 1
                if state != 0:
                    loaded.append(i)
    except PORT_ERRORS as exc:
        return Failed(f"{what}: port failed during disarm: {exc}")
    if silent and not answered and plan.power_sense is not None:
        from .estop import read_contact
        if read_contact(plan.power_sense) is False:
            log.warning("%s: no id answered; accepted because the power input %s reads open "
                        "(actuator power is cut)", what, plan.power_sense.get("port"))
            return None
    problems = ([f"no answer from ids {silent}"] if silent else []) + (
        [f"corrupt replies from ids {corrupt}"] if corrupt else []) + (
        [f"still loaded: ids {loaded}"] if loaded else []) + (
        [f"ids {late} not read back within the {plan.budget:g} s budget"] if late else [])
    if problems:
        return Failed(f"{what}: unload sent but not confirmed: {'; '.join(problems)}")
    return None


# -- components ----------------------------------------------------------------------


class LX16ABus(PortController):
    """Robot-level Controller owning one LX-16A / LX-224 bus.

    ``Controller("arm_bus", LX16ABus, port="/dev/ttyUSB0", ids=[1, 2])``.

    Options:
        port: device path or pyserial URL (a BusLinker board, or a one-wire adapter).
        ids: every servo id on the bus (the disarm confirms all of them).
        baudrate: 115200 (the servos' rate).
        reply_timeout: seconds to wait for one read-back (default 0.1).
        budget: seconds the disarm may spend reading back (default 80% of the robot's
            ``disarm_timeout``); ``len(ids) * reply_timeout`` must fit in it.
        broadcast: send a broadcast unload first (default True): reaches unlisted servos.
        power_sense: an input that reads open while servo power is cut (see the
            serial servo buses).
        check_ids: read every id's load state at start and crash naming the silent
            ones (default True). The disarm is registered first.
        rs485: RS-485 half-duplex direction control on RTS (see the serial servo
            buses; default None).

    Bus-owner rule: the servos register nothing; this controller's one disarm covers them.
    """

    _OPTIONS: ClassVar[frozenset[str]] = frozenset({"port", "ids", "baudrate", "reply_timeout", "budget",
                                                    "broadcast", "power_sense", "check_ids", "rs485"})
    _CHECK_KEY: ClassVar[str] = "check_ids"

    def start(self, ctx: ComponentContext) -> None:
        """Check the options, register the disarm, open the port, check every id answers."""
        plan, check = self._begin(ctx, check_opts, lambda p: len(p.ids))
        self.port, self.ids, self.reply_timeout = plan.port, plan.ids, plan.reply_timeout
        if check:
            missing = []
            for i in self.ids:
                try:
                    self.load_state(i)
                except (NoReply, CorruptPacket):
                    missing.append(i)
            if missing:
                raise NoReply(f"lx16a bus {self.port}: ids {missing} do not answer")

    def load_state(self, servo_id: int) -> int:
        """Read one servo's load state (0 unloaded, 1 loaded). Any thread."""
        with self._lock:
            self._ser.reset_input_buffer()
            return read_load_state(self._ser, servo_id, self.reply_timeout)

    def move(self, servo_id: int, ticks: int) -> None:
        """Move one servo, for a caller that checked armed; write, then re-check.

        If the robot left ``armed`` while we wrote, the servo is unloaded at once.
        """
        if servo_id not in self.ids:
            raise ValueError(f"lx16a bus {self.port}: id {servo_id} is not one of {self.ids}")
        self._write(move_packet(servo_id, ticks))
        if not still_armed(self._ctx):
            self._write(unload_packet(servo_id))

    @staticmethod
    def disarm(opts: Mapping[str, Any]) -> Failed | None:
        """Unload (command 31, value 0): broadcast, then each id, on a fresh port; then read back (32).

        Args:
            opts: ``{"port", "baudrate", "ids", "reply_timeout", "broadcast", "budget", "power_sense",
                "rs485"}``.

        Returns:
            None when every id read back unloaded; ``Failed`` naming the port and the
            silent, corrupt, still loaded or unread ids otherwise.
        """
        return disarm_lx16a(opts)


class Servo(Actuator):
    """One LX-16A / LX-224 servo on an :class:`LX16ABus`.

    Options: ``bus`` (the controller's name), ``id``, ``center`` (the position of joint
    0, default 500: mid-travel), ``clamp`` (default False). 1000 positions span 240
    degrees. The servo registers no disarm: its bus does (bus-owner rule).
    """

    _OPTIONS: ClassVar[frozenset[str]] = frozenset({"bus", "id", "center", "clamp"})
    TICKS_PER_RAD = 1000 / math.radians(240)

    def start(self, ctx: ComponentContext) -> None:
        o = ctx.options
        where = f"lx16a Servo {'/'.join(ctx.path)}"
        reject_unknown(o, self._OPTIONS, where)
        if not isinstance(o.get("bus"), str):
            raise ValueError(f"{where}: bus must name a controller of the robot, got {o.get('bus')!r}")
        self.id = check_int("id", o.get("id"), where)
        self.center = check_int("center", o.get("center", 500), where)
        self.clamp = check_bool("clamp", o.get("clamp", False), where)
        self.bus = ctx.robot.controller(o["bus"])
        if not isinstance(self.bus, LX16ABus):
            raise ValueError(f"{where}: controller {o['bus']!r} is a {type(self.bus).__name__}, expected an LX16ABus")
        if self.id not in self.bus.ids:
            raise ValueError(f"{where}: servo id {self.id} is not in bus {o['bus']!r} ids {self.bus.ids}; "
                             f"add it there so the bus disarm covers it")
        self._ctx = ctx

    def move_to(self, position: float) -> float:
        """Move to ``position`` (rad); refused unless armed and within the joint limits."""
        target = guard_target(self._ctx, position, clamp=self.clamp)
        self.bus.move(self.id, self.center + round(target * self.TICKS_PER_RAD))
        return target
