"""The operator socket: how ``beambots status`` / ``arm`` / ``force-disarm`` reach a robot.

Every robot PROCESS offers one Unix socket, ``<runtime_dir>/<pid>.sock``, served by
one thread owned by this module; every robot started in the process is enrolled on
it (:func:`enroll`, :func:`withdraw`, called by the robot runtime). The runtime
folder is private: created ``0700``, and refused unless it is a real folder (not a
symlink) owned by us with mode exactly ``0700``; the socket file is ``0600``. On top
of the file permissions the server checks the connecting process's uid with
``SO_PEERCRED`` (only our uid, or root), so loosened permissions alone never let
another user in.

Protocol: one JSON object on one line (at most :data:`MAX_REQUEST` bytes) per
connection, answered by one JSON line. The schema is strict (unknown keys, wrong
types, duplicate keys are errors) and the server does only the four fixed
operations below, nothing else a request could name::

    {"op": "status", "robot": NAME?}
    {"op": "arm" | "disarm", "robot": NAME, "caller": CALLER?}
    {"op": "force_disarm", "robot": NAME, "reason": TEXT, "operator": NAME?, "caller": CALLER?}
    {"op": "execute", "robot": NAME, "command": NAME, "goal": OBJECT?, "timeout": SECONDS?,
     "caller": CALLER?}
    {"op": "events", "after": SEQ?, "wait": SECONDS?}

``caller`` (``[a-z][a-z_]*``, default ``api``) says which front end asked (``console``,
``mcp``); it becomes the request's cause, so the transition it makes is journaled with
it. ``execute`` runs a robot command exactly as ``robot.execute(command, **goal)`` and
waits up to ``timeout`` seconds (default 10) for its result. ``events`` returns the
transitions and hardware errors published since sequence number ``after``, waiting up to
``wait`` seconds (at most :data:`EVENTS_WAIT_MAX`) for the first one: a long poll, so a
console sees a transition as it happens without asking for status in a loop.

``arm`` and ``disarm`` go through :func:`beambots.safety.arm` / ``disarm`` — the routed
API — so the intent of arming lives in one place whoever asks (issue 8). A response
is ``{"ok": true, ...}`` or ``{"ok": false, "error": {"code", "message", ...}}``; the
codes are ``SafetyError.code`` values plus ``bad_request``, ``permission_denied``,
``not_running``, ``ambiguous``, ``busy`` and ``internal``.

The client half (:func:`find_sockets`, :func:`request`, :func:`status_all`) is what
the CLI uses; it removes the stale sockets of processes that died without cleaning up.
"""

from __future__ import annotations

import atexit
import errno
import json
import logging
import os
import pwd
import re
import select
import socket
import stat
import struct
import threading
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ._sockets import connect_unix
from .errors import BeambotsError, CommandRejected, DisarmFailed, SafetyError
from .pubsub import HardwareError, Message, Transition

__all__ = [
    "OperatorError", "ProcessStatus", "MAX_REQUEST", "OPS", "runtime_dir", "check_runtime_dir",
    "socket_path", "enroll", "withdraw", "enrolled", "server_socket", "find_sockets", "request",
    "status_all", "robot_status", "process_alive",
]

log = logging.getLogger("beambots.operator")

OPS = ("status", "arm", "disarm", "force_disarm", "execute", "events")
MAX_REQUEST = 4096  # bytes, newline included: every legal request fits many times over
MAX_RESPONSE = 4 * 1024 * 1024  # a status of many robots with long failure details
MAX_CONNECTIONS = 8  # requests running at once (disarm never counts: it always runs)
MAX_PENDING = 64  # connections still sending their request; past that the oldest is dropped
BACKLOG = 128  # kernel queue of connections not yet accepted (the accept thread drains it at once)
REQUEST_SECONDS = 5.0  # a client must send its whole request line within this
MAX_DEPTH = 2  # JSON nesting of a request: one flat object
JOIN_SECONDS = 10.0  # how long withdraw() waits for a connection still running an arm/disarm
NAME_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.:-]{0,127}")  # robot names on the wire
TEXT_LIMITS = {"operator": 128, "reason": 1024}
CALLER_RE = re.compile(r"[a-z][a-z_]{0,31}")  # becomes the request's cause (a cause is [a-z][a-z_]*)
EVENTS_KEPT = 512  # transitions + hardware errors the server remembers for ``events``
EVENTS_WAIT_MAX = 10.0  # seconds an ``events`` long poll may wait
EXECUTE_TIMEOUT = 10.0  # default seconds ``execute`` waits for a command's result
EXECUTE_TIMEOUT_MAX = 60.0
SOCKET_RE = re.compile(r"([1-9][0-9]{0,9})\.sock")
_SUN_PATH_MAX = 107  # sizeof(sockaddr_un.sun_path) - 1 on Linux
_UCRED = struct.Struct("3i")  # struct ucred {pid_t pid; uid_t uid; gid_t gid;} on Linux
_ENV_DISABLE = "BEAMBOTS_OPERATOR"


class OperatorError(BeambotsError):
    """The operator socket cannot be offered or reached.

    Attributes:
        code: ``unsafe_runtime_dir``, ``no_runtime_dir``, ``path_too_long``,
            ``unreachable``, ``permission_denied``, ``bad_response``.
        path: the folder or socket concerned.
    """

    def __init__(self, code: str, message: str, *, path: str | os.PathLike[str] | None = None) -> None:
        self.code = code
        self.path = None if path is None else os.fspath(path)
        super().__init__(message)


# ------------------------------------------------------------------ runtime folder
def runtime_dir(uid: int | None = None) -> Path:
    """``$BEAMBOTS_RUNTIME_DIR``, else ``$XDG_RUNTIME_DIR/beambots``, else ``/tmp/beambots-<uid>``.

    With ``uid`` (another user's, for root): that user's folder as their robots would
    choose it without ``BEAMBOTS_RUNTIME_DIR``: ``/run/user/<uid>/beambots`` when it
    exists (a login session's ``$XDG_RUNTIME_DIR``), else ``/tmp/beambots-<uid>``.
    """
    if uid is not None and uid != os.geteuid():
        session = Path(f"/run/user/{uid}/beambots")
        return session if session.exists() else Path(f"/tmp/beambots-{uid}")
    env = os.environ.get("BEAMBOTS_RUNTIME_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_RUNTIME_DIR")
    if xdg:
        return Path(xdg) / "beambots"
    return Path(f"/tmp/beambots-{os.geteuid()}")


def check_runtime_dir(path: Path, *, create: bool) -> Path:
    """Make sure ``path`` is a private folder: ours, mode exactly 0700, not a symlink.

    A shared ``/tmp`` lets anyone create ``/tmp/beambots-<uid>`` first; a folder we
    do not own, or that others can enter, could hold a planted socket that answers as
    a robot, so it is refused rather than repaired.

    Args:
        path: the folder.
        create: create it (mode 0700, parents as needed) when missing.

    Returns:
        ``path``.

    Raises:
        OperatorError: ``no_runtime_dir`` (missing and ``create`` is false) or
            ``unsafe_runtime_dir`` (naming what is wrong and the fix).
    """
    if create:
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.mkdir(path, 0o700)
        except FileExistsError:
            pass
        else:
            os.chmod(path, 0o700)  # mkdir's mode is masked by the umask; 0700 exactly
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        raise OperatorError("no_runtime_dir", f"runtime folder {path} does not exist", path=path) from None
    if stat.S_ISLNK(st.st_mode):
        raise OperatorError("unsafe_runtime_dir", f"runtime folder {path} is a symlink; refusing it "
                            "(remove it, or set BEAMBOTS_RUNTIME_DIR to a private folder)", path=path)
    if not stat.S_ISDIR(st.st_mode):
        raise OperatorError("unsafe_runtime_dir", f"runtime folder {path} is not a folder", path=path)
    # Root may operate any user's robots (docs/operator.md): a 0700 folder of that user
    # holds only sockets that user (or root) made. A robot (create=True) still serves
    # only from a folder of its own.
    if st.st_uid != os.geteuid() and (create or os.geteuid() != 0):
        raise OperatorError("unsafe_runtime_dir", f"runtime folder {path} is owned by uid {st.st_uid}, not by "
                            f"us (uid {os.geteuid()}); refusing it (set BEAMBOTS_RUNTIME_DIR to a folder "
                            "you own)", path=path)
    mode = stat.S_IMODE(st.st_mode)
    if mode != 0o700:
        raise OperatorError("unsafe_runtime_dir", f"runtime folder {path} has mode {mode:04o}, expected 0700; "
                            f"refusing it (fix: chmod 700 {path})", path=path)
    return path


def socket_path(directory: Path, pid: int) -> Path:
    """The operator socket of process ``pid`` in ``directory``."""
    return directory / f"{pid}.sock"


def _peer_credentials(sock: socket.socket) -> tuple[int, int, int]:
    # The kernel records (pid, uid, gid) at connect(): a client cannot forge them.
    pid, uid, gid = _UCRED.unpack(sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _UCRED.size))
    return pid, uid, gid


def _user_name(uid: int) -> str:
    try:
        return pwd.getpwuid(uid).pw_name
    except KeyError:
        return f"uid:{uid}"


# ----------------------------------------------------------------------- requests
def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"duplicate key {k!r}")
        out[k] = v
    return out


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not JSON")


_ALLOWED_KEYS = {
    "status": ({"op"}, {"robot"}),
    "arm": ({"op", "robot"}, {"caller"}),
    "disarm": ({"op", "robot"}, {"caller"}),
    "force_disarm": ({"op", "robot", "reason"}, {"operator", "caller"}),
    "execute": ({"op", "robot", "command"}, {"goal", "timeout", "caller"}),
    "events": ({"op"}, {"after", "wait"}),
}


def parse_request(line: bytes) -> dict[str, Any]:
    """Decode and validate one request line.

    Raises:
        ValueError: the line is not one JSON object of the schema; the message names
            the key and what was expected.
    """
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError("request is not UTF-8") from None
    from .guardian._protocol import json_depth

    depth = json_depth(text)
    if depth > MAX_DEPTH:
        # json.loads recurses once per level: refuse before it can raise RecursionError.
        raise ValueError(f"request nested {depth} levels deep; a request is one flat JSON object")
    try:
        msg = json.loads(text, object_pairs_hook=_no_duplicates, parse_constant=_no_constant)
    except ValueError as exc:
        raise ValueError(f"request is not valid JSON: {exc}") from None
    if not isinstance(msg, dict):
        raise ValueError(f"request must be a JSON object, got {type(msg).__name__}")
    op = msg.get("op")
    if op not in OPS:
        raise ValueError(f"unknown op {op!r}; expected one of {', '.join(OPS)}")
    required, optional = _ALLOWED_KEYS[op]
    missing = sorted(required - msg.keys())
    if missing:
        raise ValueError(f"op {op!r}: missing key(s) {', '.join(missing)}")
    extra = sorted(msg.keys() - required - optional)
    if extra:
        raise ValueError(f"op {op!r}: unexpected key(s) {', '.join(extra)} "
                         f"(allowed: {', '.join(sorted(required | optional))})")
    robot = msg.get("robot")
    if robot is not None and not (isinstance(robot, str) and NAME_RE.fullmatch(robot)):
        raise ValueError(f"robot must be a robot name ({NAME_RE.pattern}), got {robot!r}")
    caller = msg.get("caller")
    if caller is not None and not (isinstance(caller, str) and CALLER_RE.fullmatch(caller)):
        raise ValueError(f"caller must match {CALLER_RE.pattern}, got {caller!r:.80}")
    command = msg.get("command")
    if command is not None and not (isinstance(command, str) and NAME_RE.fullmatch(command)):
        raise ValueError(f"command must be a command name ({NAME_RE.pattern}), got {command!r:.80}")
    goal = msg.get("goal")
    if goal is not None and not (isinstance(goal, dict) and all(k.isidentifier() for k in goal)):
        raise ValueError(f"goal must be a JSON object whose keys are identifiers, got {goal!r:.80}")
    for key, top in (("timeout", EXECUTE_TIMEOUT_MAX), ("wait", EVENTS_WAIT_MAX)):
        v = msg.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= top):
            raise ValueError(f"{key} must be a number of seconds from 0 to {top:g}, got {v!r:.80}")
    after = msg.get("after")
    if after is not None and (isinstance(after, bool) or not isinstance(after, int) or after < 0):
        raise ValueError(f"after must be a non-negative event sequence number, got {after!r:.80}")
    for key, limit in TEXT_LIMITS.items():
        if key not in msg:
            continue
        v = msg[key]
        if not isinstance(v, str) or not v.strip() or len(v) > limit or not v.isprintable():
            raise ValueError(f"{key} must be a non-empty printable string of at most {limit} characters, "
                             f"got {v!r:.80}")
    return msg


def _error(code: str, message: str, **extra: Any) -> dict[str, Any]:
    return {"ok": False, "error": {"code": code, "message": message, **extra}}


def _jsonable(value: Any) -> Any:
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [_jsonable(v) for v in value]
    return str(value)


def robot_status(robot: Any) -> dict[str, Any]:
    """Everything ``beambots status`` shows for one running robot, as JSON-ready data.

    Runs on the operator server's connection thread; every read is lock-free or short
    (the controller's reads never wait behind a disarm, DESIGN.md "Runtime semantics").
    """
    from . import safety

    ctl = robot.safety_controller
    cls = type(robot)
    out: dict[str, Any] = {"name": robot.name, "pid": os.getpid(),
                           "definition": f"{cls.__module__}:{cls.__qualname__}"}
    try:
        out["safety_state"] = str(ctl.state(robot.name))
        out["last_causes"] = _jsonable(ctl.last_causes(robot.name))
        out["arm_blockers"] = _jsonable(safety.arm_blockers(robot))
        report = ctl.last_report(robot.name)
        out["registrations"] = ["/".join(e.path) for e in ctl.registrations(robot.name)]
    except SafetyError as exc:
        # The robot was forgotten by its controller (robot_down) but not stopped yet.
        out.update(safety_state=None, last_causes=None, arm_blockers=[exc.code], registrations=[],
                   note=str(exc))
        report = None
    try:
        out["operational_state"] = robot.operational_state
    except SafetyError:
        out["operational_state"] = None
    out["last_disarm"] = None if report is None else {
        "ok": report.ok, "seconds": report.seconds, "callbacks": len(report.results),
        "failures": [{"path": "/".join(p), "kind": k, "detail": d} for p, k, d in report.failures]}
    out["guardian"] = _guardian_health(robot)
    settings = getattr(robot, "settings", None)
    out["journal"] = getattr(settings, "journal", None)
    return out


# ------------------------------------------------------------------------- events
class _Feed:
    """The enrolled robots' transitions and hardware errors, numbered, for ``events``.

    Each robot gets one bounded queue subscription per topic (the pubsub drops the
    oldest message when one is full and counts it); they are drained on the thread of
    the connection that asks, so the feed owns no thread. A robot's queues are drained
    once more when it is withdrawn, so its last transitions (the stop's disarm) are kept.
    """

    _TOPICS = (("state_machine",), ("safety", "error"))

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._subs: dict[int, tuple[str, list[Any]]] = {}
        self._events: deque[dict[str, Any]] = deque(maxlen=EVENTS_KEPT)
        self._seq = 0

    def watch(self, robot: Any) -> None:
        with self._lock:
            if id(robot) not in self._subs:
                self._subs[id(robot)] = (robot.name, [robot.subscribe(t, maxsize=EVENTS_KEPT)
                                                      for t in self._TOPICS])

    def unwatch(self, robot: Any) -> None:
        with self._lock:
            self._collect_locked()
            _, subs = self._subs.pop(id(robot), ("", []))
        for sub in subs:
            sub.close()

    def since(self, after: int) -> tuple[list[dict[str, Any]], int, int]:
        """``(events numbered above after, last number, dropped so far)``; collects first."""
        with self._lock:
            self._collect_locked()
            dropped = sum(sub.overflowed for _, subs in self._subs.values() for sub in subs)
            return [e for e in self._events if e["seq"] > after], self._seq, dropped

    def _collect_locked(self) -> None:
        batch: list[tuple[Message, str]] = []
        for name, subs in self._subs.values():
            for sub in subs:
                batch.extend((m, name) for m in sub.drain())
        for msg, name in sorted(batch, key=lambda mn: mn[0].monotonic):
            p = msg.payload
            if isinstance(p, Transition):
                event: dict[str, Any] = {"kind": "transition", "from_state": str(p.from_state),
                                         "to_state": str(p.to_state), "cause": p.cause}
            elif isinstance(p, HardwareError):
                event = {"kind": "hardware_error", "path": "/".join(p.path), "error": str(p.error)}
            else:
                continue  # only transitions and hardware errors are offered (and numbered)
            self._seq += 1
            self._events.append({"seq": self._seq, "wall": msg.wall, "robot": name, **event})


def _guardian_health(robot: Any) -> dict[str, Any] | None:
    guardian = getattr(robot, "_guardian", None)
    if guardian is None:
        return None
    # GuardianClient's documented attributes: ``healthy`` is False while no live
    # guardian serves the robot (lost, being restarted); its pid comes from SO_PEERCRED.
    healthy = getattr(guardian, "healthy", None)
    pid = getattr(guardian, "guardian_pid", None)
    if not isinstance(healthy, bool):
        # Say plainly that we cannot tell, rather than report a health we did not read.
        return {"known": False, "detail": f"{type(guardian).__name__} has no 'healthy' flag to read"}
    alive = process_alive(pid) if isinstance(pid, int) and pid > 0 else None
    return {"known": True, "healthy": healthy and alive is not False, "connected": healthy, "pid": pid,
            "process_alive": alive, "window": getattr(guardian, "window", None),
            "lost_reason": getattr(guardian, "lost_reason", None),
            "restarts": getattr(guardian, "restarts", None),
            "guardian_disarms": getattr(guardian, "guardian_disarms", None)}


# ------------------------------------------------------------------------- server
class _Server:
    """The process's operator socket: one accept thread, one thread per request.

    Owned by the module (:func:`enroll` starts it, :func:`withdraw` stops it); every
    thread it starts is joined in :meth:`stop` or, when still running an arm/disarm
    after :data:`JOIN_SECONDS`, logged and counted in ``abandoned``.

    A disarm must always get through, whatever other clients do (docs/operator.md
    "Faults"). So the accept thread reads every request line itself, non-blocking, each
    connection against its own :data:`REQUEST_SECONDS` deadline: an idle or slow
    client holds no thread and no request slot. Up to :data:`MAX_PENDING` connections
    may be sending at once; one more evicts the oldest, which is answered
    ``bad_request``. Only complete requests get a thread: ``status``, ``arm`` and
    ``force_disarm`` at most :data:`MAX_CONNECTIONS` at a time (more are answered
    ``busy``); ``disarm`` always.
    """

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.pid = os.getpid()
        self.path = socket_path(directory, self.pid)
        if len(os.fsencode(self.path)) > _SUN_PATH_MAX:
            raise OperatorError("path_too_long", f"operator socket path {self.path} is longer than "
                                f"{_SUN_PATH_MAX} bytes; set BEAMBOTS_RUNTIME_DIR to a shorter folder",
                                path=self.path)
        self._robots: dict[int, Any] = {}
        self._robots_lock = threading.Lock()
        self._feed = _Feed()
        self._conns: dict[threading.Thread, socket.socket] = {}
        self._conns_lock = threading.Lock()
        self._pending: dict[socket.socket, _Pending] = {}  # accept thread only
        self._stopping = threading.Event()
        self._wake_r, self._wake_w = socket.socketpair()
        self._listener: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self.abandoned = 0

    # -- lifecycle ------------------------------------------------------------
    def start(self) -> None:
        """Bind, publish and start accepting (runs on the enrolling robot's thread)."""
        tmp = self.directory / f"{self.pid}.sock.tmp"
        for p in (tmp, self.path):
            self._remove_own_socket(p)
        lsock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            # Mode of the socket inode before bind (Linux: bind masks it by the umask),
            # then chmod after: the file is never more open than 0600.
            os.fchmod(lsock.fileno(), 0o600)
            lsock.bind(os.fspath(tmp))
            os.chmod(tmp, 0o600)
            lsock.listen(BACKLOG)
            lsock.setblocking(False)  # the accept thread drains the whole backlog per wake-up
            # Published by rename only once listening, so a client never sees a
            # socket that refuses connections and takes it for a dead process's.
            os.rename(tmp, self.path)
        except BaseException:
            lsock.close()
            self._remove_own_socket(tmp)
            raise
        self._listener = lsock
        self._thread = threading.Thread(target=self._accept_loop, name=f"beambots-operator:{self.pid}",
                                        daemon=True)
        self._thread.start()
        log.info("operator socket listening on %s", self.path)

    def stop(self) -> None:
        """Stop accepting, remove the socket file, join every thread we started."""
        self._stopping.set()
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass
        me = threading.current_thread()
        if self._thread is not None and self._thread is not me:
            self._thread.join(JOIN_SECONDS)
        try:
            self._remove_own_socket(self.path)
        except OperatorError as exc:  # replaced behind our back: leave it, say so
            log.error("operator: %s", exc)
        with self._conns_lock:
            conns = dict(self._conns)
        for t, c in conns.items():
            try:
                c.shutdown(socket.SHUT_RDWR)  # wakes a connection still reading its request
            except OSError:
                pass
        deadline = time.monotonic() + JOIN_SECONDS
        for t in conns:
            if t is me:
                continue
            t.join(max(0.0, deadline - time.monotonic()))
            if t.is_alive():
                self.abandoned += 1
                log.error("operator: connection thread %s still running after %.0f s; abandoned", t.name,
                          JOIN_SECONDS)
        if self._listener is not None:
            self._listener.close()
        for c in list(self._pending):
            c.close()
        self._pending.clear()
        self._wake_r.close()
        self._wake_w.close()

    def forget_after_fork(self) -> None:
        """In a forked child: drop the parent's sockets without touching its socket file."""
        for s in (self._listener, self._wake_r, self._wake_w):
            if s is not None:
                s.close()

    def _remove_own_socket(self, p: Path) -> None:
        try:
            st = os.lstat(p)
        except FileNotFoundError:
            return
        if stat.S_ISSOCK(st.st_mode) and st.st_uid == os.geteuid():
            os.unlink(p)
        else:
            raise OperatorError("unsafe_runtime_dir", f"{p} exists and is not our socket; refusing to "
                                "replace it", path=p)

    # -- robots -----------------------------------------------------------------
    def add(self, robot: Any) -> None:
        with self._robots_lock:
            self._robots[id(robot)] = robot
        self._feed.watch(robot)

    def remove(self, robot: Any) -> bool:
        """Forget ``robot``; returns whether no robot is left."""
        self._feed.unwatch(robot)
        with self._robots_lock:
            self._robots.pop(id(robot), None)
            return not self._robots

    def robots(self) -> list[Any]:
        with self._robots_lock:
            return list(self._robots.values())

    # -- threads ----------------------------------------------------------------
    def _accept_loop(self) -> None:
        """Body of the accept thread: accepts, reads request lines, hands them to threads."""
        assert self._listener is not None
        try:
            while not self._stopping.is_set():
                now = time.monotonic()
                for conn, p in list(self._pending.items()):
                    if now >= p.deadline:
                        self._drop(conn, _error("bad_request",
                                                f"no complete request line within {REQUEST_SECONDS:.0f} s"))
                wait = min((p.deadline for p in self._pending.values()), default=None)
                timeout = None if wait is None else max(0.0, wait - now)
                ready, _, _ = select.select([self._listener, self._wake_r, *self._pending], [], [], timeout)
                if self._wake_r in ready or self._stopping.is_set():
                    return
                for conn in ready:
                    if conn is self._listener:
                        if not self._accept():
                            return
                    elif conn in self._pending:
                        try:
                            self._read_some(conn)
                        except Exception:
                            # One client's request must never take the socket down for the rest.
                            log.error("operator: handling a request failed", exc_info=True)
                            self._drop(conn, _error("internal", "the request could not be handled (logged)"))
        finally:
            for conn in list(self._pending):
                conn.close()
            self._pending.clear()

    def _accept(self) -> bool:
        """Accept every connection waiting in the backlog; False when accepting broke."""
        assert self._listener is not None
        while True:
            try:
                conn, _ = self._listener.accept()
            except OSError as exc:
                if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNABORTED, errno.EINTR):
                    return True
                log.error("operator: accept failed; no longer serving %s", self.path, exc_info=True)
                return False
            try:
                _pid, uid, _gid = _peer_credentials(conn)
            except OSError:
                conn.close()  # gone before we could ask who it was
                continue
            # Defense in depth beside the 0700 folder and 0600 socket: only our uid or root.
            if uid not in (os.geteuid(), 0):
                log.warning("operator: refused a connection from uid %d", uid)
                self._drop(conn, _error("permission_denied", f"uid {uid} may not use the operator socket of "
                                        f"process {self.pid} (only uid {os.geteuid()} or root)"), pending=False)
                continue
            if len(self._pending) >= MAX_PENDING:
                oldest = min(self._pending, key=lambda c: self._pending[c].deadline)
                self._drop(oldest, _error("bad_request", f"dropped: {MAX_PENDING} connections were sending "
                                          "requests and this one had sent the least recently"))
            conn.setblocking(False)
            self._pending[conn] = _Pending(uid, time.monotonic() + REQUEST_SECONDS)

    def _read_some(self, conn: socket.socket) -> None:
        """Read what ``conn`` sent; dispatch a complete line (accept thread, never blocks)."""
        p = self._pending[conn]
        try:
            chunk = conn.recv(MAX_REQUEST + 1 - len(p.buf))
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            chunk = b""
            p.buf = b""
        if chunk:
            p.buf += chunk
            if b"\n" not in p.buf:
                if len(p.buf) > MAX_REQUEST:
                    self._drop(conn, _error("bad_request", f"request longer than {MAX_REQUEST} bytes"))
                return
        elif not p.buf:
            del self._pending[conn]  # hung up without a request
            conn.close()
            return
        # A newline, or end of stream after some bytes (EOF ends a request as a newline would).
        del self._pending[conn]
        line = p.buf.split(b"\n", 1)[0]
        try:
            req = parse_request(line)
        except ValueError as exc:
            self._drop(conn, _error("bad_request", str(exc)), pending=False)
            return
        self._start_request(conn, req, p.uid)

    def _start_request(self, conn: socket.socket, req: dict[str, Any], uid: int) -> None:
        conn.setblocking(True)
        with self._conns_lock:
            # Disarm is never refused for lack of room: it is how hardware is made safe.
            full = req["op"] != "disarm" and len(self._conns) >= MAX_CONNECTIONS
            if not full:
                t = threading.Thread(target=self._connection, args=(conn, req, uid), daemon=True,
                                     name=f"beambots-operator-conn:{self.pid}")
                self._conns[t] = conn
        if full:
            self._drop(conn, _error("busy", f"operator socket busy: {MAX_CONNECTIONS} requests running"),
                       pending=False)
            return
        try:
            t.start()
        except RuntimeError as exc:  # no thread to be had
            with self._conns_lock:
                self._conns.pop(t, None)
            self._drop(conn, _error("internal", f"cannot run the request now: {exc}"), pending=False)

    def _drop(self, conn: socket.socket, msg: dict[str, Any], *, pending: bool = True) -> None:
        """Answer ``msg`` without blocking this thread for long, and close."""
        if pending:
            self._pending.pop(conn, None)
        try:
            conn.setblocking(True)
            conn.settimeout(0.05)  # an answer to a client that reads nothing is not worth waiting for
            conn.sendall(json.dumps(msg, separators=(",", ":")).encode() + b"\n")
        except OSError:
            pass
        conn.close()

    def _connection(self, conn: socket.socket, req: dict[str, Any], uid: int) -> None:
        """Body of a request thread: run one request, send its response."""
        try:
            self._reply(conn, self._dispatch(req, uid))
        except Exception:
            log.error("operator: request failed", exc_info=True)
        finally:
            conn.close()
            with self._conns_lock:
                self._conns.pop(threading.current_thread(), None)

    def _reply(self, conn: socket.socket, msg: dict[str, Any] | None) -> None:
        if msg is None:
            return
        data = json.dumps(msg, separators=(",", ":"), allow_nan=False).encode() + b"\n"
        try:
            conn.settimeout(REQUEST_SECONDS)
            conn.sendall(data)
        except OSError as exc:
            log.info("operator: client left before the response (%s)", exc)

    def _find(self, name: str) -> Any | dict[str, Any]:
        matches = [r for r in self.robots() if r.name == name]
        if not matches:
            running = sorted(r.name for r in self.robots())
            return _error("not_running", f"robot {name!r} is not running in process {self.pid} "
                          f"(running here: {', '.join(running) or 'none'})")
        if len(matches) > 1:
            return _error("ambiguous", f"{len(matches)} robots named {name!r} run in process {self.pid} "
                          "(on different safety controllers)")
        return matches[0]

    def _dispatch(self, req: dict[str, Any], uid: int) -> dict[str, Any]:
        op = req["op"]
        if op == "status":
            robots = self.robots()
            if req.get("robot") is not None:
                found = self._find(req["robot"])
                if isinstance(found, dict):
                    return found
                robots = [found]
            return {"ok": True, "pid": self.pid, "robots": [robot_status(r) for r in robots]}
        if op == "events":
            return self._events(req.get("after", 0), req.get("wait", 0.0))
        robot = self._find(req["robot"])
        if isinstance(robot, dict):
            return robot
        # The front end that asked is the cause the transition is journaled with.
        cause = req.get("caller", "api")
        ctl = robot.safety_controller
        try:
            if op == "execute":
                return self._execute(robot, req, cause)
            if op == "arm":
                ctl.arm(robot, cause=cause)
            elif op == "disarm":
                ctl.disarm(robot, cause=cause)
            else:
                operator = req.get("operator") or _user_name(uid)
                log.warning("operator: force_disarm of robot %r requested by %s (uid %d, via %s): %s",
                            robot.name, operator, uid, cause, req["reason"])
                ctl.force_disarm(robot, operator=operator, reason=req["reason"], cause=cause)
        except DisarmFailed as exc:
            return _error(exc.code, str(exc), failures=[{"path": "/".join(p), "kind": k, "detail": d}
                                                        for p, k, d in exc.failures],
                          status=robot_status(robot))
        except SafetyError as exc:
            return _error(exc.code, str(exc), status=robot_status(robot))
        except Exception as exc:
            log.error("operator: %s of robot %r raised", op, robot.name, exc_info=True)
            return _error("internal", f"{op} of robot {robot.name!r} raised {type(exc).__name__}: {exc}",
                          status=robot_status(robot))
        return {"ok": True, "pid": self.pid, "status": robot_status(robot)}

    def _events(self, after: int, wait: float) -> dict[str, Any]:
        deadline = time.monotonic() + wait
        while True:
            events, last, dropped = self._feed.since(after)
            remaining = deadline - time.monotonic()
            if events or remaining <= 0 or self._stopping.is_set():
                return {"ok": True, "pid": self.pid, "events": events, "last": last, "dropped": dropped}
            # Queue subscriptions have no shared wake-up across robots: look again soon.
            self._stopping.wait(min(remaining, 0.01))

    def _execute(self, robot: Any, req: dict[str, Any], cause: str) -> dict[str, Any]:
        name = req["command"]
        log.info("operator: command %r of robot %r requested via %s", name, robot.name, cause)
        try:
            handle = robot.execute(name, **(req.get("goal") or {}))
        except CommandRejected as exc:
            return _error(exc.code, str(exc), status=robot_status(robot))
        except TypeError as exc:  # a goal key that execute() itself takes ("name")
            return _error("bad_request", f"command {name!r}: bad goal: {exc}")
        timeout = req.get("timeout", EXECUTE_TIMEOUT)
        try:
            value = handle.result(timeout)
        except TimeoutError:
            return _error("timeout", f"command {name!r} of robot {robot.name!r} did not finish within "
                          f"{timeout:g} s (it is still running)", status=robot_status(robot))
        except SafetyError:
            raise  # answered with its code by the caller
        except Exception as exc:
            return _error("command_failed", f"command {name!r} of robot {robot.name!r} raised "
                          f"{type(exc).__name__}: {exc}", status=robot_status(robot))
        return {"ok": True, "pid": self.pid, "result": _jsonable(value), "status": robot_status(robot)}


@dataclass
class _Pending:
    """A connection still sending its request line (owned by the accept thread)."""

    uid: int
    deadline: float
    buf: bytes = b""


_lock = threading.Lock()  # guards _server: enrol/withdraw may race from robots' threads
_server: _Server | None = None


def _after_fork_in_child() -> None:
    global _server, _lock
    _lock = threading.Lock()
    if _server is not None:
        _server.forget_after_fork()
        _server = None


os.register_at_fork(after_in_child=_after_fork_in_child)


def _at_exit() -> None:
    # An interpreter that exits with robots still enrolled leaves no socket behind.
    srv = _server
    if srv is not None and srv.pid == os.getpid():
        try:
            srv._remove_own_socket(srv.path)
        except OperatorError:
            pass


atexit.register(_at_exit)


def enroll(robot: Any) -> Path | None:
    """Offer ``robot`` on this process's operator socket (started with the first robot).

    Called by the robot runtime when a robot starts, on that thread. Setting the
    environment variable ``BEAMBOTS_OPERATOR=off`` disables the socket. Idempotent:
    enrolling a robot twice offers it once.

    Returns:
        The socket path, or None when disabled.

    Raises:
        OperatorError: the runtime folder is unsafe (``unsafe_runtime_dir``) or the
            socket path is too long; the message names the path and the fix.
    """
    global _server
    if os.environ.get(_ENV_DISABLE, "").lower() in ("off", "0", "no", "false"):
        return None
    with _lock:
        if _server is None:
            srv = _Server(check_runtime_dir(runtime_dir(), create=True))
            srv.start()
            _server = srv
        _server.add(robot)
        return _server.path


def withdraw(robot: Any) -> None:
    """Take ``robot`` off the operator socket; the last robot out stops the server.

    Called by the robot runtime when a robot stops. Idempotent. Stopping joins the
    server's threads (a connection still running an arm/disarm gets
    :data:`JOIN_SECONDS`) and removes the socket file.
    """
    global _server
    # Stopped under the lock: a robot enrolling meanwhile waits, so a new server never
    # binds the same <pid>.sock while the old one still removes it.
    with _lock:
        srv = _server
        if srv is None or not srv.remove(robot):
            return
        _server = None
        srv.stop()


def enrolled() -> list[Any]:
    """The robots this process offers on its operator socket now."""
    srv = _server
    return [] if srv is None else srv.robots()


def server_socket() -> Path | None:
    """This process's operator socket, or None when no robot is enrolled."""
    srv = _server
    return None if srv is None else srv.path


# ------------------------------------------------------------------------- client
def process_alive(pid: int) -> bool:
    """True while process ``pid`` exists and has not exited.

    A zombie (exited, not yet reaped by its parent) still answers ``kill(pid, 0)`` but
    runs nothing: it is not alive. Its state letter in ``/proc/<pid>/stat`` says so.
    """
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # alive or a zombie, someone else's: /proc tells which
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            state = f.read().rsplit(b")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False  # gone between the two looks
    return state not in (b"Z", b"X")


def find_sockets(directory: Path | None = None) -> list[tuple[int, Path]]:
    """``(pid, socket path)`` of every live robot process in the runtime folder.

    Removes the sockets of processes that died without cleaning up (a SIGKILL).

    Raises:
        OperatorError: ``no_runtime_dir`` when the folder does not exist;
            ``unsafe_runtime_dir`` when it is not private (never trust its sockets).
    """
    d = check_runtime_dir(directory if directory is not None else runtime_dir(), create=False)
    out: list[tuple[int, Path]] = []
    for entry in sorted(os.scandir(d), key=lambda e: e.name):
        m = SOCKET_RE.fullmatch(entry.name)
        if m is None:
            continue
        pid = int(m.group(1))
        p = Path(entry.path)
        if process_alive(pid):
            out.append((pid, p))
            continue
        try:
            st = os.lstat(p)
            if stat.S_ISSOCK(st.st_mode) and st.st_uid == os.geteuid():
                os.unlink(p)
                log.info("operator: removed stale socket %s (process %d is gone)", p, pid)
        except FileNotFoundError:
            pass
    return out


def request(path: Path, msg: Mapping[str, Any], *, timeout: float = 30.0) -> dict[str, Any]:
    """Send one request to the operator socket at ``path``; return its JSON response.

    Raises:
        OperatorError: ``unreachable`` (nobody listens, or no answer within
            ``timeout``), ``permission_denied`` (the file system refused), or
            ``bad_response``.
    """
    deadline = time.monotonic() + timeout
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout)
        try:
            connect_unix(s, path, deadline)
        except PermissionError as exc:
            raise OperatorError("permission_denied", f"{path}: permission denied ({exc.strerror})",
                                path=path) from exc
        except (ConnectionRefusedError, FileNotFoundError) as exc:
            raise OperatorError("unreachable", f"{path}: no robot process listening ({exc.strerror})",
                                path=path) from exc
        except OSError as exc:
            raise OperatorError("unreachable", f"{path}: cannot connect: {exc}", path=path) from exc
        try:
            try:
                s.sendall(json.dumps(dict(msg), separators=(",", ":")).encode() + b"\n")
            except (BrokenPipeError, ConnectionResetError):
                pass  # a refusal (another uid) is answered before the request is read: read it
            buf = b""
            while b"\n" not in buf:
                chunk = s.recv(65536)
                if not chunk:
                    break
                buf += chunk
                if len(buf) > MAX_RESPONSE:
                    raise OperatorError("bad_response", f"{path}: response longer than {MAX_RESPONSE} bytes",
                                        path=path)
        except TimeoutError as exc:
            raise OperatorError("unreachable", f"{path}: no answer within {timeout:g} s", path=path) from exc
        except OSError as exc:
            raise OperatorError("unreachable", f"{path}: connection failed: {exc}", path=path) from exc
    if not buf:
        raise OperatorError("bad_response", f"{path}: the robot process closed the connection without an "
                            "answer", path=path)
    try:
        resp = json.loads(buf.split(b"\n", 1)[0])
    except ValueError as exc:
        raise OperatorError("bad_response", f"{path}: response is not JSON: {exc}", path=path) from exc
    if not isinstance(resp, dict) or not isinstance(resp.get("ok"), bool):
        raise OperatorError("bad_response", f"{path}: response is not an operator answer: {resp!r:.200}",
                            path=path)
    return resp


@dataclass
class ProcessStatus:
    """What one robot process answered to ``status`` (or why it did not)."""

    pid: int
    path: Path
    robots: list[dict[str, Any]] = field(default_factory=list)
    error: dict[str, Any] | None = None


def status_all(directory: Path | None = None, *, timeout: float = 10.0) -> list[ProcessStatus]:
    """Ask every live robot process in the runtime folder for the status of its robots.

    Raises:
        OperatorError: as :func:`find_sockets`.
    """
    out: list[ProcessStatus] = []
    for pid, path in find_sockets(directory):
        try:
            resp = request(path, {"op": "status"}, timeout=timeout)
        except OperatorError as exc:
            if exc.code == "unreachable" and not path.exists():
                continue  # the process stopped its server while we looked
            out.append(ProcessStatus(pid, path, error={"code": exc.code, "message": str(exc)}))
            continue
        if resp["ok"]:
            out.append(ProcessStatus(pid, path, robots=list(resp.get("robots", []))))
        else:
            out.append(ProcessStatus(pid, path, error=resp.get("error")))
    return out
