"""Real processes for the console and MCP tests: robot processes and the console itself."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

SCRIPT = Path(__file__).with_name("robot_proc.py")
# The system's Chromium (Debian's package, installed by .ci/run); Playwright never downloads one.
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
BEAMBOTS = Path(sys.executable).with_name("beambots")


class RobotProcess:
    """``robot_proc.py`` running ``names``; commands go to its stdin, answers come back."""

    def __init__(self, control: Path, names: tuple[str, ...], env: dict[str, str]) -> None:
        self.control = control
        self.names = names
        self.proc = subprocess.Popen([sys.executable, str(SCRIPT), *names], env=dict(env, BB_TEST_CONTROL=str(control)),
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()  # wait on the process saying so, not on a sleep
        if not line.startswith("ready "):
            self.proc.kill()
            _, err = self.proc.communicate()
            raise AssertionError(f"robot process did not start: {line!r}\n{err}")
        _, pid, sock = line.split()
        self.pid = int(pid)
        self.socket = Path(sock)

    def send(self, line: str) -> None:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        answer = self.proc.stdout.readline().strip()
        assert answer == f"ok {line}", answer

    def disarm_starts(self, name: str) -> list[float]:
        f = self.control / f"{name}.starts"
        return [float(x) for x in f.read_text().split()] if f.exists() else []

    def kill(self) -> None:
        self.proc.kill()
        self.proc.communicate()

    def stop(self) -> None:
        if self.proc.poll() is not None:
            return
        try:
            self.proc.stdin.write("quit\n")
            self.proc.stdin.flush()
        except BrokenPipeError:
            pass
        self.proc.communicate(timeout=60)


class ConsoleProcess:
    """``beambots console --port 0`` in a subprocess; :attr:`url` is the printed token URL."""

    def __init__(self, env: dict[str, str], *args: str) -> None:
        self.proc = subprocess.Popen([str(BEAMBOTS), "console", "--port", "0", *args], env=env,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        m = re.search(r"open (https?://[^/]+)/\?token=(\S+)", line)
        if m is None:
            self.proc.kill()
            _, err = self.proc.communicate()
            raise AssertionError(f"console did not start: {line!r}\n{err}")
        self.base, self.token = m.group(1), m.group(2)
        self.url = f"{self.base}/?token={self.token}"

    def stop(self) -> str:
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            _, err = self.proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
        return err


def wait_for(predicate, what: str, timeout: float = 30.0, interval: float = 0.02):
    """Poll ``predicate`` until it returns a truthy value (the condition, not a sleep guess)."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(interval)


def environment(runtime: Path) -> dict[str, str]:
    env = dict(os.environ, BEAMBOTS_RUNTIME_DIR=str(runtime))
    env.pop("BEAMBOTS_JOURNAL", None)
    env.pop("BEAMBOTS_CONSOLE_PASSWORD", None)
    return env


# Fixtures shared by tests/console and tests/mcp (each conftest imports them).
@pytest.fixture
def runtime(tmp_path, monkeypatch) -> Path:
    """A private runtime folder, also this test process's (for ``beambots.operator``)."""
    d = tmp_path / "run"
    monkeypatch.setenv("BEAMBOTS_RUNTIME_DIR", str(d))
    monkeypatch.delenv("BEAMBOTS_JOURNAL", raising=False)
    return d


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
