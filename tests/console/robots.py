"""Real processes for the console and MCP tests: robot processes and the console itself."""

from __future__ import annotations

import collections
import re
import shutil
import subprocess
import sys
import threading
from pathlib import Path
from typing import IO

import pytest

# The shared harness (tests/_robot_process.py) is imported as ``tests._robot_process``:
# the repository's root is on sys.path under pytest, and put there for a script
# (screenshots.py) that imports this module.
ROOT = str(Path(__file__).resolve().parents[2])
if ROOT not in sys.path:
    sys.path.append(ROOT)

from tests._robot_process import ask_to_quit, reap, runtime, wait_for, wait_ready  # noqa: E402
from tests._robot_process import environment as shared_environment  # noqa: E402

__all__ = ["CHROMIUM", "CHROMIUM_ARGS", "BEAMBOTS", "Drained", "RobotProcess", "ConsoleProcess", "wait_for",
           "environment", "runtime", "env", "spawn"]

SCRIPT = Path(__file__).with_name("robot_proc.py")
# The system's Chromium (Debian's package, installed by .ci/run); Playwright never downloads one.
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
BEAMBOTS = Path(sys.executable).with_name("beambots")


class Drained:
    """Reads a child's stderr on a thread of its own, keeping the last ``keep`` lines
    (all of them when None): a pipe nobody reads fills up (64 KiB on Linux) and blocks
    the child in its next log write, and the test then waits for it forever. The
    owner calls :meth:`text` after the child exited (it joins the thread)."""

    def __init__(self, stream: IO[str], name: str, keep: int | None = None) -> None:
        self._lines: collections.deque[str] = collections.deque(maxlen=keep)
        self._dropped = 0
        self._stream = stream
        self._thread = threading.Thread(target=self._read, name=f"test-stderr:{name}", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        with self._stream:
            for line in self._stream:
                if self._lines.maxlen is not None and len(self._lines) == self._lines.maxlen:
                    self._dropped += 1
                self._lines.append(line)

    def tail(self) -> str:
        """What was read so far (the child may still be writing)."""
        lines = list(self._lines)
        head = f"[... {self._dropped} earlier lines of stderr dropped]\n" if self._dropped else ""
        return head + "".join(lines)

    def text(self, timeout: float = 30.0) -> str:
        """Everything kept, once the child closed its stderr (it exited)."""
        self._thread.join(timeout)
        return self.tail()


class RobotProcess:
    """``robot_proc.py`` running ``names``; commands go to its stdin, answers come back.

    Its stderr is drained (:class:`Drained`); the last lines are in every failure message.
    """

    STDERR_LINES = 200  # the tail a failure message shows

    def __init__(self, control: Path, names: tuple[str, ...], env: dict[str, str]) -> None:
        self.control = control
        self.names = names
        self.proc = subprocess.Popen([sys.executable, str(SCRIPT), *names], env=dict(env, BB_TEST_CONTROL=str(control)),
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.stderr = Drained(self.proc.stderr, "robot " + " ".join(names), keep=self.STDERR_LINES)
        self.pid, self.socket = wait_ready(self.proc, self.stderr.text)

    def send(self, line: str) -> None:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        answer = self.proc.stdout.readline().strip()
        assert answer == f"ok {line}", f"{answer!r}; the robot's stderr ends:\n{self.stderr_tail()}"

    def stderr_tail(self) -> str:
        """The last lines the robot wrote to stderr so far."""
        return self.stderr.tail()

    def disarm_starts(self, name: str) -> list[float]:
        f = self.control / f"{name}.starts"
        return [float(x) for x in f.read_text().split()] if f.exists() else []

    def kill(self) -> None:
        self.proc.kill()
        self._reap(None)

    def stop(self) -> None:
        if self.proc.poll() is not None:
            self._reap(None)
            return
        ask_to_quit(self.proc)
        self._reap(60)

    def _reap(self, timeout: float | None) -> None:
        """Wait for the exit (stderr belongs to the drain thread: :func:`reap`), then join the drain."""
        try:
            reap(self.proc, timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            reap(self.proc, None)
            raise AssertionError(f"robot process {self.proc.pid} did not exit within {timeout} s of quit; "
                                 f"its stderr ends:\n{self.stderr.text()}") from None
        self.stderr.text()


class ConsoleProcess:
    """``beambots console --port 0`` in a subprocess; :attr:`url` is the printed token URL."""

    def __init__(self, env: dict[str, str], *args: str) -> None:
        self.proc = subprocess.Popen([str(BEAMBOTS), "console", "--port", "0", *args], env=env,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # Kept whole: the security tests read the console's log back from stop().
        self.stderr = Drained(self.proc.stderr, "console")
        line = self.proc.stdout.readline()
        m = re.search(r"open (https?://[^/]+)/\?token=(\S+)", line)
        if m is None:
            self.proc.kill()
            self._reap(None)
            raise AssertionError(f"console did not start: {line!r}\n{self.stderr.text()}")
        self.base, self.token = m.group(1), m.group(2)
        self.url = f"{self.base}/?token={self.token}"

    def stop(self) -> str:
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            self._reap(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self._reap(None)
        return self.stderr.text()

    def _reap(self, timeout: float | None) -> None:
        reap(self.proc, timeout)   # not communicate: stderr belongs to the drain thread


def environment(runtime: Path) -> dict[str, str]:
    """A child's environment for ``runtime``: no journal, no console password of the developer's."""
    return shared_environment(runtime, drop=("BEAMBOTS_CONSOLE_PASSWORD",))


# Fixtures shared by tests/console and tests/mcp (each conftest imports them).
@pytest.fixture
def env(runtime) -> dict[str, str]:
    return environment(runtime)


@pytest.fixture
def spawn(tmp_path, env):
    """``spawn(*names, journal=None)`` starts a robot process; all are stopped after the test."""
    procs: list[RobotProcess] = []

    def _spawn(*names: str, journal: Path | None = None) -> RobotProcess:
        control = tmp_path / f"control{len(procs)}"
        control.mkdir()
        e = dict(env, **({"BB_TEST_JOURNAL": str(journal)} if journal else {}))
        p = RobotProcess(control, names, e)
        procs.append(p)
        return p

    yield _spawn
    for p in procs:
        p.stop()
