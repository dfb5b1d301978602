"""A hung guardian never holds a disarm, and never becomes a second runner.

A disarm request the spawned guardian does not acknowledge within the
acknowledgement deadline (``ACK_SECONDS``, tens of ms) makes it lost at once: it is
SIGKILLed and reaped, and only then do the callbacks run in-process. The guardian is
SIGSTOPped just before ``safety.disarm(robot)`` (a routed robot, the default
timeout); each callback reports whether that guardian was still a live process when
it ran, so a run beside a guardian that could wake up is seen, not guessed.
"""

from __future__ import annotations

import os
import signal

import grobot
from ghelpers import LogWait, wait_exit

from beambots import safety
from beambots.guardian._client import ACK_SECONDS


def test_a_stopped_guardian_is_killed_then_the_callbacks_run_once_in_process(tmp_path, journal_path, fifo):
    gpid_file = tmp_path / "guardian.pid"
    robot = grobot.make_routed_robot(str(journal_path), fifo.path, str(gpid_file)).start()
    try:
        g = robot._guardian
        assert ACK_SECONDS <= g.ack_within(robot.settings.disarm_timeout) < 2 * ACK_SECONDS  # the default timeout
        gpid = g.guardian_pid
        gpid_file.write_text(str(gpid))
        safety.arm(robot)
        os.kill(gpid, signal.SIGSTOP)
        # Every thread of it stopped (a group stop is not instant: one thread takes the
        # signal and stops the others), so the request finds it stopped, as in the bench.
        os.waitid(os.P_PID, gpid, os.WSTOPPED | os.WNOWAIT)
        with LogWait("beambots.guardian.client") as said:
            safety.disarm(robot)
            # Stopped before it could accept: nothing ran there, and the log says so whole.
            said.wait(rf"^guardian runner: robot '{robot.name}': .+; it never accepted the request \(no callback ran "
                      r"there\): running this disarm in-process$")
        (line,) = fifo.lines(1)
        word, tag, pid, _stamp, alone = line.split()
        assert (word, tag, int(pid)) == ("ran", "servo", os.getpid())  # in-process
        assert alone == "guardian=gone"  # killed and reaped before the callback started
        assert safety.state(robot) == "disarmed"
        assert g.lost_reason is not None and g.lost_reason.startswith("killed: ")
        assert wait_exit(gpid)
    finally:
        robot.stop()
    assert fifo.drain() == []  # nothing ran it a second time


def test_a_shared_guardian_is_not_the_robots_to_kill(tmp_path):
    from ghelpers import StandaloneGuardian

    from beambots.guardian import GuardianClient

    rundir = tmp_path / "run"
    rundir.mkdir(mode=0o700)
    sg = StandaloneGuardian(rundir / "guardian.sock")
    try:
        c = GuardianClient.connect(sg.socket, robot="shared")
        try:
            # The heartbeat window, not the kill deadline: a shared guardian serves others.
            assert c.ack_within(5.0) == c.lost_after > ACK_SECONDS
            assert c._kill_unresponsive(None, c._gen, "test") is False
            assert sg.proc.poll() is None
        finally:
            c.close()
    finally:
        assert sg.stop() == 0
