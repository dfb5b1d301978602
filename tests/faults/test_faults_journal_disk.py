"""The robot's journal on a disk that fills up or turns read-only.

A real file system (a small tmpfs, mounted for the test; root only, as CI runs): the
journal's writes fail the way they do on a full or read-only disk (ENOSPC, EROFS).
An arm whose record cannot be written is refused (``journal_unavailable``) or the robot
refuses to start naming the file; a disarm never waits for the journal and still runs
every callback.
"""

from __future__ import annotations

import os
import subprocess
import uuid

import pytest

from beambots import Actuator, Joint, Link, Robot, SafetyController, Settings, safety
from beambots.errors import SafetyError

pytestmark = pytest.mark.skipif(os.geteuid() != 0, reason="mounting a test file system needs root (CI is root)")

DISARMS: list[dict] = []


class Servo(Actuator):
    def start(self, ctx):
        ctx.register_disarm({"tag": "servo"})

    @staticmethod
    def disarm(opts):
        DISARMS.append(dict(opts))


@pytest.fixture
def small_disk(tmp_path):
    where = tmp_path / f"disk-{uuid.uuid4().hex[:8]}"
    where.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=512k", "tmpfs", str(where)], check=True)
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def _robot(journal):
    class R(Robot):
        settings = Settings(journal=str(journal))
        topology = Link("base", Joint("j", Actuator("servo", Servo)))

    return R


def _fill(disk):
    with open(disk / "filler", "wb") as f:
        try:
            while True:
                f.write(b"\0" * 65536)
                f.flush()
                os.fsync(f.fileno())
        except OSError:
            pass  # ENOSPC: the disk is full


def test_arm_refused_and_disarm_still_runs_when_the_journal_disk_is_full(start, small_disk):
    DISARMS.clear()
    robot = start(_robot(small_disk / "journal.db"))
    safety.arm(robot)
    safety.disarm(robot)
    assert DISARMS, "the callbacks ran while the journal worked"
    safety.arm(robot)
    DISARMS.clear()
    _fill(small_disk)
    safety.disarm(robot)  # never waits for the journal
    assert DISARMS and not safety.is_armed(robot)
    # Arms go on being refused while the disk is full (SQLite may still fit one record
    # in a page it already has: then that arm succeeds and is disarmed again).
    codes = []
    for _ in range(20):
        try:
            safety.arm(robot)
        except SafetyError as exc:
            codes.append(exc.code)
            if exc.code == "journal_unavailable":
                break
        else:
            safety.disarm(robot)
    assert codes and codes[-1] == "journal_unavailable", codes
    assert not safety.is_armed(robot)


def test_a_journal_on_a_read_only_disk_never_lets_the_robot_arm(small_disk):
    journal = small_disk / "journal.db"
    R = _robot(journal)
    ctl = SafetyController(install_shutdown_hooks=False)
    robot = R.start(safety_controller=ctl)
    safety.arm(robot)
    safety.disarm(robot)
    robot.stop()
    ctl.shutdown()
    subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], check=True)
    ctl = SafetyController(install_shutdown_hooks=False)
    try:
        try:
            robot = R.start(safety_controller=ctl)
        except Exception as exc:  # refusing to start is fail-safe too, if it names the file
            assert str(journal) in str(exc), exc
            return
        try:
            with pytest.raises(SafetyError) as info:
                safety.arm(robot)
            assert info.value.code == "journal_unavailable"
        finally:
            robot.stop()
    finally:
        ctl.shutdown()
