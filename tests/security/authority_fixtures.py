"""Fixtures of the authority, operator, MCP and files security tests: real robot
processes (``authority_robot.py``), raw operator-socket clients and the MCP SDK's
stdio client. Test modules import the fixtures they use from here."""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from .._robot_process import ask_to_quit, environment, reap, runtime, wait_for, wait_ready

# Re-exported: the test modules import the fixtures and helpers they use from here.
__all__ = ["RobotProcess", "raw_request", "connect", "read_answer", "LongPolls", "wait_for", "mcp_session",
           "runtime", "env", "spawn", "BEAMBOTS"]

SCRIPT = Path(__file__).with_name("authority_robot.py")
BEAMBOTS = Path(sys.executable).with_name("beambots")


class RobotProcess:
    """``authority_robot.py`` running ``names``; commands go to its stdin, answers come back."""

    def __init__(self, names: tuple[str, ...], env: dict[str, str], log: Path) -> None:
        self.names = names
        self.log = log
        # Its log goes to a file: a pipe nobody drains would stop the robot at its first long line.
        with open(log, "wb") as err:
            self.proc = subprocess.Popen([sys.executable, str(SCRIPT), *names], env=env, stdin=subprocess.PIPE,
                                         stdout=subprocess.PIPE, stderr=err, text=True)
        self.pid, self.socket = wait_ready(self.proc, log.read_text)

    def send(self, line: str) -> None:
        assert self.query(line), f"the robot process did not do {line!r}"

    def query(self, line: str) -> bool:
        """Send ``line``; whether the process answered ``ok`` (``no`` for a condition not met yet)."""
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        answer = self.proc.stdout.readline().strip()
        assert answer in (f"ok {line}", f"no {line}"), answer
        return answer == f"ok {line}"

    def ask(self, msg: dict[str, Any], timeout: float = 60.0) -> dict[str, Any]:
        return raw_request(self.socket, msg, timeout)

    def state(self, name: str) -> str:
        resp = self.ask({"op": "status", "robot": name})
        assert resp["ok"], resp
        return resp["robots"][0]["safety_state"]

    def stop(self) -> str:
        """Stop it (its robots disarm); returns its log."""
        if self.proc.poll() is None:
            ask_to_quit(self.proc)
            try:
                reap(self.proc, 60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                reap(self.proc, None)
        return self.log.read_text(errors="replace")


def raw_request(path: Path, msg: dict[str, Any] | bytes, timeout: float = 60.0) -> dict[str, Any]:
    """One request on a plain socket (no beambots client code), its JSON answer."""
    data = msg if isinstance(msg, bytes) else json.dumps(msg).encode() + b"\n"
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout)
        connect(s, path, timeout)
        s.sendall(data)
        return read_answer(s)


def connect(s: socket.socket, path: Path, timeout: float = 60.0) -> None:
    """Connect, retrying while the listen queue is full (a Unix socket answers EAGAIN at once)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            s.connect(str(path))
            return
        except BlockingIOError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.005)  # the kernel gives no event for a free slot in the queue


def read_answer(s: socket.socket) -> dict[str, Any]:
    buf = b""
    while b"\n" not in buf:
        chunk = s.recv(65536)
        if not chunk:
            break
        buf += chunk
    assert buf, "the robot process closed the connection without an answer"
    return json.loads(buf.split(b"\n", 1)[0])


class LongPolls:
    """``n`` clients renewing ``events`` long polls until :meth:`stop` (as a console does)."""

    def __init__(self, path: Path, n: int = 8) -> None:
        self.path = path
        self.stopping = threading.Event()
        self.last = raw_request(path, {"op": "events"})["last"]
        self.threads = [threading.Thread(target=self._run, daemon=True) for _ in range(n)]
        for t in self.threads:
            t.start()
        # In flight when one more long poll is refused for want of room: the server says so.
        wait_for(lambda: raw_request(path, {"op": "events", "after": 10**9, "wait": 0})
                 .get("error", {}).get("code") == "busy", "every long-poll slot taken")

    def _run(self) -> None:
        after = self.last
        while not self.stopping.is_set():
            try:
                resp = raw_request(self.path, {"op": "events", "after": after, "wait": 10})
            except OSError:
                return
            after = resp.get("last", after)

    def stop(self) -> None:
        self.stopping.set()
        for t in self.threads:
            t.join(30)


def mcp_session(env: dict[str, str], *args: str, calls):
    """Start ``beambots mcp ARGS`` under the mcp SDK's stdio client; run ``calls(client)``."""
    from mcp import Client, StdioServerParameters

    keep = ("BEAMBOTS_RUNTIME_DIR", "BEAMBOTS_JOURNAL", "PATH", "HOME", "PYTHONPATH")
    params = StdioServerParameters(command=str(BEAMBOTS), args=["mcp", *args],
                                   env={k: env[k] for k in keep if k in env})

    async def main():
        async with Client(params) as client:
            return await calls(client)

    # On a thread of its own: another test's event loop may hold this thread's.
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        return pool.submit(lambda: asyncio.run(main())).result()


@pytest.fixture
def env(runtime) -> dict[str, str]:
    return environment(runtime)


@pytest.fixture
def spawn(env, tmp_path):
    """``spawn(*names, journal=None, nofile=None, qualname=None)`` starts a robot process; all are
    stopped after the test."""
    procs: list[RobotProcess] = []

    def _spawn(*names: str, journal: Path | None = None, nofile: int | None = None,
               qualname: str | None = None) -> RobotProcess:
        e = dict(env, **({"AUTH_TEST_JOURNAL": str(journal)} if journal else {}),
                 **({"AUTH_TEST_NOFILE": str(nofile)} if nofile else {}),
                 **({"AUTH_TEST_QUALNAME": qualname} if qualname else {}))
        p = RobotProcess(names, e, tmp_path / f"robot{len(procs)}.log")
        procs.append(p)
        return p

    yield _spawn
    for p in procs:
        p.stop()
