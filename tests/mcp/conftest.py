"""Fixtures: real robot processes, shared with the console tests."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "console"))

from robots import env, runtime, spawn  # noqa: E402, F401 (fixtures)
