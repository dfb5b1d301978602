"""Option checks every driver shares: unknown keys, ports, baud rates, durations.

Each driver checks its options twice: once in ``start`` (the definition's options,
on the component thread) and once in its stateless ``disarm(opts)`` (the registered
opts, possibly in the guardian process). Both say what is wrong in the same words,
so the words live here once. Every check raises ValueError whose message begins
with ``where`` (e.g. ``"EStop base/estop"``, ``"dynamixel disarm opts"``) and names
the offending value and the expected form (STYLE: "Unknown options are rejected
with the expected form in the message").
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

__all__ = ["reject_unknown", "check_port", "check_baudrate", "check_seconds", "check_bool", "check_int",
           "check_positive"]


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
