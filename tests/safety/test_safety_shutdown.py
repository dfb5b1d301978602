"""Shutdown: stop, interpreter exit and SIGTERM/SIGINT disarm armed robots (subprocesses)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from beambots.errors import SafetyError
from beambots.safety import SafetyController, SafetyState

PROGRAM = textwrap.dedent('''
    import logging, signal, sys, threading
    from pathlib import Path
    from beambots import safety

    mode, out = sys.argv[1], Path(sys.argv[2])
    logging.basicConfig(stream=sys.stdout, level=logging.WARNING, format="%(message)s")

    def note(line):
        with out.open("a") as f:
            f.write(line + "\\n")

    def disarm(opts):
        if mode == "second-signal":
            print("callback running", flush=True)
            sys.stdin.readline()  # the test answers after it sent a second signal
        note("disarmed " + opts["servo"])

    if mode == "chain":
        def app_handler(signum, frame):
            note("app handler")
            sys.exit(7)
        signal.signal(signal.SIGTERM, app_handler)

    ctl = safety.default_controller()
    ctl.add_robot("sub", disarm_timeout=60)
    safety.register("sub", ("base", "servo"), disarm, {"servo": "s1"})
    safety.arm("sub")
    print("ready", flush=True)
    if mode == "exit":
        sys.exit(3)
    threading.Event().wait()
''')


def start(tmp_path: Path, mode: str) -> tuple[subprocess.Popen, Path]:
    script = tmp_path / "armed_program.py"
    script.write_text(PROGRAM)
    out = tmp_path / "out.txt"
    proc = subprocess.Popen([sys.executable, str(script), mode, str(out)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert line == "ready\n", line + proc.stderr.read()
    return proc, out


def wait_for_line(proc: subprocess.Popen, text: str) -> None:
    for line in proc.stdout:
        if text in line:
            return
    pytest.fail(f"never printed {text!r}: " + proc.stderr.read())


def finish(proc: subprocess.Popen) -> tuple[str, str]:
    try:
        return proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()


def test_sys_exit_of_an_armed_program_disarms(tmp_path: Path) -> None:
    proc, out = start(tmp_path, "exit")
    _, err = finish(proc)
    assert proc.returncode == 3, err
    assert out.read_text() == "disarmed s1\n"


def test_sigterm_disarms_then_exits_143(tmp_path: Path) -> None:
    proc, out = start(tmp_path, "wait")
    proc.send_signal(signal.SIGTERM)
    _, err = finish(proc)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert out.read_text() == "disarmed s1\n"  # once: the atexit pass finds it disarmed


def test_sigint_disarms_then_raises_keyboard_interrupt(tmp_path: Path) -> None:
    proc, out = start(tmp_path, "wait")
    proc.send_signal(signal.SIGINT)
    _, err = finish(proc)
    assert "KeyboardInterrupt" in err
    assert proc.returncode != 0
    assert out.read_text() == "disarmed s1\n"


def test_sigterm_chains_to_the_applications_handler(tmp_path: Path) -> None:
    proc, out = start(tmp_path, "chain")
    proc.send_signal(signal.SIGTERM)
    _, err = finish(proc)
    assert proc.returncode == 7, err
    assert out.read_text() == "disarmed s1\napp handler\n"


def test_a_second_signal_does_not_skip_the_disarm(tmp_path: Path) -> None:
    proc, out = start(tmp_path, "second-signal")
    proc.send_signal(signal.SIGTERM)
    wait_for_line(proc, "callback running")
    proc.send_signal(signal.SIGTERM)
    wait_for_line(proc, "ignored until the disarm is done")
    proc.stdin.write("go on\n")
    proc.stdin.flush()
    _, err = finish(proc)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert out.read_text() == "disarmed s1\n"


def test_shutdown_disarms_every_armed_robot_in_process() -> None:
    ctl = SafetyController(install_shutdown_hooks=False)
    ran = []
    for name in ("a", "b", "c"):
        ctl.add_robot(name)
        ctl.register(name, ("servo",), lambda opts, n=name: ran.append(n))
    ctl.arm("a")
    ctl.arm("b")
    ctl.shutdown()
    assert sorted(ran) == ["a", "b"]
    assert ctl.last_causes("a")["disarm"] == "shutdown"
    assert all(ctl.state(n) is SafetyState.DISARMED for n in ("a", "b", "c"))


def test_stop_robot_disarms_and_forgets() -> None:
    ctl = SafetyController(install_shutdown_hooks=False)
    ctl.add_robot("s")
    ran = []
    ctl.register("s", ("servo",), ran.append)
    ctl.arm("s")
    report = ctl.stop_robot("s")
    assert report.ok and ran == [{}] and "s" not in ctl.robots()


def test_importing_beambots_installs_no_signal_handler() -> None:
    code = ("import signal, beambots.safety; "
            "print(signal.getsignal(signal.SIGTERM) == signal.SIG_DFL)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, env={**os.environ})
    assert res.stdout.strip() == "True", res.stderr


def test_a_stop_from_a_signal_handler_on_the_thread_holding_the_write_lock_does_not_deadlock():
    # A handler runs on the thread it interrupted: here the cancel_commands hook, which
    # runs under the robot's write lock (topology_down from armed), calls stop_robot on
    # that very thread, as a SIGTERM handler chained after ours might.
    ctl = SafetyController(install_shutdown_hooks=False)
    ctl.add_robot("r")
    calls: list[str] = []

    class Hooks:
        def cancel_commands(self):
            calls.append("cancel_commands")
            ctl.stop_robot("r")  # would wait for the lock this very thread holds

        def prearm_blockers(self):
            return []

    ctl.set_launcher("r", None, Hooks())
    ctl.register("r", ("base", "brake"), lambda opts: calls.append("callback"))
    ctl.arm("r")
    ctl.topology_down("r", "test")
    # the stop ran the callbacks at once, then topology_down ran them as its row says
    assert calls == ["cancel_commands", "callback", "callback"]
    assert ctl.state("r") == "error"
    assert "r" in ctl.robots()  # the stop found it still live: it was not forgotten
    with pytest.raises(SafetyError) as ei:
        ctl.arm("r")
    assert ei.value.code == "stopping"
