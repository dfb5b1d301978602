"""kill -9 / SIGSTOP of the robot process and its guardian together.

With both gone nothing can run a callback, so what must hold is the record: the
journal says the robot was armed and never stopped cleanly, and a restart begins in
``error`` (an operator must acknowledge) — or, when the guardian got to act before it
was killed, in the state it journaled.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from beambots import Actuator, Joint, Link, Robot, Settings, safety
from beambots.journal import Journal

HERE = Path(__file__).resolve().parent
WAIT = 60.0


def _line(proc) -> str:
    r, _, _ = select.select([proc.stdout], [], [], WAIT)
    return proc.stdout.readline().decode().strip() if r else ""


def _wait_gone(pid: int) -> None:
    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:
        return
    try:
        select.select([fd], [], [], WAIT)
    finally:
        os.close(fd)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP])
def test_robot_and_guardian_lost_together_restart_fail_safe(tmp_path, sig):
    journal = tmp_path / "journal.db"
    fifo = tmp_path / "cb.fifo"
    os.mkfifo(fifo)
    keep = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    proc = subprocess.Popen([sys.executable, str(HERE / "frobot_proc.py"), str(journal), str(fifo)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
    gpid = None
    try:
        line = _line(proc)
        assert line.startswith("armed "), line
        gpid = int(line.split()[1])
        for pid in (gpid, proc.pid):  # both at once, the guardian first
            os.kill(pid, sig)
        if sig == signal.SIGSTOP:  # a frozen pair is then killed: the machine lost power
            for pid in (gpid, proc.pid):
                os.kill(pid, signal.SIGKILL)
        proc.wait(WAIT)
        _wait_gone(gpid)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdin.close()
        proc.stdout.close()
        os.close(keep)
    with Journal(journal) as j:
        state, cause = j.startup_state("killed")
        records = j.records("killed")
    # The arm was made durable before arm() returned (by this process: an "arming"
    # record; the guardian's "armed" transition may or may not have been written).
    assert any(r.kind == "arming" or r.fields.get("to_state") == "armed" for r in records), records
    assert (state, cause) in {("error", "unclean_shutdown"), ("disarmed", "guardian"), ("error", "guardian")}

    # The restart really begins there.
    class Killed(Robot):
        settings = Settings(journal=str(journal))
        topology = Link("base", Joint("j", Actuator("servo", _Idle)))

    robot = Killed.start()
    try:
        assert safety.state(robot) == state
    finally:
        robot.stop()


class _Idle(Actuator):
    def start(self, ctx):
        ctx.register_disarm({})

    @staticmethod
    def disarm(opts):
        return None
