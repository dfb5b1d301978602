"""Fixtures: a private runtime folder and real robot processes that serve it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from tests import _robot_process
from tests._robot_process import reap, wait_ready

SCRIPT = Path(__file__).with_name("robot_process.py")
runtime = _robot_process.runtime  # the fixture: a private runtime folder


class RobotProcess:
    """A robot process started from ``robot_process.py``; ``stop()`` closes its stdin.

    Its stderr goes to a file beside its control folder, not to a pipe: a pipe nobody
    reads fills up (64 KiB) and blocks the robot in its next log write.
    """

    def __init__(self, control: Path, names: tuple[str, ...], env: dict[str, str]) -> None:
        self.control = control
        self.names = names
        self.stderr_path = control.with_name(control.name + ".stderr")
        with open(self.stderr_path, "w") as err:
            self.proc = subprocess.Popen([sys.executable, str(SCRIPT), *names],
                                         env=dict(env, OPS_TEST_CONTROL=str(control)), stdin=subprocess.PIPE,
                                         stdout=subprocess.PIPE, stderr=err, text=True)
        self.pid, self.socket = wait_ready(self.proc, self.stderr)

    def fail_disarm(self, on: bool = True) -> None:
        self._flag("fail", on)

    def interlock(self, on: bool = True) -> None:
        self._flag("interlock", on)

    def _flag(self, name: str, on: bool) -> None:
        f = self.control / name
        if on:
            f.write_text("on")
        else:
            f.unlink(missing_ok=True)

    def stderr(self) -> str:
        """What the robot wrote to stderr so far."""
        return self.stderr_path.read_text(errors="replace")

    def stop(self) -> str:
        if self.proc.poll() is not None:
            return ""
        out = reap(self.proc, 60)   # its end of input: the robots stop and it prints "stopped ..."
        assert self.proc.returncode == 0, self.stderr()
        return out


@pytest.fixture
def spawn(tmp_path, runtime):
    procs: list[RobotProcess] = []

    def _spawn(*names: str, journal: Path | None = None, runtime_dir: Path | None = None,
               guardian: bool = False) -> RobotProcess:
        control = tmp_path / f"control{len(procs)}"
        control.mkdir()
        env = dict(os.environ, BEAMBOTS_RUNTIME_DIR=str(runtime_dir or runtime))
        if journal is not None:
            env["OPS_TEST_JOURNAL"] = str(journal)
        if guardian:
            env["OPS_TEST_GUARDIAN"] = "1"
        p = RobotProcess(control, names or ("tiny",), env)
        procs.append(p)
        return p

    yield _spawn
    for p in procs:
        try:
            if p.proc.poll() is None:
                p.stop()
        finally:
            if p.proc.poll() is None:
                p.proc.kill()
            reap(p.proc, None)  # reaps it and closes the pipes
