"""A callback module that is slow to import IN THE GUARDIAN only (its ``__main__`` is
``beambots.guardian``): the robot imports it at once, as it would a module it had
already loaded, and the guardian takes longer than its import bound."""

from __future__ import annotations

import sys
import time
from collections.abc import Mapping
from typing import Any

if "guardian" in (sys.argv[0] if sys.argv else ""):
    time.sleep(8.0)


def disarm(opts: Mapping[str, Any]) -> None:
    """Does nothing: only its import matters."""
