"""The shared robot-process harness (tests/_robot_process.py) on children that are not robots:
a child that never says ``ready`` fails its test with its own stderr and is reaped, and
a reaped child's stdout is read to the end without touching its stderr."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests._robot_process import ask_to_quit, environment, reap, wait_ready


def _child(code: str, stderr) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=stderr, text=True)


def test_a_child_that_does_not_say_ready_is_reaped_and_its_stderr_shown(tmp_path):
    log = tmp_path / "child.log"
    with open(log, "w") as err:
        # stderr first, both flushed: the log holds the line before the parent reads stdout.
        proc = _child("import sys; sys.stderr.write('no robot here\\n'); sys.stderr.flush();"
                      "print('starting', flush=True); sys.stdin.read()", err)
    with pytest.raises(AssertionError) as info:
        wait_ready(proc, log.read_text)
    assert str(info.value) == "robot process did not start: 'starting\\n'\nno robot here\n"
    assert proc.returncode is not None and proc.stdout.closed   # killed, waited for, its pipes closed


def test_the_ready_line_gives_the_pid_and_the_socket_and_quit_ends_the_child(tmp_path):
    code = ("import os, sys; print('ready', os.getpid(), '/run/x/1.sock', flush=True);"
            "line = sys.stdin.readline(); print('got', line.strip())")
    proc = _child(code, subprocess.DEVNULL)
    pid, sock = wait_ready(proc, lambda: "")
    assert pid == proc.pid and str(sock) == "/run/x/1.sock"
    ask_to_quit(proc)
    assert reap(proc, 60) == "got quit\n" and proc.returncode == 0
    assert reap(proc, 60) == ""   # reaping twice (a test's stop, then the fixture's) is harmless


def test_quit_to_a_child_that_already_exited_is_no_error():
    proc = _child("print('bye')", subprocess.DEVNULL)
    proc.wait(60)
    ask_to_quit(proc)   # its stdin is a broken pipe now
    assert reap(proc, 60) == "bye\n"


def test_the_childs_environment_names_the_runtime_folder_and_drops_the_developers_journal(tmp_path, monkeypatch):
    monkeypatch.setenv("BEAMBOTS_JOURNAL", "/home/dev/journal")
    monkeypatch.setenv("BEAMBOTS_CONSOLE_PASSWORD", "secret")
    env = environment(tmp_path, drop=("BEAMBOTS_CONSOLE_PASSWORD",))
    assert env["BEAMBOTS_RUNTIME_DIR"] == str(tmp_path)
    assert "BEAMBOTS_JOURNAL" not in env and "BEAMBOTS_CONSOLE_PASSWORD" not in env
