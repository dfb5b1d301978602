"""Faults of the guardian: killed, stopped, fed oversize or malformed input.

Each test drives a robot with ``Settings(guardian=True)`` in this process (its guardian
is a real child process) and waits on the callbacks' FIFO and on published messages.
"""

from __future__ import annotations

import os
import signal
import socket
import threading

import fparts
import fslow
import pytest

from beambots import Actuator, Joint, Link, Robot, Settings, safety
from beambots.errors import DisarmFailed, RegistrationError, SafetyError
from beambots.guardian import HEALTH_TOPIC, MAX_LINE
from beambots.operator import process_alive

WAIT = 60.0  # bounds a broken run on a loaded machine; no test waits for it when all is well


class Fifo:
    """A FIFO that callbacks in any process write one line to."""

    def __init__(self, path):
        os.mkfifo(path)
        self.path = str(path)
        self._r = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
        self._w = os.open(path, os.O_WRONLY | os.O_NONBLOCK)  # no EOF between writers
        self._buf = b""

    def lines(self, n, timeout=WAIT):
        import select
        import time
        deadline = time.monotonic() + timeout
        while self._buf.count(b"\n") < n:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            r, _, _ = select.select([self._r], [], [], left)
            if r:
                self._buf += os.read(self._r, 1 << 16)
        parts = self._buf.split(b"\n")
        got, self._buf = parts[:n], b"\n".join(parts[n:])
        return [p.decode() for p in got if p]

    def close(self):
        os.close(self._r)
        os.close(self._w)


@pytest.fixture
def fifo(tmp_path):
    f = Fifo(tmp_path / "cb.fifo")
    yield f
    f.close()


def _robot(fifo_path, **kw):
    class R(Robot):
        settings = Settings(guardian=True, **kw)
        topology = Link("base", Joint("j", Actuator("servo", fparts.Servo, fifo=fifo_path)))

    return R


def _wait_health(sub, healthy):
    while True:
        msg = sub.get(timeout=WAIT)
        assert msg is not None, f"no guardian health {healthy} published"
        if msg.payload.healthy is healthy:
            return msg.payload


def _wait_state(sub, state):
    seen = []
    while True:
        msg = sub.get(timeout=WAIT)
        assert msg is not None, f"never reached {state}: {seen}"
        if msg.path != ("state_machine",):
            continue  # an operational transition (a subtopic)
        seen.append((msg.payload.to_state, msg.payload.cause))
        if msg.payload.to_state == state:
            return msg.payload


def _wait_stopped(pid):
    """Wait until every thread of ``pid`` is in the stopped state (``T``)."""
    import time

    deadline = time.monotonic() + WAIT
    while time.monotonic() < deadline:
        states = set()
        for tid in os.listdir(f"/proc/{pid}/task"):
            try:
                with open(f"/proc/{pid}/task/{tid}/stat", "rb") as f:
                    states.add(f.read().rsplit(b")", 1)[1].split()[0])
            except OSError:
                continue
        if states == {b"T"}:
            return
        time.sleep(0.01)
    raise AssertionError(f"process {pid} did not stop")


def _ran_by(fifo):
    (line,) = fifo.lines(1)
    return int(line.split()[2])


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP])
def test_lost_guardian_disarms_is_reported_and_comes_back(start, fifo, sig):
    robot = start(_robot(fifo.path))
    health = robot.subscribe(HEALTH_TOPIC)
    states = robot.subscribe(("state_machine",))
    g = robot._guardian
    old = g.guardian_pid
    safety.arm(robot)
    _wait_state(states, "armed")
    os.kill(old, sig)
    try:
        lost = _wait_health(health, False)
        assert lost.pid == old and lost.reason
        assert _wait_state(states, "disarming").cause == "guardian_lost"
        _wait_state(states, "disarmed")
        assert _ran_by(fifo) == os.getpid()  # no guardian: the callback ran in-process
        back = _wait_health(health, True)
    finally:
        if sig == signal.SIGSTOP and process_alive(old):
            os.kill(old, signal.SIGKILL)
    assert back.pid != old and back.restarts == 1
    assert robot.safety_controller.last_causes(robot.name)["disarm"] == "guardian_lost"
    # The new guardian has every callback again: the next disarm runs there.
    safety.arm(robot)
    safety.disarm(robot)
    assert _ran_by(fifo) == back.pid


def test_stopped_guardian_does_not_hold_up_a_disarm(start, fifo):
    # A disarm timeout far beyond WAIT: waiting it out (the old behaviour) fails the test.
    # A window long enough that the request, not the hang detector (lost_after = 6 s),
    # is what finds the stopped guardian.
    robot = start(_robot(fifo.path, disarm_timeout=3000.0, guardian_window=2.0))
    g = robot._guardian
    old = g.guardian_pid
    safety.arm(robot)
    os.kill(old, signal.SIGSTOP)
    _wait_stopped(old)  # the stop is asynchronous: the request must meet a stopped guardian
    done = threading.Event()
    box = {}

    def disarm():
        try:
            safety.disarm(robot)
        except Exception as exc:  # reported below
            box["exc"] = exc
        done.set()

    try:
        t = threading.Thread(target=disarm)
        t.start()
        assert done.wait(WAIT), "a stopped guardian held the disarm"
        t.join()
    finally:
        if process_alive(old):  # recovery kills it too
            os.kill(old, signal.SIGKILL)
    assert "exc" not in box, box
    assert safety.state(robot) == "disarmed"
    # In-process; a restarted guardian may also have run it (it is told the robot was
    # disarming when it comes back, and a starved robot's heartbeat may be late).
    ran = [int(line.split()[2]) for line in fifo.lines(1) + fifo.lines(1, timeout=0.5)]
    assert os.getpid() in ran, ran


def test_registrations_beyond_the_request_limit_are_refused_at_registration(start, fifo):
    robot = start(_robot(fifo.path))
    blob = "x" * 8000
    accepted = 0
    with pytest.raises(RegistrationError, match=rf"over the guardian's {MAX_LINE}-byte limit"):
        for i in range(40):
            safety.register(robot, ("extra", str(i)), fparts.mark, {"fifo": fifo.path, "tag": f"e{i}", "pad": blob})
            accepted += 1
    assert 20 < accepted < 40
    safety.arm(robot)
    safety.disarm(robot)  # every accepted entry fits one request: all run in the guardian
    pids = {int(line.split()[2]) for line in fifo.lines(accepted + 1)}
    assert pids == {robot._guardian.guardian_pid}
    assert robot._guardian.healthy


@pytest.mark.parametrize("timeout", [7200.0, float("inf")])
def test_timeout_beyond_the_wire_cap_runs_in_process_and_keeps_the_guardian(start, fifo, timeout):
    robot = start(_robot(fifo.path))
    safety.arm(robot)
    safety.disarm(robot, timeout=timeout)
    assert safety.state(robot) == "disarmed"
    assert _ran_by(fifo) == os.getpid()
    assert robot._guardian.healthy


def test_slow_import_in_the_guardian_fails_that_registration_only(start, fifo):
    robot = start(_robot(fifo.path))
    with pytest.raises(RegistrationError, match="took longer than 5 s in the guardian"):
        safety.register(robot, ("extra", "slow"), fslow.disarm, {})
    assert robot._guardian.healthy
    safety.arm(robot)
    safety.disarm(robot)
    assert _ran_by(fifo) == robot._guardian.guardian_pid


def test_huge_failure_reasons_come_back_cut_and_run_once(start, fifo):
    robot = start(_robot(fifo.path))
    for i in range(5):
        safety.register(robot, ("extra", str(i)), fparts.fail_long, {"fifo": fifo.path, "size": 100_000})
    safety.arm(robot)
    with pytest.raises(DisarmFailed) as info:
        safety.disarm(robot)
    failures = [f for f in info.value.failures if f[0][0] == "extra"]
    assert len(failures) == 5 and all("chars cut" in d for _, _, d in failures)
    lines = fifo.lines(6)
    assert {int(line.split()[2]) for line in lines} == {robot._guardian.guardian_pid}
    assert fifo.lines(1, timeout=0) == []  # nothing ran a second time
    assert robot._guardian.healthy


def test_guardian_refuses_a_deeply_nested_hello_and_keeps_serving(start, fifo):
    robot = start(_robot(fifo.path))
    c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    c.settimeout(WAIT)
    c.connect(robot._guardian.socket_path)
    c.sendall(b"[" * 1900 + b"]" * 1900 + b"\n")
    assert c.recv(100) == b""  # dropped, no traceback in the guardian's reader
    c.close()
    safety.arm(robot)
    safety.disarm(robot)
    assert _ran_by(fifo) == robot._guardian.guardian_pid


def test_a_zombie_is_not_alive():
    import select
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    try:
        # Exited but not reaped (no wait yet): a zombie. Wait for the exit on its pidfd.
        fd = os.pidfd_open(proc.pid)
        select.select([fd], [], [], WAIT)
        os.close(fd)
        assert not process_alive(proc.pid)
    finally:
        proc.wait()
    assert process_alive(os.getpid())


def test_a_locked_journal_never_leaves_heartbeats_unread(start, fifo, tmp_path):
    import sqlite3
    import time

    from beambots.journal import Journal

    journal = tmp_path / "journal.db"
    robot = start(_robot(fifo.path, journal=str(journal), guardian_window=0.5))
    g = robot._guardian
    safety.arm(robot)  # (an arm itself waits for the journal: it must be durable first)
    holder = sqlite3.connect(journal, timeout=WAIT, isolation_level=None)  # waits out a write in flight
    holder.execute("BEGIN EXCLUSIVE")  # another process holding the journal's write lock
    try:
        # The guardian must journal this registration while the lock is held.
        safety.register(robot, ("extra", "late"), fparts.mark, {"fifo": fifo.path, "tag": "late"})
        # Wait, on the guardian's own answers, for far longer than its window: every
        # heartbeat is read and answered although its journal write is stuck.
        seen = g.alive_seen
        deadline = time.monotonic() + WAIT
        while g.alive_seen < seen + 60 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert g.alive_seen >= seen + 60
        assert safety.is_armed(robot) and g.healthy and g.guardian_disarms == 0
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    safety.disarm(robot)
    robot.stop()
    with Journal(journal) as j:
        records = j.records(robot.name)
    # Nothing the guardian queued while the lock was held was lost, and order was kept.
    late = [i for i, r in enumerate(records) if r.kind == "registration" and r.fields.get("path") == ["extra", "late"]]
    assert late, [(r.kind, r.fields) for r in records]
    assert [r.fields["to_state"] for r in records if r.kind == "transition"][-1] == "disarmed"


def test_no_arm_without_a_live_guardian(start, fifo, tmp_path):
    robot = start(_robot(fifo.path))
    g = robot._guardian
    # Keep the guardian down: every restart attempt fails while the journal path is
    # unusable for it (a folder where a file should be).
    bad = tmp_path / "not-a-file"
    bad.mkdir()
    g.journal_path = str(bad)
    health = robot.subscribe(HEALTH_TOPIC)
    os.kill(g.guardian_pid, signal.SIGKILL)
    _wait_health(health, False)
    with pytest.raises(SafetyError) as info:
        safety.arm(robot)
    assert info.value.code == "guardian_unavailable"
    assert any("guardian unavailable" in b for b in safety.arm_blockers(robot))
    assert safety.state(robot) == "disarmed"
    g.journal_path = None  # the next restart attempt succeeds
    _wait_health(health, True)
    safety.arm(robot)
    assert safety.is_armed(robot)


def test_wire_nesting_limit_counts_brackets_outside_strings_only():
    from beambots.guardian._protocol import MAX_DEPTH, ProtocolError, decode, json_depth

    assert json_depth('{"a": "[[[[{{{{", "b": [1, {"c": "\\\\\\"]]"}]}') == 3
    deep = ("[" * (MAX_DEPTH + 1) + "]" * (MAX_DEPTH + 1)).encode()
    with pytest.raises(ProtocolError, match="nested"):
        decode(deep, {"hello"})
    with pytest.raises(ProtocolError, match="nested"):
        decode(b"[" * 1900 + b"]" * 1900, {"hello"})  # RecursionError territory for json.loads


def test_a_connected_guardian_that_dies_is_reconnected_when_it_is_back(tmp_path, fifo):
    import subprocess
    import sys

    from beambots import SafetyController
    from beambots.guardian import GuardianClient

    run = tmp_path / "run"
    run.mkdir(mode=0o700)
    sock = str(run / "g.sock")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))

    def guardian():
        p = subprocess.Popen([sys.executable, "-m", "beambots.guardian", "--socket", sock], env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
        assert p.stdout.readline().startswith(b"ready")
        return p

    first = guardian()
    second = None
    ctl = SafetyController(install_shutdown_hooks=False)
    client = GuardianClient.connect(sock, robot="c")
    try:
        ctl.add_robot("c", runner=client.runner, state_sync=client.journal_proxy,
                      registration_validator=client.validate_registration)
        client.attach(ctl, "c")
        health = ctl.pubsub("c").subscribe(HEALTH_TOPIC)
        states = ctl.pubsub("c").subscribe(("state_machine",))
        ctl.register("c", ("base", "servo"), fparts.mark, {"fifo": fifo.path, "tag": "c"})
        ctl.arm("c")
        first.kill()
        first.wait()
        assert _wait_health(health, False).reason
        assert _wait_state(states, "disarming").cause == "guardian_lost"
        _wait_state(states, "disarmed")
        assert _ran_by(fifo) == os.getpid()  # in-process: no guardian
        with pytest.raises(SafetyError) as info:
            ctl.arm("c")
        assert info.value.code == "guardian_unavailable"
        second = guardian()  # the service manager restarts it
        back = _wait_health(health, True)
        assert back.pid == second.pid and back.restarts == 1
        ctl.arm("c")
        ctl.disarm("c")
        assert _ran_by(fifo) == second.pid  # registered again with the new guardian
    finally:
        client.close()
        ctl.shutdown()
        for p in (first, second):
            if p is not None:
                if p.poll() is None:
                    p.terminate()
                p.wait(WAIT)
                p.stdout.close()


def test_opts_nested_beyond_the_wire_limit_are_refused_at_registration(start, fifo):
    robot = start(_robot(fifo.path))
    deep: object = 1
    for _ in range(40):
        deep = [deep]
    with pytest.raises(RegistrationError, match="nested more than"):
        safety.register(robot, ("extra", "deep"), fparts.mark, {"fifo": fifo.path, "deep": deep})
    assert robot._guardian.healthy


def test_idle_and_oversize_clients_on_the_guardian_socket_change_nothing(start, fifo):
    import time

    from beambots._sockets import connect_unix

    robot = start(_robot(fifo.path))
    g = robot._guardian
    idle = []
    for _ in range(300):  # more than the listen queue holds
        c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        c.setblocking(False)
        try:
            c.connect(g.socket_path)
        except BlockingIOError:
            c.close()
            continue
        idle.append(c)
    big = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    big.settimeout(WAIT)
    try:
        connect_unix(big, g.socket_path, time.monotonic() + WAIT)
        try:
            big.sendall(b"x" * (MAX_LINE + 2))  # no newline: over the line limit
        except (BrokenPipeError, ConnectionResetError):
            pass  # refused before we finished: as good
        assert big.recv(100) == b""  # dropped
        safety.arm(robot)
        safety.disarm(robot)
        assert _ran_by(fifo) == g.guardian_pid and g.healthy
    finally:
        big.close()
        for c in idle:
            c.close()
