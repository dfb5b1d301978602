"""Who runs a robot's disarm callbacks: the robot process or the guardian, never both at once.

Two arbiters, both the kernel's, passed with the hellos (``SCM_RIGHTS``):

* a runner connection's **claim pipe** decides who runs one disarm request that missed
  its acknowledgement deadline;
* the robot's **drive lock** (``flock`` on a memfd that each side opens through a
  description of its own) is held by every run of the callbacks, in either process,
  until its last callback has returned (:func:`run_holding`): a guardian request, the
  guardian's run for a lost robot or at its stop, the robot's in-process runs. The
  kernel releases a ``flock`` when its holder dies, so a dead holder never blocks the
  other (docs/guardian.md, "The drive lock").

The claim pipe:

A robot can SIGKILL a guardian it spawned before it runs a late request's callbacks
itself; a shared guardian (``beambots guardian`` serving several robots) is not its
to kill, so without an arbiter a stopped shared guardian that wakes up with the
request in its socket would drive the same hardware as the robot's in-process run.

The arbiter is the kernel: each runner connection carries a pipe (its read end passed
to the guardian with the hello, ``SCM_RIGHTS``) that holds exactly one byte while a
disarm request is outstanding on it. The guardian takes the byte before it says
``accepted`` and before any callback starts; a robot whose deadline passed takes it
before it runs the callbacks in-process. A read of one byte from a pipe is atomic,
so exactly one of them gets it, and the other knows it did not: the guardian drops
the request, the robot waits for the guardian's answer instead of running them too.
"""

from __future__ import annotations

import ctypes
import errno
import fcntl
import os
import stat
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from beambots.safety import CallbackResult, DisarmReport, Entry, ThreadExecutor
from beambots.safety._executor import TIMEOUT

__all__ = ["Claim", "take", "adopt", "DriveLock", "adopt_lock", "run_holding", "not_run"]

# One-byte reads and writes of a non-blocking pipe through libc with ctypes.PyDLL,
# which keeps the GIL: os.read/os.write release it around the syscall, and with
# CPU-bound threads in the robot getting it back costs a switch interval (5 ms) or
# more, on the disarm's path (the claim is re-armed before the report is returned).
try:
    _libc: Any = ctypes.PyDLL(None, use_errno=True)
    _read, _write, _flock, _close = _libc.read, _libc.write, _libc.flock, _libc.close
    for _f in (_read, _write):
        _f.argtypes = (ctypes.c_int, ctypes.c_char_p, ctypes.c_size_t)
        _f.restype = ctypes.c_ssize_t
    _flock.argtypes = (ctypes.c_int, ctypes.c_int)
    _flock.restype = ctypes.c_int
    _close.argtypes = (ctypes.c_int,)
    _close.restype = ctypes.c_int
except (OSError, AttributeError):  # pragma: no cover -- not glibc/musl: os.read/os.write below
    _read = _write = _flock = _close = None


def close_holding_gil(fd: int) -> None:
    """close(2) without releasing the GIL (os.close releases it: with CPU-bound threads
    waiting, getting it back costs a switch interval, on the way to an in-process run)."""
    if _close is None:  # pragma: no cover -- without glibc/musl
        os.close(fd)
    else:
        _close(fd)


def take(fd: int) -> bool:
    """Take the claim byte from pipe ``fd`` without waiting: True when this caller got it.

    Raises:
        OSError: the read failed for another reason than an empty pipe.
    """
    if _read is None:  # pragma: no cover -- without glibc/musl
        try:
            return len(os.read(fd, 1)) == 1
        except BlockingIOError:
            return False
    buf = ctypes.create_string_buffer(1)
    n: int = _read(fd, buf, 1)
    if n < 0:
        err = ctypes.get_errno()
        if err == errno.EAGAIN:
            return False  # empty: the other side took it
        raise OSError(err, os.strerror(err))
    # 0: end of file. The byte is gone and every writer closed: the other side took it,
    # then closed (a robot that died without taking it left the byte there).
    return n == 1


def _own_reader(fd: int) -> int:
    """A read end of pipe ``fd`` through an open file description of our own.

    File status flags (``O_NONBLOCK``) belong to the description, and a passed
    descriptor shares its sender's: the sender could clear the flag and make a read
    wait for good. A pipe opened again through ``/proc/self/fd`` is a new description
    with our flags, which nobody else holds (and a write end passed by mistake gives
    a read end of the same pipe).
    """
    return os.open(f"/proc/self/fd/{fd}", os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)


def adopt(fd: int) -> int:
    """The guardian's reader of the claim pipe ``fd`` from a robot's hello (``fd`` is
    closed either way): a description of its own, never waiting.

    Raises:
        ValueError: it is not a pipe.
        OSError: it cannot be opened again.
    """
    try:
        if not stat.S_ISFIFO(os.fstat(fd).st_mode):
            raise ValueError("the descriptor passed with the hello is not a pipe")
        return _own_reader(fd)
    finally:
        os.close(fd)


class Claim:
    """The robot's end of a runner connection's claim pipe.

    ``read_fd`` is what the hello passes; the robot itself reads through a description
    of its own (:func:`_own_reader`), so nothing the guardian does with the passed one
    changes how the robot's reads behave.
    """

    def __init__(self) -> None:
        self.read_fd, self._write_fd = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
        try:
            self._mine = _own_reader(self.read_fd)
        except BaseException:
            os.close(self.read_fd)
            os.close(self._write_fd)
            raise

    def arm(self) -> None:
        """Leave exactly one byte in the pipe: the next request's claim.

        Called when no request is outstanding on the connection (a new one, or one
        whose last disarm was answered), so nobody else is reading meanwhile; a byte
        left by a request the guardian answered without taking it is read first.
        """
        while take(self._mine):
            pass
        if _write is None:  # pragma: no cover -- without glibc/musl
            os.write(self._write_fd, b"\x01")
        elif _write(self._write_fd, b"\x01", 1) != 1:
            err = ctypes.get_errno()  # pragma: no cover -- one byte into our own empty pipe
            raise OSError(err, os.strerror(err))  # pragma: no cover

    def take(self) -> bool:
        """Take the outstanding request's claim: True when the guardian never took it
        (and now never will), False when the guardian has it."""
        return take(self._mine)

    def close(self) -> None:
        """Close all three ends, once (a second call closes nothing: the numbers may
        belong to other files by then)."""
        fds, (self.read_fd, self._write_fd, self._mine) = (self.read_fd, self._write_fd, self._mine), (-1, -1, -1)
        for fd in fds:
            if fd >= 0:
                close_holding_gil(fd)


# ------------------------------------------------------------------ the drive lock
_POLL = 0.002  # seconds between tries of a drive lock the other side holds (an abnormal path)


def _try_lock(fd: int) -> bool:
    """One non-blocking try of an exclusive ``flock``: True when it is ours now."""
    if _flock is None:  # pragma: no cover -- without glibc/musl
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            return False
    if _flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB) == 0:  # keeps the GIL: the in-process disarm's path
        return True
    err = ctypes.get_errno()
    if err in (errno.EWOULDBLOCK, errno.EAGAIN):
        return False
    raise OSError(err, os.strerror(err))


def adopt_lock(fd: int) -> int:
    """The guardian's description of the drive lock ``fd`` from a robot's control hello
    (``fd`` is closed either way): ``flock`` excludes descriptions, not processes, so
    the guardian's must be its own.

    Raises:
        ValueError: it is not a memfd.
        OSError: it cannot be opened again.
    """
    try:
        try:
            fcntl.fcntl(fd, fcntl.F_GET_SEALS)  # only a memfd has seals to tell
        except OSError:
            raise ValueError("the descriptor passed with the control hello is not a drive lock (a memfd)") from None
        return os.open(f"/proc/self/fd/{fd}", os.O_RDWR | os.O_CLOEXEC)
    finally:
        os.close(fd)


class DriveLock:
    """This process's hold on a robot's drive lock (``flock`` on a memfd).

    Counted: several runs of one process may drive the robot's callbacks at once (a
    topology failure during a disarm runs them again): the first takes the ``flock``,
    the last to end releases it. A run ends when every callback it started has
    returned, the abandoned ones included (:func:`run_holding`).
    """

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self._count = 0
        self._closing = False
        self._mutex = threading.Lock()
        self._on_free: list[Callable[[], None]] = []  # called once the count is back to 0

    def same_file(self, fd: int) -> bool:
        """``fd`` is another descriptor of this lock's memfd (a robot reconnecting)."""
        if self.fd < 0:
            return False
        a, b = os.fstat(self.fd), os.fstat(fd)
        return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)

    def held(self) -> bool:
        """Some run of this process holds it."""
        with self._mutex:
            return self._count > 0

    def inherit(self, old: DriveLock) -> bool:
        """Hold this lock for as long as runs of this process hold ``old`` (the same
        robot's lock of an earlier session, another memfd: a new client, a restarted
        robot), so that the robot's runs under this one wait for them too. False when
        the robot already holds this one (it runs them itself already)."""
        if not old.held():
            return True
        if not self.acquire(0.0):
            return False
        old.when_free(self.release)
        return True

    def when_free(self, fn: Callable[[], None]) -> None:
        """Call ``fn`` once no run of this process holds the lock (now, if none does)."""
        with self._mutex:
            if self._count:
                self._on_free.append(fn)
                return
        fn()

    @classmethod
    def create(cls) -> DriveLock:
        """A new drive lock (the robot's: one memfd for the guardian client's life)."""
        return cls(os.memfd_create("beambots-drive", os.MFD_CLOEXEC))

    def acquire(self, within: float, on_wait: Callable[[], None] | None = None) -> bool:
        """Hold the lock; False when the other process kept it for ``within`` seconds.

        ``on_wait`` is called once, when the other process is found holding it.
        """
        deadline: float | None = None
        while True:
            with self._mutex:
                if self._count or _try_lock(self.fd):
                    self._count += 1
                    return True
            if deadline is None:
                if on_wait is not None:
                    on_wait()
                deadline = time.monotonic() + within
            if time.monotonic() >= deadline:
                return False
            time.sleep(_POLL)

    def release(self) -> None:
        with self._mutex:
            self._count -= 1
            if self._count:
                return
            try:
                fcntl.flock(self.fd, fcntl.LOCK_UN)
            except OSError:  # pragma: no cover -- unlocking a held flock on an open memfd does not fail
                pass
            if self._closing:
                self._close_now()
            free, self._on_free = self._on_free, []
        for fn in free:
            fn()

    def close(self) -> None:
        """Close the descriptor now, or when the last run holding it ends."""
        with self._mutex:
            self._closing = True
            if not self._count:
                self._close_now()

    def _close_now(self) -> None:
        if self.fd >= 0:
            try:
                os.close(self.fd)
            except OSError:  # pragma: no cover -- close(2) of a memfd we own does not fail
                pass
            self.fd = -1


def not_run(robot: str, entries: Sequence[Entry], timeout: float, detail: str, seconds: float) -> DisarmReport:
    """The report of a run that did not run here because the other process drives
    these callbacks: every one failed (``timeout``), ``detail`` saying why."""
    return DisarmReport(robot, timeout, tuple(CallbackResult(e.path, False, TIMEOUT, detail, seconds)
                                              for e in entries), seconds)


def run_holding(lock: DriveLock, executor: ThreadExecutor, robot: str, entries: Sequence[Entry], timeout: float,
                within: float, on_wait: Callable[[], None] | None = None) -> DisarmReport | None:
    """Run ``entries`` on ``executor`` holding ``lock`` until every callback has returned
    (late ones included); None, running nothing, when the lock stayed the other
    process's for ``within`` seconds."""
    if not lock.acquire(within, on_wait):
        return None
    try:
        launched = executor.launch(robot, entries, timeout)
    except BaseException:
        lock.release()
        raise
    try:
        return launched.wait()
    finally:
        launched.when_settled(lock.release)
