"""Every test gets its own private runtime folder.

Robots open a real operator socket when they start (``beambots status`` finds it there).
Without this, tests would open theirs in the user's own runtime folder, beside the
sockets of robots the user is running, and a test run could be seen by (or see) them.
The folder is short-named under /tmp: a Unix socket path must fit in 108 bytes.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

_LEFT: list[str] = []


def _in_use(folder: str) -> bool:
    # A robot that outlived its test keeps this process's operator server (and its
    # socket) in the folder; the server goes when the last robot stops.
    from beambots import operator

    sock = operator.server_socket()
    return sock is not None and Path(sock).parent == Path(folder)


@pytest.fixture(autouse=True)
def _private_runtime_dir(monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    folder = tempfile.mkdtemp(prefix="bb-rt-")
    os.chmod(folder, 0o700)
    monkeypatch.setenv("BEAMBOTS_RUNTIME_DIR", folder)
    yield folder
    if _in_use(folder):
        _LEFT.append(folder)
    else:
        shutil.rmtree(folder, ignore_errors=True)


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    for folder in _LEFT:
        shutil.rmtree(folder, ignore_errors=True)
