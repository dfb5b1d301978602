"""E-stop input: a line of a serial adapter that disarms the robot when it opens.

Wire the e-stop's normally-closed contact between an output line and an input line
of a USB serial adapter (e.g. RTS -> CTS, or DTR -> DSR/CD): pressed or cut cable
opens the circuit, the input goes low, and :class:`EStop` calls
``ctx.robot.emergency_disarm(cause="estop")`` at once. Fail-safe by construction:
a broken wire, an unplugged adapter or a read error all count as "open".

This is the software echo of the physical e-stop (reference, layer 1): the button
must ALSO cut actuator power directly; this component makes the software state
agree (disarmed, with cause ``estop``) and runs the disarm callbacks.

Line readers are pluggable (option ``line``):

* ``"cts"``, ``"dsr"``, ``"cd"``: :class:`ModemLineReader`, pyserial's modem-status
  getters on the real adapter;
* ``"bytes"``: :class:`ByteReader` for an e-stop box with a microcontroller that reports
  its contact over the wire, ``b"C"`` (closed) / ``b"O"`` (open), at least once per
  ``window`` seconds; silence longer than the window counts as open. The pty
  simulator (``beambots.testing.SimulatedEStop``) speaks this protocol.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, ClassVar, Protocol

import serial

from ..robot._components import ComponentContext, Sensor
from ._motion import is_armed
from ._options import check_port, check_seconds, reject_unknown

__all__ = ["CLOSED", "OPEN", "LINES", "LineReader", "ModemLineReader", "ByteReader", "EStop"]

CLOSED = b"C"   # e-stop box: contact closed (not pressed)
OPEN = b"O"     # e-stop box: contact open (pressed)
LINES = ("cts", "dsr", "cd", "bytes")


class LineReader(Protocol):
    """What EStop asks every poll: is the e-stop circuit closed (safe to stay armed)?"""

    def closed(self) -> bool: ...


class ModemLineReader:
    """Reads one modem-status input (``cts``, ``dsr`` or ``cd``) of a pyserial port."""

    def __init__(self, ser: Any, line: str) -> None:
        if line not in ("cts", "dsr", "cd"):
            raise ValueError(f"modem line {line!r} must be 'cts', 'dsr' or 'cd'")
        self._ser = ser
        self.line = line

    def closed(self) -> bool:
        try:
            return bool(getattr(self._ser, self.line))
        except (serial.SerialException, OSError):
            return False   # cannot read the line: treat as open (fail-safe)


class ByteReader:
    """Reads ``C``/``O`` reports from an e-stop box; stale (no report within ``window``) is open."""

    def __init__(self, ser: Any, window: float, clock: Callable[[], float] = time.monotonic) -> None:
        self._ser = ser
        self.window = window
        self._clock = clock
        self._state = False          # open until the box first says closed
        self._last: float | None = None

    def closed(self) -> bool:
        try:
            data = self._ser.read(self._ser.in_waiting or 1)
        except (serial.SerialException, OSError):
            return False
        now = self._clock()
        for b in data:
            if b == CLOSED[0]:
                self._state, self._last = True, now
            elif b == OPEN[0]:
                self._state, self._last = False, now
        if self._last is None or now - self._last > self.window:
            return False
        return self._state


class EStop(Sensor):
    """Disarms the robot (cause ``estop``) the moment its input line opens.

    ``Sensor("estop", EStop, port="/dev/ttyUSB1", line="cts")``.

    Options:
        port: device path or pyserial URL.
        line: ``"cts"`` (default), ``"dsr"``, ``"cd"`` or ``"bytes"`` (see module docstring).
        poll: seconds between line reads (default 0.01).
        window: for ``"bytes"``, seconds of silence that count as open (default 0.5).
        baudrate: default 9600.
        drive: for a modem line, which output to raise as the loop's source
            (``"rts"``, ``"dtr"`` or None; default: ``"rts"`` for cts, ``"dtr"`` otherwise).
        reader: a factory ``reader(ser) -> LineReader`` replacing the built-in readers.

    While the line is open the robot cannot stay armed: every poll that finds it open
    while the robot is armed calls ``emergency_disarm`` (once per armed episode, since
    the state leaves ``armed`` at once). ``is_closed`` holds the last reading.
    """

    _OPTIONS: ClassVar[frozenset[str]] = frozenset({"port", "line", "poll", "window", "baudrate", "drive", "reader"})

    def start(self, ctx: ComponentContext) -> None:
        """Open the port and build the line reader (component thread)."""
        o = ctx.options
        where = f"EStop {'/'.join(ctx.path)}"
        reject_unknown(o, self._OPTIONS, where)
        self.port = check_port(o.get("port"), where)
        self.line = o.get("line", "cts")
        if self.line not in LINES:
            raise ValueError(f"{where}: line {self.line!r} must be one of {', '.join(LINES)}")
        for name, default in (("poll", 0.01), ("window", 0.5)):
            setattr(self, name, check_seconds(name, o.get(name, default), where))
        self._ctx = ctx
        self._ser = serial.serial_for_url(self.port, baudrate=o.get("baudrate", 9600), timeout=0)
        if self.line in ("cts", "dsr", "cd"):
            drive = o.get("drive", "rts" if self.line == "cts" else "dtr")
            if drive is not None:
                setattr(self._ser, drive, True)   # the source end of the contact loop
        factory = o.get("reader")
        if factory is not None:
            self.reader: LineReader = factory(self._ser)
        elif self.line == "bytes":
            self.reader = ByteReader(self._ser, self.window)
        else:
            self.reader = ModemLineReader(self._ser, self.line)
        self.is_closed = self.reader.closed()
        self.trips = 0

    def run(self, ctx: ComponentContext) -> None:
        """Poll the line until stopping (component thread)."""
        try:
            while not ctx.stopping.is_set():
                self.poll_once()
                ctx.stopping.wait(self.poll)
        finally:
            self._ser.close()

    def poll_once(self) -> bool:
        """Read the line once; disarm if it is open while armed. Returns the reading."""
        closed = self.reader.closed()
        self.is_closed = closed
        if not closed and is_armed(self._ctx.robot):
            self.trips += 1
            self._ctx.robot.emergency_disarm(
                cause="estop", reason=f"e-stop {self.line} on {self.port} opened")
        return closed
