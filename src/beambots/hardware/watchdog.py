"""The watchdog heartbeat: the reference's second layer ("Hardware watchdog").

An external microcontroller sits between the actuator power supply and the
actuators. :class:`Heartbeat` sends it a pulse byte every ``period`` seconds while
the robot is armed and stops when it is not; the microcontroller cuts power when
pulses stop for longer than its window, which covers every case where our Python
cannot run at all (crash, hang, GIL stall, OOM kill).

Dual-channel enable ("Both software command AND heartbeat required"): the enable
line (RTS or DTR of the same adapter) is asserted only while the robot is armed AND
the heartbeat is healthy. The same information also goes on the wire as one byte
(``ENABLE``/``DISABLE``), so a microcontroller that only has a UART, and the pty
simulator in ``beambots.testing``, can see it; the line stays the authority for
wiring that uses it.

Wire protocol (bytes from us to the microcontroller)::

    PULSE   = b"H"   heartbeat, every period while armed
    ENABLE  = b"E"   enable asserted (sent when the line is raised)
    DISABLE = b"D"   enable dropped (sent when the line is dropped)

Enable is dropped FIRST on disarm, by three paths, whichever comes first:

1. the transition subscriber: when the robot's pub/sub delivers a transition out of
   ``armed`` (``subscribe_callback`` on ``("state_machine",)``), the enable is
   dropped on the heartbeat's own port, on the publishing thread;
2. the registered disarm callback, :meth:`Heartbeat.disarm`: it starts together with
   every other disarm callback (they all start at once) and its first and only job
   is to open the port afresh with RTS/DTR low, drop the line and send ``DISABLE``;
   so the enable is dropped within one port-open of the disarm starting, before any
   slower callback (a servo bus read-back) finishes, and even when the heartbeat's
   thread is dead;
3. the heartbeat's next tick, which sees the robot is not armed.

The guarantee we document and test is (2): the enable is dropped while the other
callbacks of the same disarm are still running. (1) depends on the pub/sub
delivering synchronously and is a bonus.

Polarity (``enable_active``, required with an enable line): a USB-UART's modem
outputs are active-LOW at TTL level. "Asserted" (pyserial ``rts = True``) is the
pin at 0 V; deasserted, a closed port, an unplugged adapter and a dead process all
leave the pin HIGH. So the only safe wiring is LOW = enable, with a pull-up at the
microcontroller's input (so a cut wire reads high too): then every way this
process can stop leaves the actuators disabled. ``enable_active="low"`` says you
wired it so; ``"high"`` is refused, because that wiring is enabled exactly when
the robot process is gone. The heartbeat's dead state (no pulses, line high) is
thus the safe one on both channels.

Linux asserts RTS and DTR when a serial port is opened; we deassert them before
``open`` returns, but a glitch of microseconds is possible on some adapters. That
is why the enable alone never powers the actuators: the microcontroller must also
see fresh pulses.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import serial

from ..errors import Failed
from ..robot._components import ComponentContext, Controller
from ._motion import is_armed, leaves_armed
from ._options import check_baudrate, check_port, check_seconds, reject_unknown

__all__ = ["PULSE", "ENABLE", "DISABLE", "ENABLE_LINES", "ENABLE_ACTIVE", "Heartbeat", "open_port_lines_low"]

PULSE = b"H"
ENABLE = b"E"
DISABLE = b"D"
ENABLE_LINES = ("rts", "dtr")
ENABLE_ACTIVE = ("low",)   # the pin level that enables; see "Polarity" above


def open_port_lines_low(port: str, baudrate: int, timeout: float | None = 0.1) -> Any:
    """Open ``port`` with RTS and DTR deasserted (pins HIGH, the disabled level) from the start.

    pyserial asserts both on open by default; "low" here is the logical state.
    """
    ser = serial.serial_for_url(port, baudrate=baudrate, timeout=timeout, write_timeout=1.0,
                                do_not_open=True)
    ser.rts = False
    ser.dtr = False
    ser.open()
    return ser


def _check(opts: Mapping[str, Any], where: str) -> tuple[str, int, str | None]:
    port = check_port(opts.get("port"), where)
    baud = check_baudrate(opts.get("baudrate", 115200), where)
    if "enable_line" not in opts:
        raise ValueError(f"{where}: enable_line is required: 'rts' or 'dtr' (with enable_active='low'), "
                         f"or None for the E/D bytes only")
    line = opts["enable_line"]
    if line is not None and line not in ENABLE_LINES:
        raise ValueError(f"{where}: enable_line must be 'rts', 'dtr' or None, got {line!r}")
    active = opts.get("enable_active")
    if line is not None and active != "low":
        if active == "high":
            raise ValueError(f"{where}: enable_active='high' is refused: a USB-UART {line.upper()} pin sits "
                             f"HIGH whenever the port is closed or this process is dead, so HIGH = enable "
                             f"would enable the actuators exactly then; wire LOW = enable with a pull-up at "
                             f"the microcontroller and set enable_active='low'")
        raise ValueError(f"{where}: enable_active is required with enable_line={line!r}: the pin level that "
                         f"enables, and it must be 'low' (LOW = enable, pull-up at the microcontroller); "
                         f"got {active!r}")
    if line is None and active is not None:
        raise ValueError(f"{where}: enable_active={active!r} given without an enable_line")
    return port, baud, line


class Heartbeat(Controller):
    """Pulses a serial port while armed; drives the dual-channel enable line.

    ``Controller("watchdog", Heartbeat, port="/dev/ttyACM0", period=0.05)``.

    Options:
        port: device path or pyserial URL of the watchdog microcontroller.
        baudrate: default 115200.
        period: seconds between pulses (default 0.05).
        window: the heartbeat's own health window (default 3 * period): if two pulses
            are further apart than this (the loop stalled), the heartbeat is unhealthy,
            the enable is dropped and stays dropped until the robot is next armed, and
            a HardwareError is reported. Keep it at or below the microcontroller's window.
        enable_line: required: ``"rts"``, ``"dtr"`` or None (the E/D bytes only).
        enable_active: required with an enable line: ``"low"`` (LOW = enable; see
            "Polarity" in the module docstring; ``"high"`` is refused).
        clock: monotonic clock for the health check (tests pass a ManualClock).

    Runs :meth:`tick` from ``run`` on its own thread every ``period``.
    """

    _OPTIONS: ClassVar[frozenset[str]] = frozenset({"port", "baudrate", "period", "window", "enable_line",
                                                    "enable_active", "clock"})

    def start(self, ctx: ComponentContext) -> None:
        """Open the port with the enable low, register the disarm, subscribe to transitions."""
        o = ctx.options
        where = f"Heartbeat {'/'.join(ctx.path)}"
        reject_unknown(o, self._OPTIONS, where)
        self.port, self.baudrate, self.enable_line = _check(o, where)
        period = o.get("period", 0.05)
        window = o.get("window", 3 * period if isinstance(period, (int, float)) else None)
        for name, v in (("period", period), ("window", window)):
            check_seconds(name, v, where)
        if window < period:
            raise ValueError(f"{where}: window {window} s is shorter than the period {period} s")
        self.period, self.window = float(period), float(window)
        self.clock: Callable[[], float] = o.get("clock", time.monotonic)
        self._ctx = ctx
        self._lock = threading.Lock()
        self.enabled = False
        self.healthy = False
        self.pulses = 0
        self._last_pulse: float | None = None
        self._stalled = False
        self._ser = open_port_lines_low(self.port, self.baudrate)
        reg: dict[str, Any] = {"port": self.port, "baudrate": self.baudrate, "enable_line": self.enable_line}
        if self.enable_line is not None:
            reg["enable_active"] = "low"
        ctx.register_disarm(reg)
        pubsub = getattr(ctx.robot, "pubsub", None)
        if pubsub is not None and hasattr(pubsub, "subscribe_callback"):
            pubsub.subscribe_callback(("state_machine",), self._on_message)

    def run(self, ctx: ComponentContext) -> None:
        """Tick every period until stopping; drop the enable and close on the way out."""
        try:
            while not ctx.stopping.is_set():
                self.tick()
                ctx.stopping.wait(self.period)
        finally:
            with self._lock:
                self._set_enable(False)
                self._ser.close()

    def tick(self) -> None:
        """One heartbeat step (the component thread; tests call it directly).

        Armed: send a pulse, judge health, and assert the enable iff armed and healthy.
        Not armed: no pulse, enable dropped, health history forgotten.
        """
        with self._lock:
            now = self.clock()
            if not is_armed(self._ctx.robot):
                self._last_pulse = None
                self._stalled = False
                self.healthy = False
                self._set_enable(False)
                return
            stalled_now = self._last_pulse is not None and now - self._last_pulse > self.window
            try:
                self._ser.write(PULSE)
                self._ser.flush()
                wrote = True
            except (serial.SerialException, OSError):
                wrote = False
            if wrote:
                self.pulses += 1
                self._last_pulse = now
            if stalled_now and not self._stalled:
                self._stalled = True
                self._ctx.report_error(f"heartbeat on {self.port} stalled: pulses more than "
                                       f"{self.window:g} s apart; enable dropped until re-armed")
            self.healthy = wrote and not self._stalled
            self._set_enable(self.healthy)
            # Write, then re-check (beambots.hardware._motion): a disarm that began while
            # we raised the line must not find it raised after its own drop.
            if self.enabled and not is_armed(self._ctx.robot):
                self._set_enable(False)

    def _on_message(self, message: Any) -> None:
        # Transition subscriber (path 1 in the module docstring); runs on whatever
        # thread the pub/sub delivers on.
        if leaves_armed(message):
            with self._lock:
                if not self._ser.is_open:
                    return
                self._set_enable(False)

    def _set_enable(self, on: bool) -> None:
        # Caller holds self._lock.
        if on == self.enabled:
            return
        try:
            if self.enable_line is not None:
                setattr(self._ser, self.enable_line, on)
            self._ser.write(ENABLE if on else DISABLE)
            self._ser.flush()
            self.enabled = on
        except (serial.SerialException, OSError) as exc:
            # Could not raise it: it counts as low. Could not drop it: say so; the disarm
            # callback drops it on a fresh port and the pulses have stopped, so the
            # microcontroller's window cuts power anyway.
            if not on:
                self._ctx.report_error(f"heartbeat {self.port}: could not drop the enable line: {exc}")

    @staticmethod
    def disarm(opts: Mapping[str, Any]) -> Failed | None:
        """Deassert the enable line (pin HIGH: disabled) on a freshly opened port and send DISABLE.

        Args:
            opts: ``{"port": path or URL, "baudrate": int, "enable_line": "rts" | "dtr" | None,
                "enable_active": "low"}`` (enable_active with a line only).

        Returns:
            None, or ``Failed`` naming the port when it cannot be opened or written.
            The pulses stop by themselves: the heartbeat only pulses while armed.
        """
        try:
            port, baud, line = _check(opts, "Heartbeat disarm")
        except ValueError as exc:
            return Failed(str(exc))
        try:
            ser = open_port_lines_low(port, baud)
        except (serial.SerialException, OSError, ValueError) as exc:
            return Failed(f"heartbeat {port}: cannot open port to drop the enable line: {exc}")
        try:
            with ser:
                if line is not None:
                    setattr(ser, line, False)
                ser.write(DISABLE)
                ser.flush()
        except (serial.SerialException, OSError) as exc:
            return Failed(f"heartbeat {port}: could not drop the enable line: {exc}")
        return None
