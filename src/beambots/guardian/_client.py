"""The robot side of the guardian: spawn/connect, heartbeat, runner, journal proxy.

Everything here runs in the ROBOT process. Its job is to keep the guardian's view of
the robot exact and current:

* registrations go to the guardian synchronously (it imports the callback and answers
  before :meth:`GuardianClient.validate_registration` returns);
* transitions go synchronously too, through :attr:`GuardianClient.journal_proxy`,
  which the controller calls under the robot's write lock before it publishes: when
  ``arm()`` returns, the guardian already knows the robot is armed;
* heartbeats go from a dedicated thread every ``window / 10`` seconds.

Disarm runs (:attr:`GuardianClient.runner`) are request/response on their own
connections, so a run never waits behind heartbeats or records.
"""

from __future__ import annotations

import ctypes
import logging
import os
import select
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from beambots.errors import RegistrationError, SafetyError
from beambots.journal import jsonable
from beambots.safety import CallbackResult, DisarmReport, Entry, ThreadExecutor

from . import _protocol as P
from ._callbacks import callback_ref, check_opts

__all__ = ["GuardianClient", "GuardianRunner", "JournalProxy"]

log = logging.getLogger("beambots.guardian.client")

GRACE = 1.0  # seconds past a run's timeout before the guardian counts as unresponsive
SEND_TIMEOUT = 2.0  # a control send blocked this long means the guardian is not reading
REQUEST_TIMEOUT = 10.0  # registration round trip

# Sending a disarm request while HOLDING the GIL. Any Python socket call releases the
# GIL around its syscall; with CPU-bound threads waiting, getting it back costs at
# least one switch interval (5 ms) and often several, which is the delay the guardian
# exists to avoid. libc send() through ctypes.PyDLL keeps the GIL (PyDLL does not
# release it), and with MSG_DONTWAIT it cannot block: a short request fits in the
# socket buffer; anything left over goes through sock.sendall.
try:
    _libc_send: Any = ctypes.PyDLL(None, use_errno=True).send
    _libc_send.argtypes = (ctypes.c_int, ctypes.c_char_p, ctypes.c_size_t, ctypes.c_int)
    _libc_send.restype = ctypes.c_ssize_t
except (OSError, AttributeError):  # not glibc/musl: the plain path still works
    _libc_send = None
_SEND_FLAGS = getattr(socket, "MSG_DONTWAIT", 0) | getattr(socket, "MSG_NOSIGNAL", 0)


def _send_holding_gil(sock: socket.socket, data: bytes) -> None:
    if _libc_send is not None:
        n = _libc_send(sock.fileno(), data, len(data), _SEND_FLAGS)
        if n == len(data):
            return
        data = data[max(n, 0):]
    sock.sendall(data)


def _timeval(seconds: float) -> bytes:
    seconds = max(seconds, 0.001)
    return struct.pack("ll", int(seconds), int((seconds % 1) * 1e6))


class _RunnerConn:
    """A request/response connection; used by one thread at a time (pooled)."""

    def __init__(self, sock: socket.socket) -> None:
        # Blocking mode with kernel timeouts (SO_RCVTIMEO): a blocking recv releases the
        # GIL once; Python's own timeout mode would poll() first and release it twice.
        sock.settimeout(None)
        self.sock = sock
        self.reader = P.LineReader(sock)

    def request(self, msg: dict[str, Any], expect: frozenset[str], timeout: float) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO, _timeval(timeout))
        _send_holding_gil(self.sock, P.encode(msg))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, _timeval(deadline - time.monotonic()))
        try:
            line = self.reader.read_line()
        except BlockingIOError:  # SO_RCVTIMEO expired
            raise TimeoutError(f"guardian did not answer {msg['type']} within {timeout:.3f} s") from None
        if line is None:
            raise ConnectionError("guardian closed the connection")
        reply = P.decode(line, expect)
        if reply.get("id") != msg["id"]:
            raise P.ProtocolError(f"reply for request {reply.get('id')}, expected {msg['id']}")
        return reply

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass


class GuardianRunner:
    """Runner protocol (docs/internals.md): ``run(robot, entries, timeout) -> DisarmReport``.

    Runs the callbacks IN THE GUARDIAN: the calling thread sends one request and
    blocks on the answer, so it needs the robot's GIL only to send and to return. When
    the guardian is gone or does not answer within ``timeout + 1 s``, the run falls
    back to an in-process :class:`~beambots.safety.ThreadExecutor` (logged
    CRITICAL): the callbacks run either way.
    """

    def __init__(self, client: GuardianClient) -> None:
        self._client = client
        self._fallback: ThreadExecutor | None = None
        self._lock = threading.Lock()

    def run(self, robot: str, entries: Sequence[Entry], timeout: float) -> DisarmReport:
        """Run every entry's callback in the guardian, each within ``timeout`` seconds.

        Runs on the caller's thread (the controller's), which only waits.
        """
        entries = tuple(entries)
        c = self._client
        if c.healthy and entries:
            try:
                wire = [{"path": list(e.path), "callback": c._ref(e), "opts": dict(e.opts)} for e in entries]
            except RegistrationError as exc:
                log.critical("guardian runner: robot %r: %s; running this disarm in-process", robot, exc)
            else:
                try:
                    reply = c._request({"type": "disarm", "timeout": timeout, "entries": wire},
                                       frozenset({"result"}), timeout + GRACE)
                except (OSError, P.ProtocolError) as exc:
                    c._lost(f"disarm request failed: {exc}")
                else:
                    results = tuple(CallbackResult(tuple(r["path"]), r["ok"], r["kind"], r["detail"], r["seconds"])
                                    for r in reply["results"])
                    if len(results) == len(entries):
                        return DisarmReport(robot, timeout, results, reply["seconds"])
                    c._lost(f"guardian answered {len(results)} results for {len(entries)} callbacks")
        if not entries:
            return DisarmReport(robot, timeout, (), 0.0)
        with self._lock:
            if self._fallback is None:
                self._fallback = ThreadExecutor(warm=0)
            fallback = self._fallback
        log.critical("guardian runner: robot %r: guardian unavailable; running %d disarm callbacks in-process",
                     robot, len(entries))
        return fallback.run(robot, entries, timeout)


class JournalProxy:
    """Journal protocol (``record(kind, robot, **fields)``) that forwards to the guardian.

    Transitions become ``transition`` messages (the guardian applies them to its view
    of the robot and journals them); deregistrations also drop the guardian's entry.
    When the guardian is gone, records go to a local :class:`~beambots.journal.Journal`
    on ``journal_path`` (the controller writes the journal when the guardian cannot).
    """

    def __init__(self, client: GuardianClient) -> None:
        self._client = client
        self._local: Any = None
        self._lock = threading.Lock()

    def record(self, kind: str, robot: str, /, **fields: Any) -> None:
        """Forward one record; called synchronously by the controller."""
        c = self._client
        data = jsonable(fields)
        if kind == "transition":
            msg: dict[str, Any] = {"type": "transition", "from_state": data.get("from_state"),
                                   "to_state": data.get("to_state"), "event": data.get("event"),
                                   "cause": data.get("cause")}
        else:
            msg = {"type": "record", "kind": kind, "fields": data}
        if c.healthy and c._send(msg):
            return
        self._record_locally(kind, robot, fields)

    def _record_locally(self, kind: str, robot: str, fields: dict[str, Any]) -> None:
        path = self._client.journal_path
        if path is None:
            return
        from beambots.journal import Journal

        with self._lock:
            if self._local is None:
                self._local = Journal(path)
            self._local.record(kind, robot, **fields)

    def close(self) -> None:
        with self._lock:
            if self._local is not None:
                self._local.close()
                self._local = None


class GuardianClient:
    """A robot's connection to its guardian. Build with :meth:`spawn` or :meth:`connect`.

    Attributes:
        robot: the robot's name.
        runner: a :class:`GuardianRunner` for ``SafetyController.add_robot(runner=...)``.
        journal_path: the journal the guardian writes (None for none).
        healthy: False once the guardian was lost (callbacks then run in-process).
        guardian_pid: the guardian's pid (from ``SO_PEERCRED``).
        guardian_disarms: how many times the guardian told us it disarmed on its own.
    """

    def __init__(self, robot: str, socket_path: str, *, window: float = 0.5, disarm_timeout: float = 5.0,
                 journal_path: str | None = None, process: subprocess.Popen[bytes] | None = None,
                 rundir: str | None = None) -> None:
        if not isinstance(robot, str) or not P.NAME.fullmatch(robot):
            raise ValueError(f"guardian: robot name {robot!r} must match {P.NAME.pattern}")
        self.robot = robot
        self.socket_path = socket_path
        self.window = float(window)
        self.disarm_timeout = float(disarm_timeout)
        self.journal_path = journal_path
        self._process = process
        self._rundir = rundir
        self.healthy = True
        self.guardian_disarms = 0
        self._controller: Any = None
        self._proxy = JournalProxy(self)
        self._proxy_used = False
        self.runner = GuardianRunner(self)
        self._refs: dict[Any, str] = {}
        self._ids = 0
        self._ids_lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._pool: list[_RunnerConn] = []
        self._pool_lock = threading.Lock()
        self._stop = threading.Event()
        self._subscription: Any = None
        self._control = self._open("control")
        self.guardian_pid = P.peer_credentials(self._control)[0]
        self._reader = threading.Thread(target=self._read_loop, name=f"beambots-guardian-reader:{robot}",
                                        daemon=True)
        self._reader.start()
        self._beat = threading.Thread(target=self._heartbeat_loop, name=f"beambots-guardian-heartbeat:{robot}",
                                      daemon=True)
        self._beat.start()

    # ---------------------------------------------------------------- building
    @classmethod
    def spawn(cls, *, robot: str, journal_path: str | None = None, window: float = 0.5,
              disarm_timeout: float = 5.0, ready_timeout: float = 30.0) -> GuardianClient:
        """Start ``python -m beambots.guardian --once`` for this robot and connect to it.

        The socket lives in a fresh 0700 directory (``$XDG_RUNTIME_DIR`` or the temp
        dir). The guardian runs in its own session, so a terminal's Ctrl-C or a kill
        of the robot's process group does not take it down with the robot; it gets the
        robot's ``sys.path`` so it imports the same callback modules.

        Raises:
            SafetyError: code ``guardian_failed`` if it did not start within
                ``ready_timeout`` (its exit status is in the message).
        """
        rundir = tempfile.mkdtemp(prefix="beambots-guardian-", dir=os.environ.get("XDG_RUNTIME_DIR") or None)
        sock = os.path.join(rundir, "guardian.sock")
        cmd = [sys.executable, "-m", "beambots.guardian", "--socket", sock, "--once", "--window", repr(window)]
        if journal_path:
            cmd += ["--journal", os.path.abspath(journal_path)]
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(os.path.abspath(p or os.curdir) for p in sys.path)
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, env=env,
                                start_new_session=True)
        assert proc.stdout is not None
        try:
            line = _read_ready(proc, ready_timeout)
            if not line.startswith(b"ready "):
                raise SafetyError("guardian_failed", f"robot {robot!r}: the guardian did not start (exit status "
                                  f"{proc.poll()}, said {line!r}); see its log on stderr", robot=robot)
            return cls(robot, sock, window=window, disarm_timeout=disarm_timeout,
                       journal_path=os.path.abspath(journal_path) if journal_path else None, process=proc,
                       rundir=rundir)
        except BaseException:
            proc.kill()
            proc.wait()
            shutil.rmtree(rundir, ignore_errors=True)
            raise
        finally:
            proc.stdout.close()

    @classmethod
    def connect(cls, socket_path: str, *, robot: str, window: float = 0.5, disarm_timeout: float = 5.0,
                journal_path: str | None = None) -> GuardianClient:
        """Connect to a guardian already running (``beambots guardian`` under systemd, say)."""
        return cls(robot, socket_path, window=window, disarm_timeout=disarm_timeout, journal_path=journal_path)

    def _open(self, role: str) -> socket.socket:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            sock.settimeout(REQUEST_TIMEOUT)
            sock.connect(self.socket_path)
            pid, uid, _ = P.peer_credentials(sock)
            if uid != os.geteuid():
                raise PermissionError(f"guardian socket {self.socket_path} is served by uid {uid}, not us "
                                      f"({os.geteuid()}): refusing to send it our callbacks")
            if self._process is not None and pid != self._process.pid:
                raise PermissionError(f"guardian socket {self.socket_path} is served by pid {pid}, not the "
                                      f"guardian we spawned ({self._process.pid})")
            hello: dict[str, Any] = {"type": "hello", "v": P.VERSION, "role": role, "robot": self.robot}
            if role == "control":
                hello.update(window=self.window, timeout=self.disarm_timeout)
            else:
                hello["session"] = self._session
            sock.sendall(P.encode(hello))
            reader = P.LineReader(sock)
            line = reader.read_line()
            if line is None:
                raise ConnectionError(f"guardian at {self.socket_path} refused the {role} connection "
                                      "(see its log)")
            welcome = P.decode(line, {"welcome"})
            if role == "control":
                self._session = welcome["session"]
                self._control_reader = reader  # keeps whatever arrived after the welcome
            sock.settimeout(SEND_TIMEOUT)
            return sock
        except BaseException:
            sock.close()
            raise

    # ---------------------------------------------------------------- protocol
    @property
    def journal_proxy(self) -> JournalProxy:
        """Journal-protocol object for ``SafetyController.add_robot(journal=...)``.

        Pass it whenever the guardian is on, journal file or not: it is how the
        guardian learns each transition synchronously (and deregistrations).
        """
        self._proxy_used = True
        return self._proxy

    def validate_registration(self, path: tuple[str, ...], disarm: Callable[..., object],
                              opts: Mapping[str, Any]) -> None:
        """Registration validator: refuse what the guardian cannot run; register the rest there.

        Runs on the registering thread and waits for the guardian's answer.

        Raises:
            RegistrationError: a lambda, local function or class, bound method,
                ``__main__`` function or partial; opts that are not JSON; or the guardian
                could not import the callback (its reason in the message).
        """
        ref = callback_ref(disarm, path=path, robot=self.robot)
        wire_opts = check_opts(opts, path=path, robot=self.robot)
        if not self.healthy:
            log.critical("guardian: robot %r: guardian unavailable; %s registered in-process only", self.robot,
                         "/".join(path))
            return
        msg = {"type": "register", "path": list(path), "callback": ref, "opts": wire_opts}
        try:
            reply = self._request(msg, frozenset({"registered", "refused"}), REQUEST_TIMEOUT)
        except P.ProtocolError as exc:
            raise RegistrationError(f"robot {self.robot!r}: registration of {'/'.join(path)} cannot be sent to "
                                    f"the guardian: {exc}", robot=self.robot) from exc
        except OSError as exc:
            self._lost(f"registration failed: {exc}")
            return
        if reply["type"] == "refused":
            raise RegistrationError(f"robot {self.robot!r}: the guardian refused the disarm callback for "
                                    f"{'/'.join(path)} ({ref}): {reply['reason']}", robot=self.robot)
        self._refs[disarm] = ref

    def unregister(self, path: tuple[str, ...]) -> None:
        """Tell the guardian a component's entry is gone (the journal proxy does this for
        ``SafetyController.unregister`` on its own)."""
        self._send({"type": "unregister", "path": list(path)})

    def attach(self, controller: Any, robot_name: str) -> None:
        """Bind to the controller that owns the robot; send its current state.

        When :attr:`journal_proxy` was not given to the controller, transitions are
        forwarded from its pub/sub instead, which is asynchronous: a robot killed right
        after ``arm()`` may then die before the guardian learns it was armed (logged).
        """
        if robot_name != self.robot:
            raise ValueError(f"guardian client for robot {self.robot!r} attached to robot {robot_name!r}")
        self._controller = controller
        state = controller.state(robot_name)
        self._send({"type": "state", "state": str(getattr(state, "value", state)),
                    "cause": controller.last_causes(robot_name).get("state")})
        if not self._proxy_used:
            log.warning("guardian: robot %r: the controller has no guardian journal proxy; forwarding transitions "
                        "asynchronously from pub/sub", self.robot)
            self._subscription = controller.pubsub(robot_name).subscribe_callback(
                ("state_machine",), self._forward_transition)

    def _forward_transition(self, msg: Any) -> None:
        t = msg.payload
        self._send({"type": "transition", "from_state": str(getattr(t.from_state, "value", t.from_state)),
                    "to_state": str(getattr(t.to_state, "value", t.to_state)), "event": None, "cause": t.cause})

    def clean_stop(self, robot_name: str) -> None:
        """Journal a clean stop (a restart then starts ``disarmed``); call before :meth:`close`."""
        if robot_name != self.robot:
            raise ValueError(f"guardian client for robot {self.robot!r} asked to clean-stop {robot_name!r}")
        if not self._send({"type": "clean_stop"}):
            self._proxy._record_locally("clean_stop", robot_name, {})

    def close(self, timeout: float = 5.0) -> None:
        """Stop heartbeating, close the connections; wait for a spawned guardian to exit.

        Closing while the robot is armed is a lost robot to the guardian: it disarms.
        """
        if self._stop.is_set():
            return
        self._stop.set()
        self.healthy = False  # from now on a disarm runs in-process, records go to the local journal
        if self._subscription is not None:
            self._subscription.close()
        self._beat.join(timeout)
        for s in [self._control, *(c.sock for c in self._pool)]:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        self._reader.join(timeout)
        self._control.close()
        with self._pool_lock:
            for c in self._pool:
                c.close()
            self._pool.clear()
        self._proxy.close()
        if self._process is not None:
            try:
                self._process.wait(timeout)
            except subprocess.TimeoutExpired:
                log.error("guardian %d did not exit within %.1f s of its robot's clean stop; killing it",
                          self._process.pid, timeout)
                self._process.kill()
                self._process.wait()
        if self._rundir is not None:
            shutil.rmtree(self._rundir, ignore_errors=True)

    # ---------------------------------------------------------------- internals
    def _ref(self, e: Entry) -> str:
        ref = self._refs.get(e.disarm)
        if ref is None:
            ref = self._refs[e.disarm] = callback_ref(e.disarm, path=e.path, robot=self.robot)
        return ref

    def _send(self, msg: dict[str, Any]) -> bool:
        if not self.healthy:
            return False
        try:
            data = P.encode(msg)
            with self._send_lock:
                self._control.sendall(data)
            return True
        except P.ProtocolError as exc:
            log.error("guardian: robot %r: not sending %s: %s", self.robot, msg.get("type"), exc)
            return False
        except OSError as exc:
            self._lost(f"send failed: {exc}")
            return False

    def _request(self, msg: dict[str, Any], expect: frozenset[str], timeout: float) -> dict[str, Any]:
        with self._ids_lock:
            self._ids += 1
            msg["id"] = self._ids
        with self._pool_lock:
            conn = self._pool.pop() if self._pool else None
        if conn is None:
            conn = _RunnerConn(self._open("runner"))
        try:
            reply = conn.request(msg, expect, timeout)
        except BaseException:
            conn.close()  # a half-read answer would confuse the next request
            raise
        with self._pool_lock:
            if self._stop.is_set():
                conn.close()
            else:
                self._pool.append(conn)
        return reply

    def _lost(self, why: str) -> None:
        if self.healthy and not self._stop.is_set():
            log.critical("guardian: robot %r lost its guardian (%s): callbacks now run in-process and nobody "
                         "watches this process", self.robot, why)
        self.healthy = False

    def _heartbeat_loop(self) -> None:
        """Heartbeat thread: a short period so GIL starvation, not jitter, is what trips the window."""
        period = min(max(self.window / 10.0, 0.001), 0.1)
        seq = 0
        while not self._stop.wait(period):
            seq += 1
            if not self._send({"type": "heartbeat", "seq": seq}):
                return

    def _read_loop(self) -> None:
        """Reader thread of the control connection: guardian notices."""
        reader = self._control_reader
        while not self._stop.is_set():
            try:
                line = reader.read_line()
            except TimeoutError:
                continue
            except (OSError, P.ProtocolError) as exc:
                self._lost(f"control connection: {exc}")
                return
            if line is None:
                self._lost("the guardian closed the control connection")
                return
            try:
                msg = P.decode(line, P.TO_ROBOT["control"])
            except P.ProtocolError as exc:
                self._lost(f"guardian sent an invalid message: {exc}")
                return
            self._on_guardian_disarm(msg)

    def _on_guardian_disarm(self, msg: dict[str, Any]) -> None:
        self.guardian_disarms += 1
        log.critical("guardian: robot %r: the guardian ran every disarm callback on its own (%s) and recorded "
                     "%s; this process goes to error", self.robot, msg["reason"], msg["state"])
        ctl = self._controller
        if ctl is None:
            return
        try:
            ctl.escalate(self.robot, cause="guardian", reason=f"guardian disarmed: {msg['reason']}")
        except SafetyError as exc:
            log.info("guardian: robot %r: escalation after the guardian's disarm: %s", self.robot, exc.code)


def _read_ready(proc: subprocess.Popen[bytes], timeout: float) -> bytes:
    """The guardian's first stdout line, waiting on the pipe (not on sleeps)."""
    assert proc.stdout is not None
    fd = proc.stdout.fileno()
    buf = b""
    deadline = time.monotonic() + timeout
    while b"\n" not in buf:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return buf or b"<nothing within the ready timeout>"
        r, _, _ = select.select([fd], [], [], remaining)
        if not r:
            continue
        chunk = os.read(fd, 4096)
        if not chunk:
            return buf or b"<exited before ready>"
        buf += chunk
    return buf.split(b"\n", 1)[0]
