"""The private channel: strict JSON lines, peer uid checked, forgers dropped.

``decode`` is tested directly for every refusal; then a real standalone guardian
(``python -m beambots.guardian``) is fed forged and malformed input on real
connections, and a client running as another uid (a forked child that ``setuid``s to
65534) is refused.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import socket
import tempfile
from pathlib import Path

import gcallbacks
import pytest
from ghelpers import StandaloneGuardian, send_control_hello, send_runner_hello

from beambots.guardian import MAX_LINE, GuardianClient, ProtocolError
from beambots.guardian import _protocol as P
from beambots.safety import SafetyController

CONTROL = P.TO_GUARDIAN["control"]


def _line_id(line: bytes) -> str:
    # A test id a command line can name again: pytest's escaped form of bytes that are not
    # UTF-8 ("\\xff\\xfe") is not found when passed back (mutmut re-runs tests by id).
    try:
        return line.decode("utf-8")
    except UnicodeDecodeError:
        return "not-utf-8"


@pytest.mark.parametrize("line, words", [
    (b"\xff\xfe", "not a JSON line"),
    (b"{not json", "not a JSON line"),
    (b"[1, 2]", "expected a JSON object"),
    (b'{"type": "heartbeat", "seq": NaN}', "not a JSON line"),
    (b'{"type": "sudo"}', "unknown message type"),
    (b'{"seq": 1}', "unknown message type"),
    (b'{"type": "disarm", "id": 1, "timeout": 1, "entries": []}', "not allowed here"),
    (b'{"type": "heartbeat"}', "missing field 'seq'"),
    (b'{"type": "heartbeat", "seq": 1, "extra": 2}', "unknown field"),
    (b'{"type": "heartbeat", "seq": true}', "field 'seq' must be a whole number"),
    (b'{"type": "heartbeat", "seq": -1}', "field 'seq' must be a whole number"),
    (b'{"type": "state", "state": "flying", "cause": null}', "field 'state' must be one of"),
    (b'{"type": "unregister", "path": []}', "component path"),
    (b'{"type": "record", "kind": "transition", "fields": {}}', "journal record kind"),
    (b'{"type": "record", "kind": "hardware_error", "fields": []}', "JSON object"),
], ids=lambda v: v if isinstance(v, str) else _line_id(v))
def test_decode_refuses(line, words):
    with pytest.raises(ProtocolError, match=words):
        P.decode(line, CONTROL)


def test_decode_refuses_oversize_and_bad_callback_refs():
    with pytest.raises(ProtocolError, match="exceeds"):
        P.decode(b'{"type":"heartbeat","seq":1}' + b" " * MAX_LINE, CONTROL)
    msg = {"type": "register", "id": 1, "path": ["a"], "callback": "os:system; rm -rf /", "opts": {}}
    with pytest.raises(ProtocolError, match="importable callback reference"):
        P.decode(json.dumps(msg).encode(), P.TO_GUARDIAN["runner"])
    with pytest.raises(ProtocolError, match="exceeds"):
        P.encode({"type": "register", "id": 1, "path": ["a"], "callback": "m:f", "opts": {"x": "y" * MAX_LINE}})


def test_decode_accepts_a_valid_message():
    assert P.decode(b'{"type":"heartbeat","seq":3}', CONTROL) == {"type": "heartbeat", "seq": 3}


@pytest.fixture
def guardian(rundir, journal_path):
    g = StandaloneGuardian(rundir / "guardian.sock", journal_path)
    yield g
    g.stop()


def _connect(path: str) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(60)
    s.connect(path)
    return s


def _hello(s: socket.socket, robot: str) -> dict:
    send_control_hello(s, json.dumps({"type": "hello", "v": 1, "role": "control", "robot": robot,
                                      "window": 30}).encode() + b"\n")
    line = s.makefile("rb").readline()
    return json.loads(line)


def _dropped(s: socket.socket) -> bool:
    """True when the guardian closed the connection (recv sees end of stream)."""
    try:
        while True:
            data = s.recv(65536)
            if not data:
                return True
    except ConnectionResetError:
        return True


@pytest.mark.parametrize("payload, words", [
    (b"garbage\n", "not a JSON line"),
    (b'{"type": "hello", "v": 1, "role": "root", "robot": "x"}\n', "field 'role'"),
    (b'{"type": "hello", "v": 99, "role": "control", "robot": "x"}\n', "protocol version 99"),
    (b'{"type": "heartbeat", "seq": 1}\n', "not allowed here"),
    (b"x" * (MAX_LINE + 10), "longer than"),
], ids=["garbage", "bad-role", "bad-version", "no-hello", "oversize"])
def test_forged_hello_is_refused_and_dropped(guardian, payload, words):
    s = _connect(guardian.socket)
    try:
        s.sendall(payload)
        assert _dropped(s)
    finally:
        s.close()
    line = guardian.wait_log(r"refused message from pid \d+.*bad hello")
    assert words in line


def test_forged_message_on_a_session_is_dropped(guardian):
    s = _connect(guardian.socket)
    try:
        welcome = _hello(s, "forged")
        assert welcome["type"] == "welcome"
        s.sendall(b'{"type": "transition", "from_state": null, "to_state": "armed", "event": "arm", '
                  b'"cause": "api", "password": "x"}\n')
        assert _dropped(s)
    finally:
        s.close()
    assert "unknown field(s) ['password']" in guardian.wait_log(r"robot 'forged': refused message")


def test_runner_without_the_session_token_is_refused(guardian):
    ctl = _connect(guardian.socket)
    s = _connect(guardian.socket)
    try:
        assert _hello(ctl, "r2")["type"] == "welcome"
        claim = send_runner_hello(s, json.dumps({"type": "hello", "v": 1, "role": "runner", "robot": "r2",
                                                 "session": "0" * 32}).encode() + b"\n")
        assert _dropped(s)
        claim.close()
    finally:
        s.close()
        ctl.close()
    guardian.wait_log(r"runner for robot 'r2' without a valid session token")


@pytest.mark.parametrize(("passed", "words"), [
    ("nothing", "a runner connection must pass its claim pipe with the hello (SCM_RIGHTS); none came"),
    ("a file", "the descriptor passed with the hello is not a pipe"),
    ("two pipes", "2 descriptors passed, at most 1 expected"),
])
def test_a_runner_hello_without_exactly_one_claim_pipe_is_refused_by_name(guardian, tmp_path, passed, words):
    """The claim pipe decides who runs a late disarm (docs/guardian.md, "A shared
    guardian"): a runner connection without one could never be told apart from one
    whose robot took its request back, so it is refused at the hello."""
    ctl = _connect(guardian.socket)
    s = _connect(guardian.socket)
    opened: list[int] = []
    try:
        session = _hello(ctl, "r3")["session"]
        hello = json.dumps({"type": "hello", "v": 1, "role": "runner", "robot": "r3", "session": session}).encode()
        if passed == "nothing":
            s.sendall(hello + b"\n")
        else:
            if passed == "a file":
                opened.append(os.open(tmp_path / "plain", os.O_RDWR | os.O_CREAT))
            else:
                for _ in range(2):
                    opened += os.pipe()
            socket.send_fds(s, [hello + b"\n"], opened[::2] if passed == "two pipes" else opened)  # read ends
        assert _dropped(s)
    finally:
        s.close()
        ctl.close()
        for fd in opened:
            os.close(fd)
    assert words in guardian.wait_log(r"pid \d+, dropping its connection: bad hello: ")


def test_a_peer_that_makes_its_claim_pipe_blocking_cannot_freeze_the_guardian_for_other_robots(guardian, fifo):
    """A same-uid peer keeps its own descriptor of the claim pipe it passed, clears
    O_NONBLOCK there (the flag belongs to the open file description) and sends a
    disarm with the pipe empty. The guardian reads through a description of its own,
    so it drops that request at once, and another robot's disarm still runs in it."""
    ctl = _connect(guardian.socket)
    s = _connect(guardian.socket)
    r, w = os.pipe2(os.O_NONBLOCK)
    good = GuardianClient.connect(guardian.socket, robot="good", window=5.0)
    controller = SafetyController(install_shutdown_hooks=False)
    try:
        session = _hello(ctl, "evil")["session"]
        socket.send_fds(s, [json.dumps({"type": "hello", "v": 1, "role": "runner", "robot": "evil",
                                        "session": session}).encode() + b"\n"], [r])
        assert json.loads(s.makefile("rb").readline())["type"] == "welcome"
        fcntl.fcntl(r, fcntl.F_SETFL, 0)  # blocking, on the description the guardian was given
        s.sendall(json.dumps({"type": "disarm", "id": 7, "timeout": 5.0, "entries": []}).encode() + b"\n")
        guardian.wait_log(r"robot 'evil' took disarm request 7 back before this guardian took it")
        controller.add_robot("good", runner=good.runner, state_sync=good.journal_proxy,
                             registration_validator=good.validate_registration)
        good.attach(controller, "good")
        controller.register("good", ("base", "a"), gcallbacks.mark, {"fifo": fifo.path, "tag": "good"})
        controller.arm("good")
        controller.disarm("good")
        assert [x.split()[:3] for x in fifo.lines(1)] == [["ran", "good", str(guardian.proc.pid)]]  # in the guardian
        assert good.healthy
    finally:
        controller.shutdown()
        good.close()
        s.close()
        ctl.close()
        os.close(r)
        os.close(w)


def test_a_second_session_for_the_same_robot_is_refused(guardian):
    a = _connect(guardian.socket)
    b = _connect(guardian.socket)
    try:
        assert _hello(a, "r3")["type"] == "welcome"
        send_control_hello(b, json.dumps({"type": "hello", "v": 1, "role": "control", "robot": "r3"}).encode()
                           + b"\n")
        assert _dropped(b)
    finally:
        a.close()
        b.close()
    guardian.wait_log(r"robot 'r3' already has a session")


def _connect_as(uid: int, path: str) -> int:
    """Fork; the child drops to ``uid``, connects and reports: 0 = guardian closed on
    us, 1 = connect refused by the filesystem (EACCES), 2 = anything else."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: no pytest machinery from here on
        code = 2
        try:
            os.close(r)
            os.setgid(uid)
            os.setuid(uid)
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.settimeout(60)
            try:
                s.connect(path)
            except PermissionError:
                code = 1
            else:
                try:
                    s.sendall(json.dumps({"type": "hello", "v": 1, "role": "control",
                                          "robot": "intruder"}).encode() + b"\n")
                    code = 0 if s.recv(100) == b"" else 2
                except (ConnectionResetError, BrokenPipeError):
                    code = 0  # closed before or while we wrote: refused all the same
        except BaseException:
            code = 2
        finally:
            os.write(w, bytes([code]))
            os._exit(0)
    os.close(w)
    try:
        with os.fdopen(r, "rb") as f:
            got = f.read(1)
    finally:
        os.waitpid(pid, 0)
    return got[0] if got else 2


@pytest.fixture
def public_base():
    """A directory every user can traverse (pytest's tmp_path parents are 0700)."""
    base = tempfile.mkdtemp(prefix="beambots-guardian-test-")
    os.chmod(base, 0o755)
    yield Path(base)
    shutil.rmtree(base)


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to run a client as another uid (os.setuid)")
def test_another_uid_is_refused_by_peer_credentials(public_base, journal_path):
    shared = public_base / "shared"
    shared.mkdir()
    os.chmod(shared, 0o755)  # reachable by others: only SO_PEERCRED keeps them out
    g = StandaloneGuardian(shared / "guardian.sock", journal_path)
    try:
        os.chmod(g.socket, 0o777)  # even with the socket file wide open
        assert _connect_as(65534, g.socket) == 0
        g.wait_log(r"refused connection from pid \d+ uid 65534: only uid 0 may connect")
        assert "intruder" not in g.log_text()
    finally:
        g.stop()


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to run a client as another uid (os.setuid)")
def test_another_uid_cannot_reach_a_socket_in_a_0700_directory(public_base, journal_path):
    private = public_base / "private"
    private.mkdir(mode=0o700)
    g = StandaloneGuardian(private / "guardian.sock", journal_path)
    try:
        assert _connect_as(65534, g.socket) == 1
    finally:
        g.stop()


def test_guardian_refuses_a_runtime_directory_writable_by_others(tmp_path):
    d = tmp_path / "open"
    d.mkdir()
    os.chmod(d, 0o777)
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "beambots.guardian", "--socket", str(d / "g.sock")],
                         capture_output=True, timeout=60)
    assert out.returncode == 2
    assert b"not writable by group/others" in out.stderr


@pytest.mark.parametrize(("mtype", "shown"), [
    ("sudo", "'sudo'"),
    ("t" * 78, repr("t" * 78)),  # a repr of exactly 80 characters is shown whole
    ("t" * 79, repr("t" * 79)[:77] + "..."),  # 81: its first 77, then "..."
    (None, "None"),
])
def test_an_unknown_message_type_is_named_whole_or_cut_at_80_characters(mtype, shown):
    with pytest.raises(ProtocolError) as err:
        P.decode(json.dumps({"type": mtype}).encode(), CONTROL)
    assert str(err.value) == f"unknown message type {shown}"


def test_a_bad_field_is_named_with_its_value():
    with pytest.raises(ProtocolError) as err:
        P.decode(b'{"type": "heartbeat", "seq": "one"}', CONTROL)
    assert str(err.value).endswith("got 'one'"), str(err.value)
