"""A guardian that acknowledges a disarm just after the robot's acknowledgement
deadline, while the robot's disarming thread waits for the GIL, runs the callbacks and
answers: the robot kills it, then reads that answer and uses it. One disarm, one run.

docs/guardian.md: a spawned guardian that has not acknowledged a disarm request within
``ack_timeout`` is SIGKILLed and reaped, "and only then do the callbacks run
in-process"; "SIGKILL and the reaping are what make the in-process run the only
runner". The robot's deadline is the kernel's (``SO_RCVTIMEO``), but what the robot
does at it needs the GIL: between the ``recv`` that timed out and the
``conn.close()`` in ``GuardianClient._receive`` the disarming thread waits for the
interpreter (a switch interval at least, several with CPU-bound threads: the figure
docs/guardian.md gives). A starved guardian that wakes in that window reads the
request, its ``accepted`` goes into a socket that is still open, and it runs every
callback and answers ``result``. The robot must not close that connection unread and
run every callback again in-process: it kills and reaps the guardian first, then reads
what is left in the connection, and the guardian's result is the disarm's.

The window is made deterministic, not waited for by chance: the guardian is
SIGSTOPped before the disarm, so its deadline is certainly missed; this thread holds
the GIL (a long switch interval, libc calls through ``ctypes.PyDLL``, which never
release it) from while the disarming thread is in ``recv`` until the kernel has ended
that ``recv`` (read from ``/proc/self/task/<tid>/syscall``); only then is the guardian
let go (SIGCONT), and the GIL is held until its callback has run and its ``accepted``
and ``result`` are both in the robot's runner socket (peeked at, not read). That is a
robot process with busy threads on a loaded machine, and nothing more.

The same window with a shared guardian (``beambots guardian``, which the robot cannot
kill): the guardian took the request's claim before the robot could, so the robot
waits for its answer and uses it, and runs nothing itself (docs/guardian.md, "A
shared guardian").
"""

from __future__ import annotations

import ctypes
import os
import re
import select
import signal
import socket
import sys
import threading
import time

import gcallbacks
import pytest
from ghelpers import StandaloneGuardian

from beambots.guardian import GuardianClient
from beambots.safety import SafetyController

WAIT = 60.0  # bounds a broken run only; every wait is on an event (the FIFO, /proc)
SYS_RECVFROM = "45"  # x86_64: what a thread blocked in socket.recv() is in
SYS_FUTEX = "202"  # x86_64: what a thread waiting for the GIL is in
_libc = ctypes.PyDLL(None, use_errno=True)  # PyDLL: calls keep the GIL


def _syscall_of(tid: int) -> str:
    """The first field of /proc/self/task/<tid>/syscall, read without releasing the GIL."""
    fd = _libc.open(f"/proc/self/task/{tid}/syscall".encode(), os.O_RDONLY)
    assert fd >= 0, "cannot open /proc/self/task/<tid>/syscall"
    buf = ctypes.create_string_buffer(256)
    n = _libc.read(fd, buf, 255)
    _libc.close(fd)
    return buf.raw[:max(n, 0)].split(b" ", 1)[0].decode()


def _lines_waiting_holding_gil(fd: int) -> int:
    """How many whole lines socket ``fd`` holds unread (MSG_PEEK: they stay there)."""
    buf = ctypes.create_string_buffer(65536)
    n = _libc.recv(fd, buf, 65536, socket.MSG_PEEK | socket.MSG_DONTWAIT)
    return buf.raw[:max(n, 0)].count(b"\n")


def _read_line_holding_gil(fd: int) -> str:
    buf = ctypes.create_string_buffer(256)
    n = _libc.read(fd, buf, 255)  # blocks in the kernel, GIL held
    return buf.raw[:max(n, 0)].decode()


@pytest.mark.parametrize("kind", ["spawned", "shared"])
def test_a_guardian_that_acknowledges_late_and_the_robot_never_both_run_one_disarm(tmp_path, kind):
    """Spawned: killed after its late answer, which is used. Shared (``beambots
    guardian``, not the robot's to kill): it took the request's claim before the robot
    could, so the robot waits for its answer and uses it (docs/guardian.md, "A shared
    guardian")."""
    assert os.uname().machine == "x86_64", "the recvfrom syscall number below is x86_64's"
    fifo = str(tmp_path / "callbacks.fifo")
    os.mkfifo(fifo)
    keep_w = os.open(fifo, os.O_RDWR)  # a writer of our own: no EOF, and opening never blocks
    r = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
    rblock = os.open(fifo, os.O_RDONLY)  # blocking: what the GIL-holding read waits on
    # The acknowledgement deadline is set through the public parameter (long enough that
    # this thread surely holds the GIL before it expires).
    shared = None
    if kind == "spawned":
        g = GuardianClient.spawn(robot="r1", window=5.0, disarm_timeout=5.0, ack_timeout=1.0)
    else:
        rundir = tmp_path / "run"
        rundir.mkdir(mode=0o700)
        shared = StandaloneGuardian(rundir / "guardian.sock", window=30.0)
        g = GuardianClient.connect(shared.socket, robot="r1", window=5.0, disarm_timeout=5.0, ack_timeout=1.0)
    ctl = SafetyController(install_shutdown_hooks=False)
    old_interval = sys.getswitchinterval()
    gpid = g.guardian_pid
    try:
        ctl.add_robot("r1", runner=g.runner, state_sync=g.journal_proxy,
                      registration_validator=g.validate_registration)
        g.attach(ctl, "r1")
        ctl.register("r1", ("base", "servo"), gcallbacks.mark, {"fifo": fifo})
        ctl.arm("r1")
        (pooled,) = g._pool  # the runner connection the disarm request will go out on
        runner_fd = pooled.sock.fileno()
        os.kill(gpid, signal.SIGSTOP)
        os.waitid(os.P_PID, gpid, os.WSTOPPED | os.WNOWAIT)  # every thread of it stopped
        tid: list[int] = []
        reports: list[object] = []
        done = threading.Event()

        def disarm() -> None:
            tid.append(threading.get_native_id())
            try:
                reports.append(ctl.disarm("r1"))
            finally:
                done.set()

        t = threading.Thread(target=disarm, name="test-disarm")
        t.start()
        deadline = time.monotonic() + WAIT
        while not tid or _syscall_of(tid[0]) != SYS_RECVFROM:  # waiting for the acknowledgement
            assert time.monotonic() < deadline, "the disarm never waited for the guardian's acknowledgement"
            select.select([], [], [], 0.001)  # lets the disarming thread run up to its recv
        # From here this thread keeps the GIL: no switch interval forces it out, and
        # every call below is a libc call that does not release it.
        sys.setswitchinterval(1000.0)
        while _syscall_of(tid[0]) != SYS_FUTEX:
            # The kernel ends the recv at the deadline (EAGAIN: nothing came); the thread
            # is then out of the socket for good, waiting for the GIL.
            assert time.monotonic() < deadline, "the disarming thread never left its recv"
        _libc.kill(gpid, signal.SIGCONT)
        guardian_ran = _read_line_holding_gil(rblock)  # the guardian's callback has run
        while _lines_waiting_holding_gil(runner_fd) < 2:  # its accepted, then its result
            assert time.monotonic() < deadline, "the guardian never answered the disarm request"
        sys.setswitchinterval(old_interval)
        assert done.wait(WAIT)
        t.join(WAIT)
        assert guardian_ran.split()[:3] == ["ran", "-", str(gpid)]  # the window is real: the guardian ran it
        assert ctl.state("r1").value == "disarmed"
        (report,) = reports
        assert [(r.path, r.ok) for r in report.results] == [(("base", "servo"), True)]  # the guardian's
        try:
            again = os.read(r, 4096).decode()
        except BlockingIOError:
            again = ""
        # One disarm, one run: the robot uses the guardian's answer, it does not run the
        # callback a second time.
        assert again == "", (f"the guardian (pid {gpid}) ran the disarm callback and answered, and the robot process "
                             f"then ran it again in-process: {again!r}")
        if shared is None:
            # It missed its deadline all the same: killed (and restarted) for it.
            assert g.lost_reason is not None and "did not accept" in g.lost_reason, g.lost_reason
        else:
            # Not the robot's to kill, and not lost: late is not gone.
            assert g.healthy and g.lost_reason is None and shared.proc.poll() is None
    finally:
        sys.setswitchinterval(old_interval)
        try:
            os.kill(gpid, signal.SIGCONT)
        except OSError:
            pass
        ctl.shutdown()
        g.close()
        if shared is not None:
            assert shared.stop() == 0
        for fd in (r, rblock, keep_w):
            os.close(fd)


@pytest.mark.parametrize(("window", "timeout", "killed_for"), [
    (5.0, 2.0, "did not answer"),  # the answer deadline (timeout + 1 s) comes first
    (0.5, 20.0, "no answer from guardian"),  # the heartbeat's (lost_after, 1.5 s) comes first
], ids=["answer-deadline", "heartbeat"])
def test_a_guardian_killed_mid_run_leaves_its_callbacks_to_run_again_in_process(fifo, caplog, window, timeout,
                                                                               killed_for):
    """Accepted, then never answered (the guardian stops itself inside the callback): the
    robot cannot know what ran there, so after killing it, it runs every callback again
    in-process (at least once, the fail-safe side) and says which may have run twice,
    whichever deadline found the guardian silent."""
    # A generous ack deadline: the guardian is not stopped when the request comes, and
    # must accept it (the deadline is min(timeout, ack_timeout)).
    g = GuardianClient.spawn(robot="r2", window=window, disarm_timeout=3.0, ack_timeout=3.0)
    ctl = SafetyController(install_shutdown_hooks=False)
    gpid = g.guardian_pid
    try:
        ctl.add_robot("r2", runner=g.runner, state_sync=g.journal_proxy,
                      registration_validator=g.validate_registration)
        g.attach(ctl, "r2")
        ctl.register("r2", ("base", "servo"), gcallbacks.stop_in_guardian, {"fifo": fifo.path, "pid": os.getpid()})
        ctl.arm("r2")
        with caplog.at_level("CRITICAL", logger="beambots.guardian.client"):
            report = ctl.disarm("r2", timeout=timeout)
        first, second = (line.split()[:3] for line in fifo.lines(2))
        assert first == ["ran", "-", str(gpid)]  # started in the guardian, which then stopped
        assert second == ["ran", "-", str(os.getpid())]  # and again in-process, after it was killed
        assert [(r.path, r.ok) for r in report.results] == [(("base", "servo"), True)]
        assert ctl.state("r2").value == "disarmed"
        assert g.lost_reason is not None and killed_for in g.lost_reason, g.lost_reason
        said = [r.getMessage() for r in caplog.records if "may have run there" in r.getMessage()]
        assert len(said) == 1, said
        # Whole: who, why (the deadline's own words), which callbacks, and what happens now.
        # The answer deadline kills it while the request waits; the heartbeat's kill closes
        # the connection under the waiting request, which says so.
        why = (r".*did not answer.*; it had accepted the request and was killed before it answered"
               if killed_for == "did not answer" else r"guardian closed the connection after it accepted the request")
        assert re.fullmatch(r"guardian runner: robot 'r2': " + why + r", so base/servo may have run there "
                            r"\(in part\): running every one in-process again \(at least once\)", said[0]), said[0]
        assert fifo.drain() == []
    finally:
        try:
            os.kill(gpid, signal.SIGCONT)
        except OSError:
            pass
        ctl.shutdown()
        g.close()
