"""The operator socket itself: private folder, peer uid, strict request schema."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from beambots import operator
from beambots.cli import main

SCRIPT = Path(__file__).with_name("robot_process.py")


def raw(path: Path, data: bytes) -> dict:
    """Send raw bytes, return the decoded answer line."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(30)
        s.connect(str(path))
        s.sendall(data)
        buf = b""
        while b"\n" not in buf:
            chunk = s.recv(65536)
            if not chunk:
                break
            buf += chunk
    return json.loads(buf)


@pytest.mark.parametrize("data, message", [
    (b"not json\n", "request is not valid JSON"),
    (b"[1, 2]\n", "request must be a JSON object"),
    (b'{"op": "reboot"}\n', "unknown op 'reboot'"),
    (b'{"op": "__import__(\'os\')"}\n', "unknown op"),
    (b'{"op": "status", "command": "rm -rf /"}\n', "unexpected key(s) command"),
    (b'{"op": "status", "op": "arm"}\n', "duplicate key 'op'"),
    (b'{"op": "arm"}\n', "op 'arm': missing key(s) robot"),
    (b'{"op": "force_disarm", "robot": "tiny"}\n', "missing key(s) reason"),
    (b'{"op": "force_disarm", "robot": "tiny", "reason": ""}\n', "reason must be a non-empty"),
    (b'{"op": "arm", "robot": "../etc"}\n', "robot must be a robot name"),
    (b'{"op": "arm", "robot": 7}\n', "robot must be a robot name"),
    (b'{"op": "arm", "robot": "tiny", "reason": "x"}\n', "unexpected key(s) reason"),
    (b'{"op": "status", "robot": NaN}\n', "NaN is not JSON"),
    (b"\xff\xfe\n", "not UTF-8"),
    (b'{"op": "status", "robot": "' + b"a" * 5000 + b'"}\n', "request longer than 4096 bytes"),
])
def test_bad_requests_get_an_error_and_the_server_keeps_serving(spawn, data, message):
    p = spawn("tiny")
    resp = raw(p.socket, data)
    assert resp["ok"] is False
    assert resp["error"]["code"] == "bad_request"
    assert message in resp["error"]["message"]
    ok = operator.request(p.socket, {"op": "status"})
    assert ok["ok"] and [r["name"] for r in ok["robots"]] == ["tiny"]


def test_a_request_ended_by_eof_instead_of_newline_is_served(spawn):
    p = spawn("tiny")
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(30)
        s.connect(str(p.socket))
        s.sendall(b'{"op": "status", "robot": "tiny"}')
        s.shutdown(socket.SHUT_WR)
        resp = json.loads(s.makefile("rb").readline())
    assert resp["ok"] and resp["robots"][0]["safety_state"] == "disarmed"


def test_unknown_robot_on_the_wire(spawn):
    p = spawn("tiny")
    resp = operator.request(p.socket, {"op": "arm", "robot": "ghost"})
    assert resp["error"]["code"] == "not_running"
    assert "running here: tiny" in resp["error"]["message"]


def test_folder_and_socket_modes(spawn, runtime):
    p = spawn("tiny")
    assert oct(os.stat(runtime).st_mode & 0o777) == "0o700"
    assert oct(os.lstat(p.socket).st_mode & 0o777) == "0o600"
    assert p.socket == runtime / f"{p.pid}.sock"


def _start_robot_process(runtime: Path, tmp_path: Path) -> subprocess.CompletedProcess:
    control = tmp_path / "control"
    control.mkdir(exist_ok=True)
    env = dict(os.environ, BEAMBOTS_RUNTIME_DIR=str(runtime), OPS_TEST_CONTROL=str(control))
    return subprocess.run([sys.executable, str(SCRIPT), "tiny"], env=env, input="",
                          capture_output=True, text=True, timeout=60)


def test_runtime_folder_with_the_wrong_mode_is_refused(runtime, tmp_path, capsys):
    runtime.mkdir(mode=0o755)
    os.chmod(runtime, 0o755)
    # The robot process refuses to offer a socket there...
    done = _start_robot_process(runtime, tmp_path)
    assert done.returncode != 0
    assert f"runtime folder {runtime} has mode 0755, expected 0700" in done.stderr
    assert f"chmod 700 {runtime}" in done.stderr
    # ...and the client refuses to trust one found there.
    assert main(["status"]) == 2
    err = capsys.readouterr().err
    assert f"runtime folder {runtime} has mode 0755" in err and "[code: unsafe_runtime_dir]" in err
    assert os.listdir(runtime) == []


def test_runtime_folder_that_is_a_symlink_is_refused(runtime, tmp_path, capsys):
    real = tmp_path / "real"
    real.mkdir(mode=0o700)
    runtime.symlink_to(real)
    done = _start_robot_process(runtime, tmp_path)
    assert done.returncode != 0
    assert f"runtime folder {runtime} is a symlink" in done.stderr
    assert main(["status"]) == 2
    assert "is a symlink" in capsys.readouterr().err


@pytest.mark.skipif(os.geteuid() != 0, reason="chown to another uid needs root")
def test_runtime_folder_owned_by_someone_else_is_refused(runtime, tmp_path, capsys):
    runtime.mkdir(mode=0o700)
    os.chown(runtime, 65534, 65534)
    done = _start_robot_process(runtime, tmp_path)
    assert done.returncode != 0
    assert f"runtime folder {runtime} is owned by uid 65534, not by us" in done.stderr
    # A client trusts another user's folder only as root (who may operate any user's
    # robots): there it finds no robot (1); anyone else is refused the folder (2).
    assert main(["status"]) == (1 if os.geteuid() == 0 else 2)


def _as_nobody(sock: Path, data: bytes) -> str:
    """Fork; the child becomes uid 65534 and asks ``sock``; returns what it got."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: only raw syscalls, then _exit (never back into pytest)
        os.close(r)
        try:
            os.setgid(65534)
            os.setuid(65534)
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.settimeout(30)
            try:
                s.connect(str(sock))
            except PermissionError:
                out = b"EACCES"
            else:
                try:
                    s.sendall(data)
                except BrokenPipeError:
                    pass  # the server answers a refused uid before reading its request
                out = s.makefile("rb").readline()
            os.write(w, out)
        except BaseException as exc:  # say what went wrong instead of returning nothing
            os.write(w, f"child error: {exc!r}".encode())
        finally:
            os._exit(0)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        got = f.read()
    os.waitpid(pid, 0)
    return got.decode()


@pytest.fixture
def open_runtime(monkeypatch):
    """A runtime folder directly under /tmp (pytest's tmp_path sits in a 0700 folder), so
    that loosening its mode really lets uid 65534 reach the socket."""
    d = Path(tempfile.mkdtemp(prefix="beambots-ops-test-"))
    monkeypatch.setenv("BEAMBOTS_RUNTIME_DIR", str(d))
    yield d
    shutil.rmtree(d, ignore_errors=True)


@pytest.mark.skipif(os.geteuid() != 0, reason="setuid to another user needs root")
def test_a_request_from_another_uid_is_refused(spawn, open_runtime, capsys):
    runtime = open_runtime
    p = spawn("tiny", runtime_dir=runtime)
    request = b'{"op": "arm", "robot": "tiny"}\n'
    # The private folder keeps another user out at connect()...
    assert _as_nobody(p.socket, request) == "EACCES"
    # ...and with the permissions loosened by mistake, SO_PEERCRED still does.
    os.chmod(runtime, 0o711)
    os.chmod(p.socket, 0o666)
    try:
        got = _as_nobody(p.socket, request)
    finally:
        os.chmod(runtime, 0o700)
        os.chmod(p.socket, 0o600)
    assert got.startswith("{"), got
    resp = json.loads(got)
    assert resp["ok"] is False
    assert resp["error"]["code"] == "permission_denied"
    assert "uid 65534 may not use the operator socket" in resp["error"]["message"]
    capsys.readouterr()
    assert main(["status", "--json"]) == 0
    (r,) = json.loads(capsys.readouterr().out)["robots"]
    assert r["safety_state"] == "disarmed"  # the refused arm did nothing
    p.stop()
    assert not p.socket.exists()


def test_in_process_enrol_and_withdraw(runtime, monkeypatch):
    from beambots import Robot, SafetyController

    class Bare(Robot):
        pass

    ctl = SafetyController(install_shutdown_hooks=False)
    robot = Bare.start(safety_controller=ctl, name="bare")
    try:
        path = operator.enroll(robot)
        assert operator.enroll(robot) == path  # idempotent
        assert path == runtime / f"{os.getpid()}.sock" and path.exists()
        assert [r.name for r in operator.enrolled()] == ["bare"]
        resp = operator.request(path, {"op": "status", "robot": "bare"})
        assert resp["robots"][0]["operational_state"] == "disarmed"
        assert operator.find_sockets() == [(os.getpid(), path)]
    finally:
        robot.stop()
        operator.withdraw(robot)
        ctl.shutdown()
    assert operator.server_socket() is None
    assert not path.exists()
    operator.withdraw(robot)  # idempotent


def test_disabled_by_environment(runtime, monkeypatch):
    monkeypatch.setenv("BEAMBOTS_OPERATOR", "off")

    class Named:
        name = "x"

    assert operator.enroll(Named()) is None
    assert not runtime.exists()


def test_runtime_dir_resolution(monkeypatch):
    monkeypatch.setenv("BEAMBOTS_RUNTIME_DIR", "/somewhere/private")
    assert operator.runtime_dir() == Path("/somewhere/private")
    monkeypatch.delenv("BEAMBOTS_RUNTIME_DIR")
    monkeypatch.setenv("XDG_RUNTIME_DIR", "/run/user/1000")
    assert operator.runtime_dir() == Path("/run/user/1000/beambots")
    monkeypatch.delenv("XDG_RUNTIME_DIR")
    assert operator.runtime_dir() == Path(f"/tmp/beambots-{os.geteuid()}")


def test_robot_start_and_stop_enrol_and_withdraw(runtime):
    from beambots import Robot, SafetyController

    class Wired(Robot):
        pass

    ctl = SafetyController(install_shutdown_hooks=False)
    robot = Wired.start(safety_controller=ctl, name="wired")
    try:
        # A robot that is not enrolled is unreachable by `beambots status`: a failure, never a skip.
        assert robot in operator.enrolled(), "Robot.start() did not enrol the robot on the operator socket"
        path = operator.server_socket()
        assert path is not None and path.exists()
    finally:
        robot.stop()
        ctl.shutdown()
    assert robot not in operator.enrolled()
    assert not path.exists()


def test_disarm_of_every_robot_disarms_them_all_when_no_thread_can_be_started(runtime, monkeypatch):
    """``disarm`` without a robot runs one thread per robot; a process out of threads
    (``Thread.start`` raising) still disarms every robot, on the request's thread, and
    answers for each, instead of stopping at the first robot it could not start."""
    import threading

    from beambots import Robot, SafetyController, safety

    class Bare(Robot):
        pass

    real_start = threading.Thread.start

    def start(self: threading.Thread) -> None:
        if self.name.startswith("beambots-operator-disarm:"):
            raise RuntimeError("can't start new thread")
        real_start(self)

    ctl = SafetyController(install_shutdown_hooks=False)
    robots = [Bare.start(safety_controller=ctl, name=n) for n in ("one", "two")]
    try:
        for r in robots:
            safety.arm(r)
        path = operator.enroll(robots[0])
        operator.enroll(robots[1])
        monkeypatch.setattr(threading.Thread, "start", start)
        resp = operator.request(path, {"op": "disarm"})
        monkeypatch.undo()
        assert resp["ok"] is True, resp
        assert sorted(a["name"] for a in resp["robots"]) == ["one", "two"]
        assert [safety.state(r).value for r in robots] == ["disarmed", "disarmed"]
    finally:
        monkeypatch.undo()
        for r in robots:
            r.stop()
            operator.withdraw(r)
        ctl.shutdown()
