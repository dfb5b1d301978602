"""Journal ordering: an arm is durable before it takes effect; safety never waits.

The faults are process faults, so they are made by real processes: another process
holding the journal's SQLite write lock, and a robot process killed with SIGKILL the
moment ``safety.arm`` returned.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from beambots import Robot, SafetyController, Settings, safety
from beambots.errors import SafetyError
from beambots.journal import Journal

HERE = Path(__file__).resolve().parent


class LockHolder:
    """Another process holding the journal's write lock until :meth:`release`."""

    def __init__(self, path: Path) -> None:
        self.proc = subprocess.Popen([sys.executable, str(HERE / "lock_holder.py"), str(path)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout is not None
        assert self.proc.stdout.readline().strip() == "locked"

    def release(self) -> None:
        if self.proc.poll() is None:
            assert self.proc.stdin is not None and self.proc.stdout is not None
            self.proc.stdin.write("go\n")
            self.proc.stdin.flush()
            assert self.proc.stdout.readline().strip() == "released"
        self.proc.wait(30)
        for pipe in (self.proc.stdin, self.proc.stdout):
            if pipe is not None:
                pipe.close()


@pytest.fixture
def journal_path(tmp_path: Path) -> Path:
    path = tmp_path / "journal.db"
    Journal(path).close()  # the schema exists before another process locks the file
    return path


@pytest.fixture
def holders():
    made: list[LockHolder] = []
    yield made
    for h in made:
        h.release()


def _robot(journal_path: Path, timeout: float, calls: list | None = None):
    class Journaled(Robot):
        settings = Settings(journal=str(journal_path), journal_timeout=timeout)

    robot = Journaled.start(safety_controller=SafetyController(install_shutdown_hooks=False))
    if calls is not None:
        safety.register(robot, ("base", "brake"), lambda opts: calls.append(opts))
    return robot


def test_kill_9_right_after_arm_returns_restarts_in_error(journal_path: Path):
    proc = subprocess.Popen([sys.executable, str(HERE / "arm_and_wait.py"), str(journal_path)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "armed"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(30)
        for pipe in (proc.stdin, proc.stdout):
            if pipe is not None:
                pipe.close()
    with Journal(journal_path) as j:
        state, cause = j.startup_state("crashy")
    assert (state, cause) == ("error", "unclean_shutdown")

    class Crashy(Robot):
        settings = Settings(journal=str(journal_path))

    restarted = Crashy.start(safety_controller=SafetyController(install_shutdown_hooks=False), name="crashy")
    try:
        assert safety.state(restarted) == "error"
        with pytest.raises(SafetyError) as ei:
            safety.arm(restarted)
        assert ei.value.code == "in_error"
    finally:
        restarted.stop()


def test_an_arm_the_journal_cannot_record_is_refused(journal_path: Path, holders):
    robot = _robot(journal_path, timeout=0.3)
    try:
        holders.append(LockHolder(journal_path))
        with pytest.raises(SafetyError) as ei:
            safety.arm(robot)
        assert ei.value.code == "journal_unavailable"
        assert safety.state(robot) == "disarmed"
        holders.pop().release()
        assert robot._journal.flush(30)
        with Journal(journal_path) as j:
            # Whether the refused arm's record landed late or never, the journal does
            # not take the robot for one that armed.
            assert j.startup_state(robot.name) == (None, None) or j.startup_state(robot.name)[0] == "disarmed"
        safety.arm(robot)  # the journal is back: so is arming
        assert safety.state(robot) == "armed"
        with Journal(journal_path) as j:
            assert j.startup_state(robot.name) == ("error", "unclean_shutdown")  # if we died now
    finally:
        robot.stop()
    with Journal(journal_path) as j:
        kinds = [r.kind for r in j.records(robot=robot.name)]
        assert j.startup_state(robot.name)[0] == "disarmed"
    assert kinds.count("transition") == 3  # armed, disarming, disarmed
    assert kinds.index("arming") < kinds.index("transition")


def test_disarm_callbacks_never_wait_for_a_journal_locked_by_another_process(journal_path: Path, holders):
    calls: list = []
    # A long journal timeout: if the disarm path waited for the journal, it would wait that long.
    robot = _robot(journal_path, timeout=60.0, calls=calls)
    try:
        safety.arm(robot)
        holders.append(LockHolder(journal_path))
        done = threading.Event()
        out: dict = {}

        def disarm():
            out["report"] = safety.disarm(robot)
            done.set()

        t = threading.Thread(target=disarm)
        t.start()
        # The other process still holds the lock: the disarm must finish regardless.
        assert done.wait(30), "the disarm waited for the journal's write lock"
        assert out["report"].ok and len(calls) == 1 and safety.state(robot) == "disarmed"
        holders.pop().release()
        t.join(30)
    finally:
        robot.stop()
    with Journal(journal_path) as j:
        states = [r.fields["to_state"] for r in j.records(robot=robot.name, kinds=["transition"])]
    assert states == ["armed", "disarming", "disarmed"]  # written later, in order, nothing lost


def test_a_journal_that_fails_while_armed_disarms_the_robot(journal_path: Path, holders):
    calls: list = []
    robot = _robot(journal_path, timeout=0.3, calls=calls)
    sub = robot.subscribe(("state_machine",))
    try:
        safety.arm(robot)
        holders.append(LockHolder(journal_path))
        safety.report_error(robot, ("base", "brake"), "overheat")  # a record that cannot be written
        while True:
            m = sub.get(timeout=30)
            assert m is not None, "the robot stayed armed with a failed journal"
            if getattr(m.payload, "to_state", None) == "disarmed" and hasattr(m.payload, "cause"):
                break
        assert calls, "the disarm callbacks did not run"
        assert robot.safety_controller.last_causes(robot.name)["disarm"] == "journal_lost"
        with pytest.raises(SafetyError) as ei:
            safety.arm(robot)  # and no arm while the journal cannot record it
        assert ei.value.code == "journal_unavailable"
    finally:
        for h in holders:
            h.release()
        holders.clear()
        robot.stop()


def test_a_record_may_have_a_field_named_timeout(journal_path: Path):
    with Journal(journal_path) as j:
        j.record("disarm_run", "r", ok=True, timeout=2.5, seconds=0.1, results=[])
        j.submit("disarm_run", "r", ok=True, timeout=7.0, seconds=0.1, results=[])
        assert j.flush(30)
        assert [r.fields["timeout"] for r in j.records(robot="r")] == [2.5, 7.0]


def test_a_full_queue_drops_records_counts_them_and_tells_the_listeners(journal_path: Path, holders, monkeypatch):
    import beambots.journal as journal_module

    monkeypatch.setattr(journal_module, "QUEUE_LIMIT", 3)
    failures: list[BaseException] = []
    j = Journal(journal_path, busy_timeout=30.0)
    try:
        j.add_failure_listener(failures.append)
        holders.append(LockHolder(journal_path))
        for n in range(10):  # the writer is stuck behind the other process's lock
            j.submit("hardware_error", "r", path=["x"], error=str(n))
        # At most QUEUE_LIMIT wait in the queue, and the writer may already hold a batch
        # of up to QUEUE_LIMIT it took before the lock stopped it: the rest is dropped.
        assert j.lost >= 10 - 2 * 3 and failures and "records waiting" in str(failures[0])
        assert j.failure is not None
        holders.pop().release()
        assert j.flush(30)
        kept = [r.fields["error"] for r in j.records(robot="r")]
        assert kept == sorted(kept) and len(kept) == 10 - j.lost  # in order, none duplicated
        j.submit("hardware_error", "r", path=["x"], error="after")
        assert j.flush(30) and j.failure is None  # a write that succeeds clears the failure
    finally:
        j.close()


def test_a_failed_durable_write_raises_the_databases_own_error(journal_path: Path, holders):
    import sqlite3

    with Journal(journal_path, busy_timeout=0.05) as j:
        holders.append(LockHolder(journal_path))
        with pytest.raises(sqlite3.OperationalError, match="locked"):
            j.record("transition", "a", from_state="armed", to_state="disarming", event="disarm", cause="api")
        holders.pop().release()
        j.record("transition", "a", from_state="armed", to_state="disarming", event="disarm", cause="api")
        assert [r.fields["to_state"] for r in j.records("a")] == ["disarming"]
