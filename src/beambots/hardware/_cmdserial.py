"""What the command-style serial drivers share (LX-16A, Maestro, RoboClaw, Tic, VESC).

Unlike the register-table servo buses of ``_serialbus``, these devices take one
command per packet and answer only read commands. The pieces every such driver's
stateless disarm needs live here once:

* :func:`open_fresh` opens the port as a disarm must (a fresh handle, the input
  buffer dropped, RS-485 direction control when the opts ask for it), naming the
  port when it cannot;
* :func:`open_for_disarm` is the disarm's first step: the opts checked, the port
  opened with :func:`open_fresh`, each failure a ``Failed`` naming the port and
  saying what was NOT made safe;
* :func:`read_reply` reads until a caller-supplied matcher recognises the reply,
  within a deadline; :func:`read_packet` is the same for a framed protocol, whose
  corrupt packets are named when nothing else arrived;
* :func:`check_budget` is the registration-time check that the disarm's reads fit
  inside the callback's time budget, refusing with the numbers;
* :class:`PortController` is the controller base that checks its options, refuses a
  budget that does not fit, registers the disarm before anything can fail, and owns
  the port (serialised writes, closed when the component stops). Its ``rs485``
  option (checked when the robot class is created) is the serial buses' one: see
  :func:`beambots.hardware._serialbus.open_port`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from typing import Any, ClassVar, Protocol, TypeVar

import serial

from ..errors import Failed
from ..robot._components import ComponentContext, Controller
from ._options import RS485, begin_disarm, check_bool, reject_unknown
from ._serialbus import CorruptPacket, NoReply, check_rs485_definition, direction, open_port

__all__ = ["PORT_ERRORS", "SerialPlan", "open_fresh", "open_for_disarm", "read_reply", "read_packet", "check_budget",
           "PortController"]

T = TypeVar("T")
Item = TypeVar("Item")


class SerialPlan(Protocol):
    """What :func:`open_for_disarm` reads of a driver's checked disarm opts."""

    @property
    def port(self) -> str: ...
    @property
    def baudrate(self) -> int: ...
    @property
    def reply_timeout(self) -> float: ...
    @property
    def rs485(self) -> RS485 | None: ...


SP = TypeVar("SP", bound=SerialPlan)

# What a vanished adapter raises: termios.error is not an OSError (pyserial's flush()
# calls tcdrain), and must still be a named failure.
try:
    import termios
    PORT_ERRORS: tuple[type[BaseException], ...] = (serial.SerialException, OSError, termios.error)
except ImportError:  # pragma: no cover - not on POSIX
    PORT_ERRORS = (serial.SerialException, OSError)


def open_fresh(port: str, baudrate: int, timeout: float, rs485: RS485 | None = None, *,
               what: str | None = None) -> Any:
    """Open ``port`` afresh for a disarm (raises what pyserial raises, or ValueError).

    With ``rs485`` the transceiver's direction follows RTS (a port refusing a demanded
    kernel mode falls back to software control, with a warning: a disarm still tries).
    """
    ser = open_port(port, baudrate, timeout, rs485, what=what or f"port {port}", fallback=True)
    ser.reset_input_buffer()
    return ser


def _open_plan(plan: SerialPlan, what: str) -> Any:
    return open_fresh(plan.port, plan.baudrate, plan.reply_timeout, plan.rs485, what=what)


def open_for_disarm(opts: Any, check_opts: Callable[[Any], SP], name: Callable[[SP], str],
                    undone: str) -> tuple[SP, str, Any] | Failed:
    """Check a serial disarm's opts and open its port afresh (:func:`open_fresh`).

    Every command-style serial disarm starts so (see
    :func:`beambots.hardware._options.begin_disarm`). ``name(plan)`` names the port
    and the ids in every message; ``undone`` says what stays unsafe when the port
    does not open (``"servos NOT unloaded"``): ``"<name>: cannot open port: <error>;
    <undone>"``.

    Returns:
        ``(plan, name, port)``, the caller closing the port; or ``Failed``.
    """
    return begin_disarm(opts, check_opts, name, _open_plan, (serial.SerialException, OSError, ValueError),
                        "port", undone)


def read_reply(ser: Any, match: Callable[[bytearray], T | None], timeout: float, *, what: str) -> T:
    """Read until ``match(buffer)`` returns a result; raise NoReply after ``timeout`` s.

    ``match`` sees every byte received so far and returns None while the reply is
    incomplete; it may drop bytes from the front (garbage, our own echo) and may
    raise (a corrupt reply).
    """
    buf = bytearray()
    deadline = time.monotonic() + timeout
    while True:
        result = match(buf)
        if result is not None:
            return result
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise NoReply(f"{what}: no reply within {timeout:g} s" + (f" (got {bytes(buf).hex(' ')})" if buf else ""))
        ser.timeout = remaining
        buf += ser.read(max(1, ser.in_waiting))


def read_packet(ser: Any, parse: Callable[[bytearray], Item | CorruptPacket | None],
                pick: Callable[[Item], T | None], timeout: float, *, what: str) -> T:
    """Read packets (``parse`` takes one off the front of the buffer) until ``pick`` accepts one.

    ``pick`` returns None for a packet that is not the reply (another id's, our own
    request echoed by a one-wire adapter). Corrupt packets are passed over; when the
    deadline passes and corrupt packets were all that came, the last one is raised
    instead of NoReply: the device answered, the line garbled it.

    Raises:
        NoReply: nothing acceptable within ``timeout`` s.
        CorruptPacket: only corrupt packets within ``timeout`` s.
    """
    corrupt: list[CorruptPacket] = []

    def match(buf: bytearray) -> T | None:
        while (item := parse(buf)) is not None:
            if isinstance(item, CorruptPacket):
                corrupt.append(item)
            elif (result := pick(item)) is not None:
                return result
        return None

    try:
        return read_reply(ser, match, timeout, what=what)
    except NoReply:
        if corrupt:
            raise corrupt[-1] from None
        raise


def check_budget(where: str, reads: int, reply_timeout: float, budget: float, callback_timeout: float) -> None:
    """Refuse a disarm whose ``reads`` read-backs cannot fit the callback's deadline.

    Raises:
        ValueError: ``reads * reply_timeout > budget``, or ``budget`` not shorter than
            the robot's ``disarm_timeout`` (the callback's own deadline); with the numbers.
    """
    if reads * reply_timeout > budget:
        raise ValueError(f"{where}: {reads} read-backs x reply_timeout {reply_timeout:g} s = "
                         f"{reads * reply_timeout:g} s does not fit the disarm budget {budget:g} s; "
                         f"lower reply_timeout or split the bus")
    if budget >= callback_timeout:
        raise ValueError(f"{where}: budget {budget:g} s must be shorter than the robot's "
                         f"disarm_timeout {callback_timeout:g} s (the callback's own deadline)")


class PortController(Controller):
    """Base of a controller that owns one serial port and registers one stateless disarm.

    Subclasses set ``_OPTIONS`` (their option names, including ``_CHECK_KEY``, the flag
    that turns the start-time check of the device off) and call :meth:`_begin` first
    in ``start``.
    """

    _OPTIONS: ClassVar[frozenset[str]]
    _CHECK_KEY: ClassVar[str] = "check"

    @classmethod
    def check_definition(cls, options: Mapping[str, Any], settings: Any, where: str) -> None:
        """Refuse a bad ``rs485`` option when the robot class is created."""
        check_rs485_definition(options, where)

    def _begin(self, ctx: ComponentContext, check_opts: Callable[[Any, str], Any],
               reads: Callable[[Any], int], *, own: tuple[str, ...] = ()) -> tuple[Any, bool]:
        """Check the options, refuse a read-back that cannot fit, register, open the port.

        ``check_opts(opts, where)`` is the driver's disarm-opts check (its plan has
        ``port``, ``baudrate``, ``reply_timeout``, ``budget``, ``rs485`` and ``opts()``);
        ``reads(plan)`` the number of read-backs its disarm makes. The budget defaults
        to 80% of the robot's ``disarm_timeout``. Returns (plan, whether to check the
        device now). ``own`` names options the subclass reads itself (not disarm opts).
        """
        o = {k: v for k, v in ctx.options.items() if k not in own}
        where = f"{type(self).__name__} {'/'.join(ctx.path)}"
        reject_unknown(ctx.options, self._OPTIONS, where)
        callback_timeout = float(ctx.robot.settings.disarm_timeout)
        check = check_bool(self._CHECK_KEY, o.pop(self._CHECK_KEY, True), where)
        o.setdefault("budget", 0.8 * callback_timeout)
        plan = check_opts({k: v for k, v in o.items() if v is not None}, where)
        check_budget(where, reads(plan), plan.reply_timeout, plan.budget, callback_timeout)
        self._ctx = ctx
        self._lock = threading.Lock()
        # Registered before anything that can fail: the disarm needs nothing read from the device.
        ctx.register_disarm(plan.opts())
        self._ser = open_port(plan.port, plan.baudrate, plan.reply_timeout, plan.rs485,
                              what=f"{where} on {plan.port}", announce=True)
        self.direction = direction(self._ser)   # "kernel" / "software" / None (rs485 off)
        return plan, check

    def run(self, ctx: ComponentContext) -> None:
        """Hold the port open until the component stops, then close it (component thread)."""
        try:
            ctx.stopping.wait()
        finally:
            with self._lock:
                self._ser.close()

    def _write(self, data: bytes) -> None:
        with self._lock:
            self._ser.write(data)
            self._ser.flush()
