"""The robot runtime with ``Settings(guardian=True, journal=...)``: the seam the lead wired."""

from __future__ import annotations

import os

import grobot
from ghelpers import read_journal, wait_exit

from beambots import safety
from beambots.journal import Journal


def test_robot_with_guardian_runs_disarm_in_the_guardian_and_journals(journal_path, fifo):
    arm = grobot.make_robot(str(journal_path), fifo.path)
    robot = arm.start()
    try:
        g = robot._guardian
        assert g.guardian_pid != os.getpid()
        safety.arm(robot)
        safety.disarm(robot)
        (line,) = fifo.lines(1)
        assert int(line.split()[2]) == g.guardian_pid
    finally:
        robot.stop()
    assert wait_exit(g.guardian_pid)
    kinds = [r.kind for r in read_journal(journal_path)]
    # The robot process writes the arm's durable "arming" record itself (before the arm
    # takes effect); the guardian writes the rest, so only their relative order is fixed.
    assert kinds.count("arming") == 1
    assert kinds.index("arming") < kinds.index("transition")
    assert [k for k in kinds if k != "arming"] == ["registration", "transition", "transition", "disarm_run",
                                                   "transition", "clean_stop"]
    with Journal(journal_path) as j:
        assert j.startup_state(robot.name) == ("disarmed", "callbacks")


def test_the_guardians_answer_is_the_report_with_the_callers_robot_and_timeout(journal_path, fifo):
    robot = grobot.make_robot(str(journal_path), fifo.path).start()
    try:
        g = robot._guardian
        safety.arm(robot)
        report = robot.safety_controller.disarm(robot.name, timeout=4.0)
        (line,) = fifo.lines(1)
        assert int(line.split()[2]) == g.guardian_pid  # the guardian ran it and answered
        assert (report.robot, report.timeout, [x.ok for x in report.results]) == (robot.name, 4.0, [True])
    finally:
        robot.stop()
