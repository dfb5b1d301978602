"""What the CAN drivers share (``can``, ``cia402``, ``myactuator``).

Their options are checked in ``_options`` (:func:`~beambots.hardware._options.check_can_interface`
reads ``interface``, ``channel`` and an optional ``bitrate``); what they do with the
checked interface lives here once:

* :func:`can_bus_kwargs` turns it into python-can's (and canopen's) keyword arguments,
  which are also the interface's part of the registered disarm opts;
* :func:`open_can_for_disarm` is a CAN disarm's first step: the opts checked, the
  interface opened afresh, each failure a ``Failed`` naming the interface and saying
  what was NOT made safe.

python-can is an optional dependency (``beambots[can]``): nothing here imports it at
module level.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

from ..errors import Failed
from ._options import begin_disarm

__all__ = ["can_bus_kwargs", "open_can_for_disarm"]

P = TypeVar("P")
H = TypeVar("H")


def can_bus_kwargs(interface: str, channel: str, bitrate: int | None) -> dict[str, Any]:
    """The keyword arguments of ``can.Bus`` (and canopen's ``connect``) for a checked interface.

    Also the interface's part of a CAN driver's registered disarm opts (the same three
    keys ``_options.check_can_interface`` reads back). ``bitrate`` is passed only when given:
    an interface that sets its own rate (a socketcan link configured by ``ip link``,
    ``virtual``) is left to it.
    """
    kwargs: dict[str, Any] = {"interface": interface, "channel": channel}
    if bitrate is not None:
        kwargs["bitrate"] = bitrate
    return kwargs


def open_can_for_disarm(opts: Any, check: Callable[[Any], P], name: Callable[[P], str], open_bus: Callable[[P], H],
                        undone: str) -> tuple[P, str, H] | Failed:
    """Check a CAN disarm's opts and open its interface afresh (``_options.begin_disarm``).

    ``open_bus(plan)`` opens the interface (``can.Bus``, a canopen network); an
    interface python-can does not know, a missing device or a missing optional
    dependency give ``"<name>: cannot open the interface: <error>; <undone>"``
    (``undone``: ``"NO motor disarmed"``).

    Returns:
        ``(plan, name, bus)``, the caller shutting the bus down; or ``Failed``.
    """
    import can  # the optional dependency (beambots[can]): imported by the disarm that needs it

    return begin_disarm(opts, check, name, lambda plan, _what: open_bus(plan),
                        (can.CanError, OSError, ValueError, ImportError), "the interface", undone)
