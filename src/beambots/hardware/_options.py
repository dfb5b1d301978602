"""Option checks every driver shares: unknown keys, ports, baud rates, durations.

Each driver checks its options twice: once in ``start`` (the definition's options,
on the component thread) and once in its stateless ``disarm(opts)`` (the registered
opts, possibly in the guardian process). Both say what is wrong in the same words,
so the words live here once. Every check raises ValueError whose message begins
with ``where`` (e.g. ``"EStop base/estop"``, ``"dynamixel disarm opts"``) and names
the offending value and the expected form (STYLE: "Unknown options are rejected
with the expected form in the message").

:func:`begin_disarm` is the first step of every driver's stateless disarm: the
opts checked as above, then the device opened afresh, each failure returned as
the ``Failed`` the executor reports (the serial drivers begin with
``_cmdserial.open_for_disarm``, the CAN drivers with ``_canbus.open_can_for_disarm``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, TypeVar

from ..errors import Failed

__all__ = ["reject_unknown", "check_port", "check_baudrate", "check_seconds", "check_bool", "check_int",
           "check_positive", "check_id_list", "check_can_interface", "RS485", "check_rs485", "rs485_opts",
           "begin_disarm"]

P = TypeVar("P")
H = TypeVar("H")


def reject_unknown(given: Iterable[str], expected: Iterable[str], where: str, *,
                   what: str = "option(s)") -> None:
    """Raise ValueError if ``given`` holds a key outside ``expected``.

    Args:
        given: the keys passed (a mapping iterates its keys).
        expected: the keys allowed. The message lists a set sorted, a sequence in
            its own order (disarm opts list their keys in the documented order).
        where: who is checking, the start of the message.
        what: the noun for the keys: ``"option(s)"`` for component options,
            ``"key(s)"`` for disarm opts.

    Raises:
        ValueError: ``"<where>: unknown <what> [<sorted unknown>] (expected a, b, c)"``.
    """
    listed = sorted(expected) if isinstance(expected, (set, frozenset)) else list(expected)
    unknown = set(given) - set(listed)
    if unknown:
        raise ValueError(f"{where}: unknown {what} {sorted(unknown)} (expected {', '.join(listed)})")


def check_port(port: Any, where: str) -> str:
    """A serial port: a non-empty device path or pyserial URL (``loop://``, a pty)."""
    if not isinstance(port, str) or not port:
        raise ValueError(f"{where}: port must be a device path or pyserial URL, got {port!r}")
    return port


def check_baudrate(baud: Any, where: str) -> int:
    """A baud rate: a positive int (a bool is not one)."""
    if isinstance(baud, bool) or not isinstance(baud, int) or baud <= 0:
        raise ValueError(f"{where}: baudrate must be a positive int, got {baud!r}")
    return baud


def check_seconds(name: str, value: Any, where: str) -> float:
    """A duration named ``name``: a finite positive number of seconds, returned as float."""
    return check_positive(name, value, where, unit=" of seconds")


def check_bool(name: str, value: Any, where: str) -> bool:
    """A flag: True or False only (a config file's ``"false"`` is a string, and truthy)."""
    if not isinstance(value, bool):
        raise ValueError(f"{where}: {name} must be True or False, got {value!r}")
    return value


def check_int(name: str, value: Any, where: str, *, positive: bool = False) -> int:
    """A whole number (a bool or a float is not one); ``positive`` also refuses <= 0."""
    if isinstance(value, bool) or not isinstance(value, int) or (positive and value <= 0):
        raise ValueError(f"{where}: {name} must be {'a positive int' if positive else 'an int'}, got {value!r}")
    return value


def check_positive(name: str, value: Any, where: str, *, unit: str = "") -> float:
    """A finite positive number (microseconds, radians; ``unit`` words the message), as float."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (0 < value < math.inf):
        raise ValueError(f"{where}: {name} must be a positive number{unit}, got {value!r}")
    return float(value)


def check_id_list(value: Any, where: str, *, key: str, item: str, lo: int, hi: int, listed: str | None = None,
                  plural: str | None = None, span: str | None = None) -> list[int]:
    """A non-empty list of unique ints in ``lo..hi`` (servo ids, channels, node ids...).

    ``key`` is the option's name, ``item`` one entry's noun (``"servo id"``), ``listed``
    the list's noun in the first message (default ``plural``), ``plural`` the entries'
    (default ``item + "s"``), ``span`` the range as written (default ``"lo..hi"``).
    """
    plural = plural or f"{item}s"
    if not isinstance(value, Sequence) or isinstance(value, (str, bytes)) or not value:
        raise ValueError(f"{where}: {key} must be a non-empty list of {listed or plural}, got {value!r}")
    for i in value:
        if isinstance(i, bool) or not isinstance(i, int) or not lo <= i <= hi:
            raise ValueError(f"{where}: {item} {i!r} must be an int in {span or f'{lo}..{hi}'}")
    if len(set(value)) != len(value):
        raise ValueError(f"{where}: duplicate {plural} in {list(value)}")
    return list(value)


def check_can_interface(opts: Mapping[str, Any], where: str) -> tuple[str, str, int | None]:
    """``interface``, ``channel`` (python-can names) and an optional positive ``bitrate``."""
    for key in ("interface", "channel"):
        v = opts.get(key)
        if not isinstance(v, str) or not v:
            raise ValueError(f"{where}: {key} must be a python-can {key} name (e.g. 'socketcan', 'can0'), got {v!r}")
    bitrate = opts.get("bitrate")
    if bitrate is not None and (isinstance(bitrate, bool) or not isinstance(bitrate, int) or bitrate <= 0):
        raise ValueError(f"{where}: bitrate must be a positive int, got {bitrate!r}")
    return opts["interface"], opts["channel"], bitrate


RS485_MODES = ("auto", "kernel", "software")
RS485_KEYS = ("rts_level_for_tx", "rts_level_for_rx", "delay_before_tx", "delay_before_rx", "mode")
MAX_RS485_DELAY = 0.1   # s: Linux clamps its RTS delays to 100 ms; a longer turnaround is a mistake


@dataclass(frozen=True)
class RS485:
    """Half-duplex RS-485 direction control on RTS (a transceiver's DE and /RE wired to RTS).

    The names are pyserial's (``serial.rs485.RS485Settings``): ``rts_level_for_tx`` is
    the RTS state, as pyserial's ``rts`` property sets it (True: asserted, 0 V on a TTL
    adapter's RTS pin), that puts the transceiver in transmit; receive is the other
    level (``rts_level_for_rx`` may be given, and must be that). ``delay_before_tx``:
    seconds between RTS switching to transmit and the first byte; ``delay_before_rx``:
    seconds between the last byte and RTS switching back (0..0.1 s each; the kernel
    counts whole milliseconds). ``mode``: ``"auto"`` (the kernel's TIOCSRS485 when the
    port has it, else pyserial toggling RTS around each write), ``"kernel"`` (refuse a
    port without it) or ``"software"``. See "RS-485 half-duplex on a home-made adapter"
    in docs/hardware.md.
    """

    rts_level_for_tx: bool = True
    rts_level_for_rx: bool | None = None   # None: the opposite of rts_level_for_tx
    delay_before_tx: float = 0.0
    delay_before_rx: float = 0.0
    mode: str = "auto"

    def __post_init__(self) -> None:
        # A bad field is refused where the value is written, naming it; delays become floats.
        for name, v in _rs485_fields(asdict(self), "RS485(...)").items():
            object.__setattr__(self, name, v)

    def opts(self) -> dict[str, Any]:
        """The JSON form registered with the disarm (and accepted back by :func:`check_rs485`)."""
        return asdict(self)


def check_rs485(value: Any, where: str, *, port: Any = None) -> RS485 | None:
    """The ``rs485`` option: None or False (off), True (the defaults), an :class:`RS485` or its mapping form.

    ``port``, when given, must be a local serial device: RTS of a pyserial URL
    (``socket://``, ``rfc2217://``) is not a transceiver's direction pin.

    Raises:
        ValueError: naming the key and the value (``"<where>: rs485 mode 'fast' must be
            one of auto, kernel, software"``).
    """
    if value is None or value is False:
        return None
    if value is True:
        settings = RS485()
    elif isinstance(value, RS485):
        settings = value
    elif isinstance(value, Mapping):
        settings = RS485(**_rs485_fields(value, where))
    else:
        raise ValueError(f"{where}: rs485 must be True, an RS485(...) or a mapping with keys "
                         f"{', '.join(RS485_KEYS)}; got {value!r}")
    if isinstance(port, str) and "://" in port:
        raise ValueError(f"{where}: rs485 needs a local serial device for its RTS line, got the URL {port!r}")
    return settings


def _rs485_fields(value: Mapping[str, Any], where: str) -> dict[str, Any]:
    reject_unknown(value, RS485_KEYS, f"{where}: rs485", what="key(s)")
    tx = value.get("rts_level_for_tx", True)
    if not isinstance(tx, bool):
        raise ValueError(f"{where}: rs485 rts_level_for_tx must be True (RTS asserted while transmitting) "
                         f"or False (released), got {tx!r}")
    rx = value.get("rts_level_for_rx")
    rx = not tx if rx is None else rx
    if not isinstance(rx, bool) or rx == tx:
        raise ValueError(f"{where}: rs485 rts_level_for_rx must be {not tx} (the opposite of rts_level_for_tx "
                         f"{tx}: the transceiver could never switch), got {rx!r}")
    out: dict[str, Any] = {"rts_level_for_tx": tx, "rts_level_for_rx": rx}
    for key in ("delay_before_tx", "delay_before_rx"):
        d = value.get(key, 0.0)
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not 0 <= d <= MAX_RS485_DELAY:
            raise ValueError(f"{where}: rs485 {key} must be a number of seconds in 0..{MAX_RS485_DELAY:g}, "
                             f"got {d!r}")
        out[key] = float(d)
    mode = value.get("mode", "auto")
    if mode not in RS485_MODES:
        raise ValueError(f"{where}: rs485 mode {mode!r} must be one of {', '.join(RS485_MODES)}")
    out["mode"] = mode
    return out


def rs485_opts(settings: RS485 | None) -> dict[str, Any]:
    """``{"rs485": ...}`` for a plan's JSON opts, or nothing when it is off (the opts stay as before)."""
    return {} if settings is None else {"rs485": settings.opts()}


def begin_disarm(opts: Any, check: Callable[[Any], P], name: Callable[[P], str], open_device: Callable[[P, str], H],
                 errors: tuple[type[BaseException], ...], device: str, undone: str) -> tuple[P, str, H] | Failed:
    """The preamble every stateless disarm shares: check the opts, then open the device afresh.

    A disarm runs on an executor thread or in the guardian and must return, not raise,
    when it cannot even start, so both failures come back as the ``Failed`` the robot
    reports: a bad opt as the check's own message, a device that does not open as
    ``"<name>: cannot open <device>: <error>; <undone>"`` (``undone`` says what was NOT
    made safe, e.g. ``"servos NOT unloaded"``).

    Args:
        opts: the registered disarm opts, unchecked.
        check: the driver's opts check (raises ValueError naming the bad key).
        name: the checked plan's name in every message (the port and the ids).
        open_device: opens the plan's device; gets the plan and its name.
        errors: what ``open_device`` raises for a device that is not there.
        device: the device's noun in the message (``"port"``, ``"the interface"``).
        undone: what stays unsafe when the device does not open.

    Returns:
        ``(plan, name, handle)``, the caller owning the handle; or ``Failed``.
    """
    try:
        plan = check(opts)
    except ValueError as exc:
        return Failed(str(exc))
    what = name(plan)
    try:
        handle = open_device(plan, what)
    except errors as exc:
        return Failed(f"{what}: cannot open {device}: {exc}; {undone}")
    return plan, what, handle

