"""Helpers for the guardian tests: FIFOs, robot processes, a standalone guardian.

Every wait here is on a pipe, a FIFO or a pidfd, with a generous deadline that only
bounds a broken run; nothing sleeps to let something happen.
"""

from __future__ import annotations

import ctypes
import logging
import os
import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from beambots.guardian._claim import Claim, DriveLock

HERE = Path(__file__).resolve().parent
PY = sys.executable
WAIT = 60.0  # upper bound for any event on a loaded 2-core machine


class Fifo:
    """A FIFO the test reads; callbacks (in any process) write one line each."""

    def __init__(self, path: Path) -> None:
        os.mkfifo(path)
        self.path = str(path)
        self._r = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
        # Our own writer keeps the FIFO from reporting end-of-file between callers.
        self._w = os.open(path, os.O_WRONLY | os.O_NONBLOCK)
        self._buf = b""

    def lines(self, n: int, timeout: float = WAIT) -> list[str]:
        """Wait for ``n`` lines; fewer only if the deadline passed."""
        deadline = time.monotonic() + timeout
        while self._buf.count(b"\n") < n:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            r, _, _ = select.select([self._r], [], [], remaining)
            if r:
                self._buf += os.read(self._r, 65536)
        parts = self._buf.split(b"\n")
        got, self._buf = parts[:n], b"\n".join(parts[n:])
        return [p.decode() for p in got if p]

    def drain(self) -> list[str]:
        """Every complete line written so far (the writers are done: nothing is waited for)."""
        while True:
            try:
                data = os.read(self._r, 65536)
            except BlockingIOError:
                break
            if not data:
                break
            self._buf += data
        *got, rest = self._buf.split(b"\n")
        self._buf = rest
        return [p.decode() for p in got if p]

    def close(self) -> None:
        os.close(self._r)
        os.close(self._w)


def wait_exit(pid: int, timeout: float = WAIT) -> bool:
    """Wait for any process (not only a child) to exit, on its pidfd."""
    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:
        return True
    try:
        r, _, _ = select.select([fd], [], [], timeout)
        return bool(r)
    finally:
        os.close(fd)


def read_line(stream, timeout: float = WAIT) -> str:
    """One line from a subprocess pipe, waiting on the pipe."""
    fd = stream.fileno()
    buf = b""
    deadline = time.monotonic() + timeout
    while not buf.endswith(b"\n"):
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            break
        r, _, _ = select.select([fd], [], [], remaining)
        if not r:
            continue
        ch = os.read(fd, 1)
        if not ch:
            break
        buf += ch
    return buf.decode().strip()


class RobotProc:
    """``robot_proc.py`` in a subprocess (its guardian inherits its stderr log file)."""

    def __init__(self, tmp: Path, journal: Path, fifo: Fifo, mode: str, *, window: float = 0.5,
                 port: str | None = None) -> None:
        self.log = tmp / f"robot-{mode}-{time.monotonic_ns()}.log"
        args = [PY, str(HERE / "robot_proc.py"), str(journal), repr(window), fifo.path, mode]
        if port:
            args.append(port)
        with open(self.log, "wb") as err:
            self.proc = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err)
        self.guardian_pid: int | None = None

    def ready(self) -> None:
        line = read_line(self.proc.stdout)
        assert line.startswith("ready "), f"robot process did not get ready: {line!r}\n{self.log.read_text()}"
        _, pid, gpid = line.split()
        assert int(pid) == self.proc.pid
        self.guardian_pid = int(gpid)

    def result_line(self) -> str:
        return read_line(self.proc.stdout)

    def cleanup(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.kill()
        self.proc.wait()
        self.proc.stdin.close()
        self.proc.stdout.close()
        if self.guardian_pid is not None and not wait_exit(self.guardian_pid, 10.0):
            os.kill(self.guardian_pid, signal.SIGKILL)


class StandaloneGuardian:
    """``python -m beambots.guardian --socket ...`` with its log lines collected."""

    def __init__(self, sock: Path, journal: Path | None = None, *, window: float = 0.5,
                 extra: list[str] | None = None) -> None:
        args = [PY, "-m", "beambots.guardian", "--socket", str(sock), "--window", repr(window)]
        if journal is not None:
            args += ["--journal", str(journal)]
        args += extra or []
        self.socket = str(sock)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
        self.proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, env=env)
        self._lines: list[str] = []
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._collect, daemon=True)
        self._thread.start()
        line = read_line(self.proc.stdout)
        assert line == f"ready {self.proc.pid}", f"guardian did not start: {line!r} {self.log_text()}"

    def _collect(self) -> None:
        for raw in self.proc.stderr:
            with self._cond:
                self._lines.append(raw.decode(errors="replace").rstrip())
                self._cond.notify_all()

    def wait_log(self, pattern: str, timeout: float = WAIT) -> str:
        """Wait for a log line matching ``pattern`` (a regex); returns it."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        with self._cond:
            seen = 0
            while True:
                for line in self._lines[seen:]:
                    if rx.search(line):
                        return line
                seen = len(self._lines)
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise AssertionError(f"no guardian log line matches {pattern!r}:\n{self.log_text()}")
                self._cond.wait(remaining)

    def log_text(self) -> str:
        with self._cond:
            return "\n".join(self._lines)

    def stop(self) -> int:
        """SIGTERM (unless it already exited); wait for the exit; return its code.

        A guardian still running after :data:`WAIT` is a bug, not slowness: it is sent
        SIGUSR1 (faulthandler: every thread's stack goes to its log), killed, and the
        failure shows those stacks.
        """
        try:
            if self.proc.poll() is None:
                self.proc.terminate()
            return self.wait()
        finally:
            self._thread.join(WAIT)
            self.proc.stdout.close()
            self.proc.stderr.close()

    def wait(self) -> int:
        """Wait for the guardian to exit; see :meth:`stop` for what happens if it does not."""
        try:
            return self.proc.wait(WAIT)
        except subprocess.TimeoutExpired:
            self.proc.send_signal(signal.SIGUSR1)
            try:
                self.wait_log(r"most recent call first", 10.0)
            except AssertionError:
                pass  # no stacks: the failure below still shows the log
            self.proc.kill()
            self.proc.wait()
            raise AssertionError(f"guardian {self.proc.pid} did not exit within {WAIT:.0f} s:\n"
                                 f"{self.log_text()}") from None

    def threads(self) -> list[int]:
        """Thread ids of the guardian process, the main thread (= the pid) first."""
        tids = sorted(int(t) for t in os.listdir(f"/proc/{self.proc.pid}/task"))
        tids.remove(self.proc.pid)
        return [self.proc.pid, *tids]


def wait_health(subscription, healthy: bool, timeout: float = WAIT):
    """The next ``GuardianHealth`` with ``healthy`` on a ``HEALTH_TOPIC`` subscription
    (the ones before it are passed over); fails naming what never came."""
    while True:
        msg = subscription.get(timeout=timeout)
        assert msg is not None, f"no guardian health {healthy} published"
        if msg.payload.healthy is healthy:
            return msg.payload


def tgkill(pid: int, tid: int, sig: int) -> None:
    """Send ``sig`` to one thread ``tid`` of process ``pid`` (Linux ``tgkill``).

    A process-directed signal may be delivered to any thread that does not block it;
    this picks the thread, so a test can make the unlucky case happen every time.
    """
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.tgkill(pid, tid, sig) != 0:
        err = ctypes.get_errno()
        raise OSError(err, f"tgkill({pid}, {tid}, {sig}): {os.strerror(err)}")


def read_journal(path):
    """Every committed record of the journal at ``path``."""
    from beambots.journal import Journal

    with Journal(path) as j:
        return j.records()


class LogWait(logging.Handler):
    """Collects one logger's records; :meth:`wait` blocks until one matches."""

    def __init__(self, logger: str) -> None:
        super().__init__(logging.DEBUG)
        self._logger = logging.getLogger(logger)
        self._lines: list[str] = []
        self._cond = threading.Condition()

    def emit(self, record: logging.LogRecord) -> None:
        with self._cond:
            self._lines.append(record.getMessage())
            self._cond.notify_all()

    def wait(self, pattern: str) -> str:
        rx = re.compile(pattern)
        with self._cond:
            found: list[str] = []
            ok = self._cond.wait_for(lambda: found.extend(x for x in self._lines if rx.search(x)) or found, WAIT)
            assert ok, f"no log line matches {pattern!r}: {self._lines}"
            return found[0]

    def __enter__(self) -> LogWait:
        self._old = self._logger.level
        self._logger.setLevel(logging.DEBUG)
        self._logger.addHandler(self)
        return self

    def __exit__(self, *exc: object) -> None:
        self._logger.removeHandler(self)
        self._logger.setLevel(self._old)


def send_runner_hello(sock: socket.socket, hello: bytes) -> Claim:
    """Send a runner connection's ``hello`` line with a claim pipe attached, as a robot
    does (docs/guardian.md, "The channel"); the claim holds its first request's byte."""
    claim = Claim()
    claim.arm()
    socket.send_fds(sock, [hello], [claim.read_fd])
    return claim


def send_control_hello(sock: socket.socket, hello: bytes) -> DriveLock:
    """Send a control connection's ``hello`` line with a drive lock attached, as a robot
    does (docs/guardian.md, "The channel")."""
    lock = DriveLock.create()
    socket.send_fds(sock, [hello], [lock.fd])
    return lock
