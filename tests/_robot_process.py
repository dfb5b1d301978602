"""What the suites that run real robot processes share (console, MCP, operator, security).

Each suite has its own robot script (``tests/console/robot_proc.py``,
``tests/operator/robot_process.py``, ``tests/security/authority_robot.py``) and its own
``RobotProcess`` wrapper around it; every script prints ``ready <pid> <socket>`` once
its robots serve, and stops them and exits when its stdin ends (or says ``quit``).
The pieces of that protocol, and the runtime-folder fixture, live here once:

* :func:`wait_ready` waits on the ready line (the process saying so, never a sleep)
  and, when another line comes, kills and reaps the child and fails with its stderr;
* :func:`ask_to_quit` sends ``quit`` to a child that may already be gone;
* :func:`reap` waits for a child's exit and reads its stdout to the end without
  touching its stderr (a drain thread's, or a file's);
* :func:`environment` and the :func:`runtime` fixture: a private runtime folder for
  the test process and its children, with no journal of the developer's;
* :func:`wait_for` polls a condition the harness has no event for.

Imported as ``tests._robot_process`` (the repository's root is on ``sys.path`` under
pytest: ``tests`` is a package).
"""

from __future__ import annotations

import os
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import pytest

__all__ = ["wait_ready", "ask_to_quit", "reap", "environment", "runtime", "wait_for"]


def wait_ready(proc: subprocess.Popen[str], stderr: Callable[[], str]) -> tuple[int, Path]:
    """Read the child's ``ready <pid> <socket>`` line; its pid and operator socket.

    Args:
        proc: the robot script, started with text pipes on stdin and stdout.
        stderr: what the child wrote to stderr, called once it has exited.

    Raises:
        AssertionError: another line came (or none: the child exited); the child is
            killed and reaped first, and the message holds the line and its stderr.
    """
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if not line.startswith("ready "):
        proc.kill()
        reap(proc, None)
        raise AssertionError(f"robot process did not start: {line!r}\n{stderr()}")
    _, pid, sock = line.split()
    return int(pid), Path(sock)


def ask_to_quit(proc: subprocess.Popen[str]) -> None:
    """Send ``quit``; a child that already exited (its stdin a broken pipe) needs none."""
    assert proc.stdin is not None
    try:
        proc.stdin.write("quit\n")
        proc.stdin.flush()
    except BrokenPipeError:
        pass


def reap(proc: subprocess.Popen[str], timeout: float | None) -> str:
    """Close the child's stdin (its end of input), wait ``timeout`` s for its exit, read its stdout.

    Not ``communicate``: that would read a stderr pipe a drain thread owns. Reaping
    twice is harmless (the second read finds stdout closed and returns "").

    Raises:
        subprocess.TimeoutExpired: the child is still running after ``timeout`` s
            (its stdout is left unread, so the caller may kill it and reap again).
    """
    assert proc.stdout is not None
    if proc.stdin is not None:   # a console has none
        try:
            proc.stdin.close()
        except BrokenPipeError:
            pass
    proc.wait(timeout)
    if proc.stdout.closed:
        return ""
    out = proc.stdout.read()
    proc.stdout.close()
    return out


def environment(runtime: Path, *, drop: tuple[str, ...] = ()) -> dict[str, str]:
    """This process's environment for a child serving ``runtime``, without the developer's
    journal (``BEAMBOTS_JOURNAL``) and without the variables named in ``drop``."""
    env = dict(os.environ, BEAMBOTS_RUNTIME_DIR=str(runtime))
    for name in ("BEAMBOTS_JOURNAL", *drop):
        env.pop(name, None)
    return env


@pytest.fixture
def runtime(tmp_path, monkeypatch) -> Path:
    """A private runtime folder, also this test process's (for ``beambots.operator``)."""
    d = tmp_path / "run"
    monkeypatch.setenv("BEAMBOTS_RUNTIME_DIR", str(d))
    monkeypatch.delenv("BEAMBOTS_JOURNAL", raising=False)
    return d


def wait_for(predicate, what: str, timeout: float = 60.0, interval: float = 0.01):
    """Poll ``predicate`` until it returns a truthy value (the condition, not a sleep guess).

    For conditions no event announces (a socket's listen queue, another process's
    state); ``timeout`` only turns a hang into a failure naming ``what``.
    """
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(interval)
