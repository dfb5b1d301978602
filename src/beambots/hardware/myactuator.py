"""MyActuator RMD-X motors (V3 driver, CAN) through python-can.

Frames (MyActuator "Servo Motor Control Protocol" V4.x for V3 drivers): standard
11-bit ids, 8 data bytes, command byte first; a motor with id ``n`` (1..32) takes
commands on ``0x140 + n`` and answers on ``0x240 + n``. Used here:

* ``0x80`` Motor Shutdown: turns the motor output off and clears the running state
  (no closed loop); the reply is the same frame.
* ``0x81`` Motor Stop: stops the motor's speed but keeps its closed loop (it holds);
  the reply is the same frame.
* ``0x9C`` Read Motor Status 2: temperature, torque current iq (int16, 0.01 A), speed
  (int16, 1 dps), angle; little-endian.
* ``0x9A`` Read Motor Status 1 and Error Flag: temperature, brake, voltage, error
  state (uint16: 0x0002 stall, 0x0004 low voltage, 0x0008 over voltage, 0x0010 over
  current, 0x0040 power overrun, 0x0080 calibration write, 0x0100 speeding, 0x1000
  over temperature, 0x2000 encoder calibration).
* ``0xB3`` Communication Interruption Protection Time (ms, stored in ROM): when no
  command arrives for that long the motor cuts its output and locks its brake.

The disarm (:meth:`RMDBus.disarm`) opens the interface afresh, drains it, sends every
motor ``0x80`` (``mode="shutdown"``, default: output off) or ``0x81`` (``mode="stop"``:
speed 0, still holding, for a joint that must not fall), then waits for each echo and
asks each motor for status 2 (and status 1, whose error flags are logged): shutdown is
confirmed by torque current within ``IQ_TOLERANCE`` of 0, stop by speed 0.
"""

from __future__ import annotations

import logging
import struct
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from .._generated import RejectCode
from ..errors import DriverError, Failed
from ..robot._components import ComponentContext, Controller
from ._canbus import can_bus_kwargs, open_can_for_disarm
from ._cmdserial import check_budget
from ._motion import MotionRefused, is_armed, still_armed
from ._options import check_bool, check_can_interface, check_id_list, check_seconds, reject_unknown

__all__ = ["SHUTDOWN", "STOP", "STATUS_1", "STATUS_2", "TORQUE", "COMM_TIMEOUT", "ERROR_NAMES", "command_id",
           "reply_id", "frame", "RMDBus"]

log = logging.getLogger("beambots.hardware")

SHUTDOWN = 0x80
STOP = 0x81
STATUS_1 = 0x9A
STATUS_2 = 0x9C
TORQUE = 0xA1
COMM_TIMEOUT = 0xB3
IQ_TOLERANCE = 5          # 0.05 A: the current sensor's noise at rest
ERROR_NAMES = {0x0002: "motor stall", 0x0004: "low voltage", 0x0008: "over voltage", 0x0010: "over current",
               0x0040: "power overrun", 0x0080: "calibration parameter writing", 0x0100: "speeding",
               0x1000: "over temperature", 0x2000: "encoder calibration"}
MODES = {"shutdown": SHUTDOWN, "stop": STOP}
DEFAULT_REPLY_TIMEOUT = 0.1
_DISARM_KEYS = ("interface", "channel", "bitrate", "ids", "mode", "reply_timeout")


def command_id(motor: int) -> int:
    return 0x140 + motor


def reply_id(motor: int) -> int:
    return 0x240 + motor


def frame(command: int, data: bytes = b"") -> bytes:
    """An 8-byte command frame: the command byte, then ``data`` at bytes 1.. (zero-filled)."""
    out = bytes([command]) + bytes(data)
    if len(out) > 8:
        raise ValueError(f"rmd frame 0x{command:02x}: {len(out)} bytes, at most 8")
    return out.ljust(8, b"\x00")


def describe_errors(state: int) -> str:
    names = [n for bit, n in sorted(ERROR_NAMES.items()) if state & bit]
    return f"0x{state:04x} ({', '.join(names) or 'unknown'})"


@dataclass(frozen=True)
class Plan:
    interface: str
    channel: str
    bitrate: int | None
    ids: list[int]
    mode: str
    reply_timeout: float

    def opts(self) -> dict[str, Any]:
        return {**can_bus_kwargs(self.interface, self.channel, self.bitrate), "ids": list(self.ids),
                "mode": self.mode, "reply_timeout": self.reply_timeout}


def check_opts(opts: Any, where: str = "rmd disarm opts") -> Plan:
    """Validate disarm opts; ValueError naming the bad key and the expected form."""
    if not isinstance(opts, Mapping):
        raise ValueError(f"{where}: must be a mapping with interface, channel, ids; got {type(opts).__name__}")
    reject_unknown(opts, _DISARM_KEYS, where, what="key(s)")
    interface, channel, bitrate = check_can_interface(opts, where)
    ids = check_id_list(opts.get("ids"), where, key="ids", item="motor id", lo=1, hi=32)
    mode = opts.get("mode", "shutdown")
    if mode not in MODES:
        raise ValueError(f"{where}: mode must be 'shutdown' (output off) or 'stop' (hold), got {mode!r}")
    return Plan(interface, channel, bitrate, ids, mode,
                check_seconds("reply_timeout", opts.get("reply_timeout", DEFAULT_REPLY_TIMEOUT), where))


def _open(plan: Plan) -> Any:
    import can

    return can.Bus(**can_bus_kwargs(plan.interface, plan.channel, plan.bitrate))


def _collect(bus: Any, want: dict[int, int], timeout: float) -> dict[int, bytes]:
    """Receive until every motor in ``want`` (id -> command byte) answered, or ``timeout``."""
    got: dict[int, bytes] = {}
    deadline = time.monotonic() + timeout
    by_reply = {reply_id(i): i for i in want}
    while len(got) < len(want):
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            break
        msg = bus.recv(remaining)
        if msg is None:
            break
        i = by_reply.get(msg.arbitration_id)
        data = bytes(msg.data)
        if i is not None and i not in got and len(data) == 8 and data[0] == want[i]:
            got[i] = data
    return got


def disarm_rmd(opts: Any) -> Failed | None:
    """Shutdown (or stop) every motor, then confirm each by its echo and its status."""
    import can

    opened = open_can_for_disarm(opts, check_opts, lambda p: f"RMD {p.interface}:{p.channel} (ids {p.ids})",
                                 _open, "NO motor disarmed")
    if isinstance(opened, Failed):
        return opened
    plan, what, bus = opened
    cmd = MODES[plan.mode]
    unsent: list[str] = []
    try:
        with bus:
            for _ in range(256):          # replies to earlier commands answer something else
                if bus.recv(0) is None:
                    break

            def send_all(data: bytes, ids: list[int]) -> None:
                for i in ids:
                    try:
                        bus.send(can.Message(arbitration_id=command_id(i), data=data, is_extended_id=False),
                                 timeout=plan.reply_timeout)
                    except can.CanError as exc:
                        unsent.append(f"id {i}: {exc}")

            send_all(frame(cmd), plan.ids)
            echoes = _collect(bus, dict.fromkeys(plan.ids, cmd), plan.reply_timeout)
            answered = [i for i in plan.ids if i in echoes]
            send_all(frame(STATUS_2), answered)
            status2 = _collect(bus, dict.fromkeys(answered, STATUS_2), plan.reply_timeout)
            send_all(frame(STATUS_1), answered)
            status1 = _collect(bus, dict.fromkeys(answered, STATUS_1), plan.reply_timeout)
    except (can.CanError, OSError) as exc:
        return Failed(f"{what}: the interface failed during disarm: {exc}")
    errors = [f"id {i}: {describe_errors(struct.unpack_from('<H', d, 6)[0])}" for i, d in status1.items()
              if struct.unpack_from("<H", d, 6)[0]]
    if errors:
        log.warning("%s: motors report errors: %s", what, "; ".join(errors))
    silent = [i for i in plan.ids if i not in echoes]
    unread = [i for i in answered if i not in status2]
    driving = []
    for i, d in status2.items():
        iq, speed = struct.unpack_from("<hh", d, 2)
        if plan.mode == "shutdown" and abs(iq) > IQ_TOLERANCE:
            driving.append(f"id {i} (iq {iq / 100:g} A)")
        elif plan.mode == "stop" and speed != 0:
            driving.append(f"id {i} (speed {speed} dps)")
    problems = ([f"frame not sent ({'; '.join(unsent)})"] if unsent else []) + (
        [f"no answer from ids {silent}"] if silent else []) + (
        [f"no status from ids {unread}"] if unread else []) + ([f"still driving: {driving}"] if driving else [])
    if problems:
        return Failed(f"{what}: 0x{cmd:02x} sent but not confirmed: {'; '.join(problems)}")
    return None


class RMDBus(Controller):
    """Robot-level Controller owning MyActuator RMD-X motors on one CAN interface.

    ``Controller("joints", RMDBus, interface="socketcan", channel="can0", ids=[1, 2],
    comm_timeout=0.2)``.

    Options: the disarm opts (``interface``, ``channel``, ``bitrate``, ``ids``, ``mode``:
    ``"shutdown"`` default or ``"stop"``, ``reply_timeout`` default 0.1 s; three rounds
    of replies must fit 80% of ``disarm_timeout``), plus ``comm_timeout`` (seconds: the
    motors' communication interruption protection, written at start, stored in their
    ROM, echo checked). The disarm is registered before anything talks to a motor.
    """

    _OPTIONS: ClassVar[frozenset[str]] = frozenset(set(_DISARM_KEYS) | {"comm_timeout", "check"})

    def start(self, ctx: ComponentContext) -> None:
        o = dict(ctx.options)
        where = f"RMDBus {'/'.join(ctx.path)}"
        reject_unknown(o, self._OPTIONS, where)
        callback_timeout = float(ctx.robot.settings.disarm_timeout)
        check = check_bool("check", o.pop("check", True), where)
        comm = o.pop("comm_timeout", None)
        ms = None if comm is None else round(1000 * check_seconds("comm_timeout", comm, where))
        plan = check_opts({k: v for k, v in o.items() if v is not None}, where)
        check_budget(where, 3, plan.reply_timeout, 0.8 * callback_timeout, callback_timeout)
        self.plan, self.ids = plan, plan.ids
        self._ctx = ctx
        self._lock = threading.Lock()
        ctx.register_disarm(plan.opts())
        self._bus = _open(plan)
        try:
            if check:
                self._ask(frame(STATUS_1), plan.ids, "do not answer")
            if ms is not None:
                self._ask(frame(COMM_TIMEOUT, b"\x00\x00\x00" + struct.pack("<I", ms)), plan.ids,
                          "did not echo the communication interruption protection time")
        except BaseException:
            self._bus.shutdown()
            raise

    def _ask(self, data: bytes, ids: list[int], complaint: str) -> dict[int, bytes]:
        import can

        with self._lock:
            for i in ids:
                self._bus.send(can.Message(arbitration_id=command_id(i), data=data, is_extended_id=False))
            got = _collect(self._bus, dict.fromkeys(ids, data[0]), self.plan.reply_timeout)
        missing = [i for i in ids if i not in got]
        if missing:
            raise DriverError(f"RMD {self.plan.channel}: ids {missing} {complaint}")
        return got

    def run(self, ctx: ComponentContext) -> None:
        try:
            ctx.stopping.wait()
        finally:
            with self._lock:
                self._bus.shutdown()

    def status(self, motor: int) -> tuple[int, int]:
        """(torque current iq in 0.01 A, speed in dps) from status 2. Any thread."""
        d = self._ask(frame(STATUS_2), [motor], "did not answer status 2")[motor]
        iq, speed = struct.unpack_from("<hh", d, 2)
        return int(iq), int(speed)

    def torque(self, motor: int, iq: int) -> None:
        """Torque closed loop (0xA1) at ``iq`` (0.01 A); refused unless armed; write, then re-check."""
        if motor not in self.ids:
            raise ValueError(f"RMD {self.plan.channel}: motor {motor} is not one of {self.ids}")
        if not is_armed(self._ctx.robot):
            raise MotionRefused(RejectCode.NOT_ARMED, f"RMD {self.plan.channel} id {motor}: torque refused: "
                                f"robot is not armed")
        self._ask(frame(TORQUE, b"\x00\x00\x00" + struct.pack("<h", iq)), [motor], "did not answer the torque command")
        if not still_armed(self._ctx):
            self._ask(frame(MODES[self.plan.mode]), [motor], "did not echo the disarm command")

    @staticmethod
    def disarm(opts: Mapping[str, Any]) -> Failed | None:
        """0x80 (or 0x81) to every motor, echo and status 2 confirmed, status 1 errors logged.

        Returns:
            None when every motor echoed and reads no torque current (shutdown) or speed 0
            (stop); ``Failed`` naming the silent or still driving motors otherwise.
        """
        return disarm_rmd(opts)
