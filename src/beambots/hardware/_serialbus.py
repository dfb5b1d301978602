"""What the Dynamixel and Feetech drivers share: transactions, disarm, the bus owner.

A protocol module (``dynamixel``, ``feetech``) supplies a :class:`Protocol`: how to
build instruction packets and how to parse a byte stream into packets. This
module builds the rest on it, once:

* :func:`transact` writes one instruction and waits for the matching status packet;
* :func:`disarm_bus` is the stateless disarm both ``disarm(opts)`` delegate to: open
  the port afresh, torque off for every id in ONE sync write, then confirm by
  reading the torque register back from each id;
* :class:`SerialServoBus` is the bus-owner ``Controller`` (it owns the port and
  registers one disarm for all its servos) and :class:`BusServo` the ``Actuator``
  that moves one servo through it.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import serial

from ..errors import DriverError, Failed
from ..robot._components import Actuator, ComponentContext, Controller
from ._motion import guard_target, still_armed
from ._options import check_baudrate, check_port, check_seconds, reject_unknown

__all__ = ["Packet", "Status", "CorruptPacket", "NoReply", "StatusError", "Protocol",
           "PacketReader", "sync_write_params", "transact", "disarm_bus", "SerialServoBus", "BusServo"]


class Packet(NamedTuple):
    """A decoded packet: ``instruction`` is the status code (0x55) for Dynamixel
    status packets; for Feetech status packets it is the error byte (the protocol
    puts the error where the instruction goes)."""

    id: int
    instruction: int
    params: bytes


class Status(NamedTuple):
    """A status (reply) packet: the servo's id, its error byte and the data."""

    id: int
    error: int
    params: bytes


class CorruptPacket(DriverError):
    """A packet failed its CRC/checksum or is malformed."""


class NoReply(DriverError):
    """No status packet arrived from the servo before the deadline."""


class StatusError(DriverError):
    """The servo answered with its error byte set.

    Attributes:
        status: the status packet.
    """

    def __init__(self, message: str, status: Status) -> None:
        self.status = status
        super().__init__(message)


class PacketReader:
    """Streaming packet parser: ``feed(data)`` returns the packets completed so far.

    A corrupt packet is returned as a :class:`CorruptPacket` instance in the list
    (not raised) so a stream reader can count it and keep going; garbage before a
    header is skipped.
    """

    def __init__(self, parse: Any) -> None:
        self._buf = bytearray()
        self._parse = parse

    def feed(self, data: bytes) -> list[Packet | CorruptPacket]:
        self._buf += data
        out: list[Packet | CorruptPacket] = []
        while True:
            item = self._parse(self._buf)
            if item is None:
                return out
            out.append(item)


def sync_write_params(head: bytes, length: int, items: Mapping[int, bytes]) -> bytes:
    """Sync Write params: the family's ``head`` (address, length), then id + data per servo.

    Both families lay out the per-servo part the same way; only the width of the
    address and length fields in ``head`` differs.

    Raises:
        ValueError: a servo's data is not ``length`` bytes (the id is named).
    """
    params = bytearray(head)
    for servo_id, data in items.items():
        if len(data) != length:
            raise ValueError(f"sync write: id {servo_id} data {bytes(data)!r} is not {length} byte(s)")
        params.append(servo_id)
        params += data
    return bytes(params)


@dataclass(frozen=True)
class Protocol:
    """A servo family's wire format, as the shared code needs it."""

    family: str                     # "dynamixel" / "feetech", used in messages
    max_id: int                     # highest unicast id
    torque_address: int             # torque-enable register (1 byte)
    default_baudrate: int
    ping: Any                       # (id) -> bytes
    read: Any                       # (id, address, length) -> bytes
    write: Any                      # (id, address, data) -> bytes
    sync_write: Any                 # (address, length, {id: data}) -> bytes
    reader: Any                     # () -> PacketReader
    to_status: Any                  # (Packet) -> Status


def transact(ser: Any, protocol: Protocol, packet: bytes, expect_id: int, timeout: float) -> Status:
    """Write ``packet`` and wait up to ``timeout`` s for the status packet from ``expect_id``.

    Raises:
        NoReply: nothing from ``expect_id`` before the deadline.
        CorruptPacket: only corrupt packets arrived.
        serial.SerialException / OSError: the port failed.
    """
    ser.reset_input_buffer()
    ser.write(packet)
    ser.flush()
    return read_status(ser, protocol, expect_id, timeout)


def read_status(ser: Any, protocol: Protocol, expect_id: int, timeout: float) -> Status:
    """Read until a status packet from ``expect_id`` arrives (see :func:`transact`)."""
    reader = protocol.reader()
    deadline = time.monotonic() + timeout
    corrupt: CorruptPacket | None = None
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            if corrupt is not None:
                raise corrupt
            raise NoReply(f"{protocol.family} id {expect_id}: no status packet within {timeout:g} s")
        ser.timeout = remaining
        data = ser.read(max(1, ser.in_waiting))
        for item in reader.feed(data):
            if isinstance(item, CorruptPacket):
                corrupt = item
            elif item.id == expect_id:
                return protocol.to_status(item)


# -- the stateless disarm --------------------------------------------------------------

DEFAULT_REPLY_TIMEOUT = 0.1   # s per id for the read-back; at 57600 baud a reply takes ~2 ms


def check_disarm_opts(protocol: Protocol, opts: Any) -> tuple[str, int, list[int], float]:
    """Validate disarm opts; raise ValueError naming the bad key and the expected form."""
    if not isinstance(opts, Mapping):
        raise ValueError(f"{protocol.family} disarm opts must be a mapping with port, baudrate, ids; "
                         f"got {type(opts).__name__}")
    where = f"{protocol.family} disarm opts"
    reject_unknown(opts, ("port", "baudrate", "ids", "reply_timeout"), where, what="key(s)")
    port = check_port(opts.get("port"), where)
    baud = check_baudrate(opts.get("baudrate", protocol.default_baudrate), where)
    ids = check_ids(protocol, opts.get("ids"))
    rt = check_seconds("reply_timeout", opts.get("reply_timeout", DEFAULT_REPLY_TIMEOUT), where)
    return port, baud, ids, rt


def check_ids(protocol: Protocol, ids: Any) -> list[int]:
    """Validate a list of servo ids (non-empty, unique, each 0..max_id)."""
    if not isinstance(ids, Sequence) or isinstance(ids, (str, bytes)) or not ids:
        raise ValueError(f"{protocol.family}: ids must be a non-empty list of servo ids, got {ids!r}")
    for i in ids:
        if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i <= protocol.max_id:
            raise ValueError(f"{protocol.family}: servo id {i!r} must be an int in 0..{protocol.max_id}")
    if len(set(ids)) != len(ids):
        raise ValueError(f"{protocol.family}: duplicate servo ids in {list(ids)}")
    return list(ids)


def disarm_bus(protocol: Protocol, opts: Any) -> Failed | None:
    """Torque off every servo in ``opts["ids"]`` on a freshly opened port, then confirm.

    One sync write (broadcast, no reply) turns torque off for all ids at once, so the
    servos stop together and a slow or dead id cannot delay the others. Then each id's
    torque-enable register is read back; an id that does not answer, answers corrupt,
    or still reports torque on makes the disarm fail (strict: unconfirmed is not safe).

    Returns:
        None when every id confirmed torque off, else ``Failed`` naming the port and ids.
    """
    try:
        port, baud, ids, reply_timeout = check_disarm_opts(protocol, opts)
    except ValueError as exc:
        return Failed(str(exc))
    what = f"{protocol.family} bus {port} (ids {ids})"
    try:
        ser = serial.serial_for_url(port, baudrate=baud, timeout=reply_timeout)
    except (serial.SerialException, OSError, ValueError) as exc:
        return Failed(f"{what}: cannot open port: {exc}; torque NOT turned off")
    try:
        with ser:
            ser.reset_input_buffer()
            ser.write(protocol.sync_write(protocol.torque_address, 1, {i: b"\x00" for i in ids}))
            ser.flush()
            silent: list[int] = []
            corrupt: list[int] = []
            still_on: list[int] = []
            for i in ids:
                try:
                    st = transact(ser, protocol, protocol.read(i, protocol.torque_address, 1), i, reply_timeout)
                except NoReply:
                    silent.append(i)
                    continue
                except CorruptPacket:
                    corrupt.append(i)
                    continue
                if st.error or len(st.params) < 1 or st.params[0] != 0:
                    still_on.append(i)
    except (serial.SerialException, OSError) as exc:
        return Failed(f"{what}: port failed during disarm: {exc}")
    problems = []
    if silent:
        problems.append(f"no answer from ids {silent}")
    if corrupt:
        problems.append(f"corrupt replies from ids {corrupt}")
    if still_on:
        problems.append(f"torque still on (or error) for ids {still_on}")
    if problems:
        return Failed(f"{what}: torque off sent but not confirmed: {'; '.join(problems)}")
    return None


# -- components ----------------------------------------------------------------------


class SerialServoBus(Controller):
    """Bus owner for serial smart servos (base of DynamixelBus and FeetechBus).

    Options (from the definition, e.g. ``Controller("arm_bus", DynamixelBus,
    port="/dev/ttyUSB0", ids=[1, 2])``):
        port: device path or pyserial URL.
        ids: every servo id on this bus (the disarm turns all of them off).
        baudrate: defaults to the family's factory setting.
        reply_timeout: seconds to wait for a status packet (default 0.1).
        check_ids: ping every id in ``start`` and crash if one is missing (default True).

    Bus-owner rule: servos sharing a bus are disarmed by their bus controller, in one
    callback registered under the controller's path; the servo actuators register
    nothing, so a dead actuator thread never leaves its servo without a disarm.
    """

    protocol: ClassVar[Protocol]
    _OPTIONS: ClassVar[frozenset[str]] = frozenset({"port", "ids", "baudrate", "reply_timeout", "check_ids"})

    def start(self, ctx: ComponentContext) -> None:
        """Open the port, check the servos answer, register the bus's disarm (component thread)."""
        o = dict(ctx.options)
        reject_unknown(o, self._OPTIONS, f"{type(self).__name__} {'/'.join(ctx.path)}")
        opts = {"port": o.get("port"), "baudrate": o.get("baudrate", self.protocol.default_baudrate),
                "ids": list(o.get("ids") or []), "reply_timeout": o.get("reply_timeout", DEFAULT_REPLY_TIMEOUT)}
        self.port, self.baudrate, self.ids, self.reply_timeout = check_disarm_opts(self.protocol, opts)
        self._lock = threading.Lock()
        self._ctx = ctx
        self._ser = serial.serial_for_url(self.port, baudrate=self.baudrate, timeout=self.reply_timeout)
        # Register before talking to the servos: from here on the hardware may be live.
        ctx.register_disarm(opts)
        if o.get("check_ids", True):
            missing = []
            for i in self.ids:
                try:
                    self.ping(i)
                except (NoReply, CorruptPacket):
                    missing.append(i)
            if missing:
                raise NoReply(f"{self.protocol.family} bus {self.port}: ids {missing} do not answer ping")

    def run(self, ctx: ComponentContext) -> None:
        """Hold the port open until the component stops, then close it (component thread)."""
        try:
            ctx.stopping.wait()
        finally:
            with self._lock:
                self._ser.close()

    @staticmethod
    def disarm(opts: Mapping[str, Any]) -> Failed | None:  # pragma: no cover - overridden
        raise NotImplementedError

    # -- transactions (any thread; serialised by the bus lock) --------------------------

    def _transact(self, packet: bytes, dxl_id: int) -> Status:
        with self._lock:
            st = transact(self._ser, self.protocol, packet, dxl_id, self.reply_timeout)
        if st.error:
            raise StatusError(f"{self.protocol.family} bus {self.port} id {dxl_id}: "
                              f"status error 0x{st.error:02x}", st)
        return st

    def ping(self, servo_id: int) -> Status:
        """Ping one servo; raises NoReply / CorruptPacket / StatusError."""
        return self._transact(self.protocol.ping(servo_id), servo_id)

    def read(self, servo_id: int, address: int, length: int) -> bytes:
        """Read ``length`` bytes from ``address`` of one servo's control table."""
        return self._transact(self.protocol.read(servo_id, address, length), servo_id).params[:length]

    def write(self, servo_id: int, address: int, data: bytes) -> None:
        """Write ``data`` at ``address`` of one servo's control table and wait for its status."""
        self._transact(self.protocol.write(servo_id, address, bytes(data)), servo_id)

    def set_torque(self, servo_id: int, on: bool) -> None:
        """Turn one servo's torque on or off."""
        self.write(servo_id, self.protocol.torque_address, b"\x01" if on else b"\x00")

    def encode_position(self, ticks: int) -> bytes:  # pragma: no cover - overridden
        raise NotImplementedError

    goal_address: ClassVar[int]

    def move(self, servo_id: int, ticks: int) -> None:
        """Torque on and goal position for one servo, for a caller that checked armed.

        Write, then re-check: if the robot stopped being armed while we wrote, turn this
        servo's torque off ourselves (see beambots.hardware._motion).
        """
        if servo_id not in self.ids:
            raise ValueError(f"{self.protocol.family} bus {self.port}: id {servo_id} is not one of {self.ids}")
        self.set_torque(servo_id, True)
        self.write(servo_id, self.goal_address, self.encode_position(ticks))
        if not still_armed(self._ctx):
            self.set_torque(servo_id, False)


class BusServo(Actuator):
    """One servo on a :class:`SerialServoBus` (base of the Dynamixel and Feetech Servo).

    Options:
        bus: name of the robot-level bus controller (``ctx.robot.controller(bus)``).
        id: the servo's id on that bus.
        ticks_per_rev: encoder ticks per full turn (default 4096).
        center: the tick value of joint position 0 (default 2048).
        clamp: clamp targets to the joint limits instead of refusing (default False).

    The servo registers no disarm of its own: its bus controller disarms it (bus-owner rule).
    """

    _OPTIONS: ClassVar[frozenset[str]] = frozenset({"bus", "id", "ticks_per_rev", "center", "clamp"})
    bus_type: ClassVar[type]

    def start(self, ctx: ComponentContext) -> None:
        """Find the bus controller and check this servo belongs to it (component thread)."""
        o = ctx.options
        reject_unknown(o, self._OPTIONS, f"{type(self).__name__} {'/'.join(ctx.path)}")
        self._ctx = ctx
        self.bus = ctx.robot.controller(o["bus"])
        if not isinstance(self.bus, self.bus_type):
            raise ValueError(f"{'/'.join(ctx.path)}: controller {o['bus']!r} is a {type(self.bus).__name__}, "
                             f"expected a {self.bus_type.__name__}")
        self.id = o["id"]
        if self.id not in self.bus.ids:
            # The bus's disarm only covers its listed ids: a servo outside the list
            # would have no disarm at all.
            raise ValueError(f"{'/'.join(ctx.path)}: servo id {self.id} is not in bus {o['bus']!r} ids "
                             f"{self.bus.ids}; add it there so the bus disarm covers it")
        self.ticks_per_rev = int(o.get("ticks_per_rev", 4096))
        self.center = int(o.get("center", 2048))
        self.clamp = bool(o.get("clamp", False))

    def ticks(self, position: float) -> int:
        """Encoder ticks for a joint position in radians."""
        return self.center + round(position * self.ticks_per_rev / (2 * math.pi))

    def move_to(self, position: float) -> float:
        """Move to ``position`` (rad). Any thread.

        Returns:
            The position commanded (the clamped bound when ``clamp=True``).

        Raises:
            beambots.hardware.MotionRefused: not armed, or outside the joint limits.
            beambots.errors.DriverError: the bus did not acknowledge.
        """
        target = guard_target(self._ctx, position, clamp=self.clamp)
        self.bus.move(self.id, self.ticks(target))
        return target
