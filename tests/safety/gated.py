"""A disarm callback the guardian can import: says it started, then waits at a FIFO."""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any


def held(opts: Mapping[str, Any]) -> None:
    """Write ``started`` to ``opts["started"]``, then block until ``opts["gate"]`` is written."""
    fd = os.open(opts["started"], os.O_WRONLY | os.O_NONBLOCK)
    try:
        os.write(fd, b"started\n")
    finally:
        os.close(fd)
    with open(opts["gate"]) as gate:  # blocks until the test opens the write end
        gate.read()
