"""The claim pipe (``beambots.guardian._claim``): one byte, exactly one taker.

The robot and a shared guardian both read the pipe of a runner connection; whoever
takes its byte runs the outstanding disarm (docs/guardian.md, "A shared guardian").
These check the primitive itself with real processes; the tests of
test_guardian_hung.py and test_guardian_ack_deadline_one_runner.py check the
protocol built on it against a real, stopped guardian.
"""

from __future__ import annotations

import fcntl
import os

import pytest

from beambots.guardian._claim import Claim, adopt, take


def test_an_armed_claim_holds_one_byte_however_often_it_is_armed():
    c = Claim()
    try:
        assert c.take() is False  # a new claim holds nothing until armed
        c.arm()
        c.arm()  # re-armed with a byte still there (a guardian that answered without taking it)
        assert c.take() is True
        assert c.take() is False
    finally:
        c.close()


def test_of_many_processes_reading_one_armed_claim_exactly_one_takes_it():
    c = Claim()
    go_r, go_w = os.pipe()
    children: list[tuple[int, int]] = []
    try:
        c.arm()
        for _ in range(8):
            r, w = os.pipe()
            pid = os.fork()
            if pid == 0:  # child: no pytest machinery from here on
                code = 2
                try:
                    os.close(r)
                    os.read(go_r, 1)  # all start together
                    os.write(w, b"1" if take(c.read_fd) else b"0")
                    code = 0
                finally:
                    os._exit(code)
            os.close(w)
            children.append((pid, r))
        os.write(go_w, b"g" * len(children))
        got = []
        for pid, r in children:
            got.append(os.read(r, 1))
            os.close(r)
            assert os.waitpid(pid, 0)[1] == 0
        assert sorted(got) == [b"0"] * 7 + [b"1"]
        assert c.take() is False  # and it is gone for the robot too
    finally:
        c.close()
        os.close(go_r)
        os.close(go_w)


def test_the_guardian_takes_nothing_from_a_claim_whose_robot_is_gone():
    c = Claim()
    theirs = adopt(os.dup(c.read_fd))  # the guardian's reader, as from the hello
    try:
        c.close()  # the robot ended: every writer gone, nothing armed
        assert take(theirs) is False  # end of file: the robot took it, then closed: not the guardian's
    finally:
        os.close(theirs)
    c = Claim()
    c.arm()
    theirs = adopt(os.dup(c.read_fd))
    try:
        c.close()  # a robot that died with a request outstanding: the byte is still there
        assert take(theirs) is True
    finally:
        os.close(theirs)


def test_the_guardians_reader_never_waits_whatever_the_sender_does_with_its_descriptor(tmp_path):
    """The sender keeps its own descriptor of the pipe's read end: clearing O_NONBLOCK
    there (the flag belongs to the open file description) must not make the guardian's
    read wait, which would stop every thread of a shared guardian."""
    r, w = os.pipe()  # blocking, as a hostile sender leaves it
    f = os.open(tmp_path / "plain", os.O_RDWR | os.O_CREAT)
    mine = adopt(os.dup(r))
    try:
        fcntl.fcntl(r, fcntl.F_SETFL, 0)
        assert take(mine) is False  # empty: answered at once
        os.write(w, b"\x01")
        assert take(mine) is True
        from_write_end = adopt(os.dup(w))  # a write end passed by mistake reads the same pipe
        os.write(w, b"\x01")
        assert take(from_write_end) is True
        os.close(from_write_end)
        with pytest.raises(ValueError, match="not a pipe"):
            adopt(os.dup(f))
    finally:
        for fd in (r, w, f, mine):
            os.close(fd)


def test_a_drive_lock_must_be_a_memfd(tmp_path):
    from beambots.guardian._claim import adopt_lock

    f = os.open(tmp_path / "plain", os.O_RDWR | os.O_CREAT)
    with pytest.raises(ValueError, match="not a drive lock"):
        adopt_lock(f)  # closed either way
    mem = os.memfd_create("t")
    mine = adopt_lock(os.dup(mem))
    os.close(mine)
    os.close(mem)


def test_a_drive_lock_is_counted_within_one_process_and_exclusive_across_descriptions():
    """Two runs of one process may drive at once: the first takes the flock, the last
    to end releases it; another description (the other process's) waits meanwhile."""
    from beambots.guardian._claim import DriveLock

    a = DriveLock.create()
    b = DriveLock(os.open(f"/proc/self/fd/{a.fd}", os.O_RDWR))  # another description: the other process's kind
    try:
        assert a.acquire(0.0) and a.acquire(0.0)  # two runs here
        assert b.acquire(0.0) is False
        a.release()
        assert b.acquire(0.0) is False  # one run still drives
        a.release()
        assert b.acquire(0.0) is True
        b.release()
    finally:
        a.close()
        b.close()


def _reopened(fd: int):
    from beambots.guardian._claim import DriveLock

    return DriveLock(os.open(f"/proc/self/fd/{fd}", os.O_RDWR))


def test_a_robot_reconnecting_shares_its_drive_lock_and_a_new_memfd_inherits_a_run_still_driving(tmp_path):
    """The guardian's drive lock follows the robot's name: a session with the same
    memfd (a reconnect) counts with the runs of the earlier one; a session with another
    (a new client, a restarted robot) is held for as long as a run of the earlier one
    still drives, so the robot's runs under it wait for that run too."""
    from beambots.guardian import Guardian

    g = Guardian(str(tmp_path / "unused.sock"))
    first = os.memfd_create("a")
    second = os.memfd_create("b")
    robot_view = _reopened(second)  # the robot's own description of its new memfd
    try:
        with g._cond:
            lock = g._drive_for("r1", _reopened(first))
            again = _reopened(first)
            assert g._drive_for("r1", again) is lock and again.fd == -1  # the same memfd: one lock, one count
        assert lock.acquire(0.0)  # a run of the guardian, for the earlier session, still driving
        g._drive_done("r1", lock)
        g._drive_done("r1", lock)  # both sessions over; the run goes on
        with g._cond:
            new = g._drive_for("r1", _reopened(second))  # a new client: another memfd
        assert new is not lock and new.held()
        assert robot_view.acquire(0.0) is False  # the robot's in-process run waits for the earlier run
        lock.release()  # that run's last callback returned
        assert robot_view.acquire(0.0) is True
        robot_view.release()
        assert lock.fd == -1  # closed once no session and no run used it
    finally:
        robot_view.close()
        os.close(first)
        os.close(second)


def test_a_reconnect_that_takes_up_an_ended_sessions_lock_keeps_it_open(tmp_path):
    """A session ends while a run of it still drives; the robot reconnects with the same
    memfd and the new session takes the lock up. When the old run ends, the lock must
    stay open for the new session (it used to be closed under it)."""
    from beambots.guardian import Guardian

    g = Guardian(str(tmp_path / "unused.sock"))
    mem = os.memfd_create("a")
    try:
        with g._cond:
            lock = g._drive_for("r1", _reopened(mem))
        assert lock.acquire(0.0)  # the old session's run, still driving
        g._drive_done("r1", lock)  # the old session ends
        with g._cond:
            assert g._drive_for("r1", _reopened(mem)) is lock  # the reconnect takes it up
        lock.release()  # the old run ends
        assert lock.fd >= 0 and lock.acquire(0.0)  # still usable by the new session
        lock.release()
        g._drive_done("r1", lock)  # the new session ends: now it closes
        assert lock.fd == -1
    finally:
        os.close(mem)


def test_a_process_counts_as_stopped_only_when_every_thread_is():
    import signal
    import subprocess
    import sys
    import time

    from beambots.guardian._server import _Process

    me = _Process(os.getpid())
    try:
        assert me.stopped() is False
    finally:
        me.close()
    child = subprocess.Popen([sys.executable, "-c", "import threading, time\n"
                              "threading.Thread(target=time.sleep, args=(60,), daemon=True).start()\n"
                              "print('up', flush=True)\ntime.sleep(60)"], stdout=subprocess.PIPE, text=True)
    p = _Process(child.pid)
    try:
        assert child.stdout is not None and child.stdout.readline() == "up\n"
        assert p.stopped() is False
        os.kill(child.pid, signal.SIGSTOP)
        os.waitid(os.P_PID, child.pid, os.WSTOPPED | os.WNOWAIT)
        end = time.monotonic() + 60.0
        while not p.stopped():  # a group stop reaches each thread in turn
            assert time.monotonic() < end, "the stopped child never read as stopped"
            time.sleep(0.01)
    finally:
        child.kill()
        child.wait()
        assert child.stdout is not None
        child.stdout.close()
        p.close()
