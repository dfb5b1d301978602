"""The operator server: one socket per robot process, started by the first robot enrolled."""

from __future__ import annotations

import atexit
import errno
import json
import logging
import os
import selectors
import socket
import stat
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

from .. import authority
from .._text import safe_text
from .._wire import peer_credentials
from ..authority import ALL, Caller, Capability
from ..errors import CommandRejected, DisarmFailed, SafetyError
from ._feed import Feed
from ._folder import check_runtime_dir, runtime_dir, socket_path, user_name
from ._gate import UngrantedCommands
from ._protocol import (
    BACKLOG,
    ENV_DISABLE,
    EXECUTE_TIMEOUT,
    JOIN_SECONDS,
    MAX_CONNECTIONS,
    MAX_LONG_POLLS,
    MAX_PENDING,
    MAX_REQUEST,
    REQUEST_SECONDS,
    SUN_PATH_MAX,
    Op,
    OperatorError,
    error_response,
    jsonable,
    parse_request,
)
from ._status import robot_status

log = logging.getLogger("beambots.operator")


def _front_end_of_pid(pid: int) -> str | None:
    """The front end process ``pid`` runs, read from ``/proc/<pid>/cmdline``; None when it
    runs none, or is gone (its pid came from the kernel at ``connect()``)."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            raw = f.read(8192)
    except OSError:
        return None
    words = raw[:-1].split(b"\0") if raw.endswith(b"\0") else raw.split(b"\0") if raw else []
    return authority.front_end_of([w.decode(errors="replace") for w in words])


class _Server:
    """The process's operator socket: one accept thread, one thread per request.

    Owned by the module (:func:`enroll` starts it, :func:`withdraw` stops it); every
    thread it starts is joined in :meth:`stop` or, when still running an arm/disarm
    after :data:`JOIN_SECONDS`, logged and counted in ``abandoned``.

    A disarm must always get through, whatever other clients do (docs/operator.md
    "The disarm lane"). So the accept thread reads every request line itself,
    non-blocking, each connection against its own :data:`REQUEST_SECONDS` deadline:
    an idle or slow client holds no thread and no request slot. A connection is read
    the moment it is accepted, and every candidate is read again before it could be
    evicted, so a request that has arrived is served, never dropped for room. Up to
    :data:`MAX_PENDING` connections may still be sending; one more evicts the one idle
    longest, answered ``busy``. Complete requests get a thread: ``disarm`` always;
    ``events`` long polls at most :data:`MAX_LONG_POLLS` at a time, the other ops at
    most :data:`MAX_CONNECTIONS` (more are answered ``busy``). Every request is
    decided by :func:`beambots.authority.check` before it runs.
    """

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.pid = os.getpid()
        self.path = socket_path(directory, self.pid)
        if len(os.fsencode(self.path)) > SUN_PATH_MAX:
            raise OperatorError("path_too_long", f"operator socket path {self.path} is longer than "
                                f"{SUN_PATH_MAX} bytes; set BEAMBOTS_RUNTIME_DIR to a shorter folder",
                                path=self.path)
        self._robots: dict[int, Any] = {}
        self._gates: dict[int, UngrantedCommands] = {}  # under _robots_lock: each robot's arm gate
        self._robots_lock = threading.Lock()
        self._feed = Feed()
        self._conns: dict[threading.Thread, socket.socket] = {}
        self._lanes: dict[threading.Thread, str] = {}  # under _conns_lock: "disarm", "long" or "short"
        self._conns_lock = threading.Lock()
        self._pending: dict[socket.socket, _Pending] = {}  # accept thread only
        self._selector: selectors.BaseSelector | None = None  # accept thread only
        self._resume_at = 0.0  # accept thread only: when to listen again after EMFILE
        self._emfile_logged = -1e9  # accept thread only: when EMFILE was last logged, and how often since
        self._emfile_count = 0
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
        for c in conns.values():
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
        gate = UngrantedCommands(robot.name)
        try:
            robot.safety_controller.add_arm_gate(robot.name, gate)
        except (SafetyError, TypeError) as exc:
            # Without its gate no command of a caller lacking arm may run (_execute refuses).
            log.error("operator: robot %r: cannot add the arm gate (%s); commands of callers without arm are "
                      "refused", robot.name, exc)
        else:
            with self._robots_lock:
                self._gates[id(robot)] = gate
        with self._robots_lock:
            self._robots[id(robot)] = robot
        self._feed.watch(robot)

    def remove(self, robot: Any) -> bool:
        """Forget ``robot``; returns whether no robot is left."""
        self._feed.unwatch(robot)
        with self._robots_lock:
            self._robots.pop(id(robot), None)
            gate = self._gates.pop(id(robot), None)
            last = not self._robots
        if gate is not None:
            try:
                robot.safety_controller.remove_arm_gate(robot.name, gate)
            except SafetyError:
                pass  # forgotten by its controller already (robot_down): its gates went with it
        return last

    def robots(self) -> list[Any]:
        with self._robots_lock:
            return list(self._robots.values())

    # -- threads ----------------------------------------------------------------
    def _accept_loop(self) -> None:
        """Body of the accept thread: accepts, reads request lines, hands them to threads."""
        assert self._listener is not None
        # epoll, not select(): a flood of connections may push descriptors past FD_SETSIZE.
        with selectors.DefaultSelector() as sel:
            self._selector = sel
            sel.register(self._listener, selectors.EVENT_READ)
            sel.register(self._wake_r, selectors.EVENT_READ)
            try:
                self._serve(sel)
            finally:
                for conn in list(self._pending):
                    conn.close()
                self._pending.clear()
                self._selector = None

    def _serve(self, sel: selectors.BaseSelector) -> None:
        assert self._listener is not None
        listening = True
        while not self._stopping.is_set():
            now = time.monotonic()
            for conn, p in list(self._pending.items()):
                if now >= p.deadline:
                    self._drop(conn, error_response("bad_request",
                                                    f"no complete request line within {REQUEST_SECONDS:.0f} s"))
            if not listening and now >= self._resume_at:
                sel.register(self._listener, selectors.EVENT_READ)
                listening = True
            wakes = [p.deadline for p in self._pending.values()] + ([] if listening else [self._resume_at])
            timeout = None if not wakes else max(0.0, min(wakes) - now)
            for key, _ in sel.select(timeout):
                conn = cast(socket.socket, key.fileobj)  # only sockets are registered
                if conn is self._wake_r or self._stopping.is_set():
                    return
                if conn is self._listener:
                    if not listening:
                        continue
                    verdict = self._accept()
                    if verdict is False:
                        return
                    if verdict is None:  # out of descriptors: listen again shortly
                        sel.unregister(self._listener)
                        listening = False
                elif conn in self._pending:
                    assert isinstance(conn, socket.socket)
                    self._read_guarded(conn)

    def _read_guarded(self, conn: socket.socket) -> None:
        try:
            self._read_some(conn)
        except Exception:
            # One client's request must never take the socket down for the rest.
            log.error("operator: handling a request failed", exc_info=True)
            self._drop(conn, error_response("internal", "the request could not be handled (logged)"))

    def _accept(self) -> bool | None:
        """Accept every connection waiting in the backlog.

        Returns:
            True, False when accepting broke for good, None when the process is out
            of descriptors (the caller stops listening for a moment).
        """
        assert self._listener is not None
        while True:
            try:
                conn, _ = self._listener.accept()
            except OSError as exc:
                if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNABORTED, errno.EINTR):
                    return True
                if exc.errno in (errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM):
                    # Never a reason to stop serving: free what an idle client holds and
                    # accept again at once, so a disarm queued in the backlog behind a flood
                    # is read now, not one connection per pause. Only when no idle client is
                    # left to evict, come back shortly (running requests give theirs back).
                    now = time.monotonic()
                    self._emfile_count += 1
                    if now >= self._emfile_logged + 10.0:  # a flood must not fill the disk with this line
                        log.warning("operator: cannot accept (%s), %d time(s) since the last report; %d "
                                    "connection(s) waiting for a request line", exc.strerror, self._emfile_count,
                                    len(self._pending))
                        self._emfile_logged, self._emfile_count = now, 0
                    if self._evict_one("the robot process is out of file descriptors"):
                        continue
                    self._resume_at = now + 0.05
                    return None
                log.error("operator: accept failed; no longer serving %s", self.path, exc_info=True)
                return False
            try:
                pid, uid, _gid = peer_credentials(conn)
            except OSError:
                conn.close()  # gone before we could ask who it was
                continue
            # Defense in depth beside the 0700 folder and 0600 socket: only our uid or root.
            if uid not in (os.geteuid(), 0):
                log.warning("operator: refused a connection from uid %d", uid)
                self._drop(conn, error_response("permission_denied", f"uid {uid} may not use the operator socket of "
                                                f"process {self.pid} (only uid {os.geteuid()} or root)"),
                           pending=False)
                continue
            conn.setblocking(False)
            self._pending[conn] = _Pending(uid, pid, time.monotonic() + REQUEST_SECONDS)
            self._register(conn)
            # Read at once: a client that sent its line with its connect (every client of
            # ours does) is served now, before anything could be evicted for it.
            self._read_guarded(conn)
            while len(self._pending) > MAX_PENDING:
                self._evict_one(f"{MAX_PENDING} connections were still sending their request")

    def _evict_one(self, why: str) -> bool:
        """Drop the connection that has waited longest without a complete request line.

        Every candidate is read first: one whose request has arrived is served, never
        evicted, so a disarm is never dropped for room (docs/operator.md "The disarm lane").

        Returns:
            Whether one was dropped (False: none is idle).
        """
        for conn in sorted(self._pending, key=lambda c: self._pending[c].deadline):
            self._read_guarded(conn)
            if conn in self._pending:
                self._drop(conn, error_response("busy", f"dropped before a complete request line arrived: {why}; "
                                                "nothing was run, send the request again"))
                return True
        return False

    def _register(self, conn: socket.socket) -> None:
        sel = self._selector
        if sel is not None:
            sel.register(conn, selectors.EVENT_READ)

    def _forget(self, conn: socket.socket) -> None:
        sel = self._selector
        if sel is not None:
            try:
                sel.unregister(conn)
            except (KeyError, ValueError):
                pass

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
                    self._drop(conn, error_response("bad_request", f"request longer than {MAX_REQUEST} bytes"))
                return
        elif not p.buf:
            self._pending.pop(conn, None)  # hung up without a request
            self._forget(conn)
            conn.close()
            return
        # A newline, or end of stream after some bytes (EOF ends a request as a newline would).
        self._pending.pop(conn, None)
        self._forget(conn)
        line = p.buf.split(b"\n", 1)[0]
        try:
            req = parse_request(line)
        except ValueError as exc:
            self._drop(conn, error_response("bad_request", str(exc)), pending=False)
            return
        self._start_request(conn, req, p.uid, p.pid)

    def _start_request(self, conn: socket.socket, req: dict[str, Any], uid: int, pid: int) -> None:
        conn.setblocking(True)
        op = req["op"]
        lane = "disarm" if op == Op.DISARM else "long" if op == Op.EVENTS else "short"
        with self._conns_lock:
            # Disarm is never refused for lack of room: it is how hardware is made safe.
            # Long polls have a budget of their own, so they never make a status wait.
            running = sum(1 for ln in self._lanes.values() if ln == lane)
            limit = {"short": MAX_CONNECTIONS, "long": MAX_LONG_POLLS}.get(lane)
            full = limit is not None and running >= limit
            if not full:
                t = threading.Thread(target=self._connection, args=(conn, req, uid, pid), daemon=True,
                                     name=f"beambots-operator-{lane}:{self.pid}")
                self._conns[t] = conn
                self._lanes[t] = lane
        if full:
            what = "long polls" if lane == "long" else "requests"
            self._drop(conn, error_response("busy", f"operator socket busy: {limit} {what} running"), pending=False)
            return
        try:
            t.start()
        except RuntimeError as exc:  # no thread to be had
            with self._conns_lock:
                self._conns.pop(t, None)
                self._lanes.pop(t, None)
            if op == Op.DISARM:
                # No thread for it: run it here rather than refuse it (the accept thread waits).
                self._connection(conn, req, uid, pid)
                return
            self._drop(conn, error_response("internal", f"cannot run the request now: {exc}"), pending=False)

    def _drop(self, conn: socket.socket, msg: dict[str, Any], *, pending: bool = True) -> None:
        """Answer ``msg`` without blocking this thread, and close."""
        if pending:
            self._pending.pop(conn, None)
        self._forget(conn)
        try:
            # A short answer always fits an empty socket buffer; one that does not is
            # not worth the accept thread waiting for.
            conn.send(json.dumps(msg, separators=(",", ":")).encode() + b"\n", socket.MSG_DONTWAIT)
        except OSError:
            pass
        conn.close()

    def _connection(self, conn: socket.socket, req: dict[str, Any], uid: int, pid: int) -> None:
        """Body of a request thread: run one request, send its response."""
        try:
            self._reply(conn, self._dispatch(req, uid, pid))
        except Exception:
            log.error("operator: request failed", exc_info=True)
        finally:
            conn.close()
            with self._conns_lock:
                self._conns.pop(threading.current_thread(), None)
                self._lanes.pop(threading.current_thread(), None)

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
            return error_response("not_running", f"robot {name!r} is not running in process {self.pid} "
                                  f"(running here: {', '.join(running) or 'none'})")
        if len(matches) > 1:
            return error_response("ambiguous", f"{len(matches)} robots named {name!r} run in process {self.pid} "
                                  "(on different safety controllers)")
        return matches[0]

    def _caller(self, req: dict[str, Any], uid: int, pid: int) -> Caller:
        """Who asks: the front end the peer process runs, narrowed to the grant it states.

        A peer is our own uid or root (checked at accept), so it holds every capability;
        the request's ``capabilities`` can only take some away (docs/security.md). The
        front end, which becomes the cause of every transition the request makes (the
        journal's evidence), is what the server knows, never what the request says: the
        peer's pid comes from the kernel (``SO_PEERCRED``) and its command line says
        which ``beambots`` front end it runs (:func:`beambots.authority.front_end_of`);
        any other process is ``api``. A ``caller`` that names something else is logged
        and disbelieved; nothing is refused for it (a disarm must get through).
        """
        known = _front_end_of_pid(pid)
        front_end = known if known is not None else authority.PLAIN
        claimed = req.get("caller")
        if claimed is not None and claimed != front_end:
            log.warning("operator: a request (%s) from pid %d (uid %d) claimed to be %r; its process runs %s, so "
                        "it is served and recorded as %r", req["op"], pid, uid, claimed,
                        "no beambots front end" if known is None else f"beambots {known}", front_end)
        grant = req.get("capabilities")
        return Caller(front_end, req.get("operator"), ALL).narrowed(None if grant is None else authority.parse(grant))

    def _dispatch(self, req: dict[str, Any], uid: int, pid: int) -> dict[str, Any]:
        op = req["op"]
        caller = self._caller(req, uid, pid)
        if op == Op.DISARM and req.get("robot") is None:
            return self._disarm_every(caller, uid)
        if op in ("status", "events"):
            try:
                authority.check(caller, op)
            except SafetyError as exc:
                return self._refused(exc, op, caller)
            if op == Op.EVENTS:
                return self._events(req.get("after", 0), req.get("wait", 0.0))
            robots = self.robots()
            if req.get("robot") is not None:
                found = self._find(req["robot"])
                if isinstance(found, dict):
                    return found
                robots = [found]
            return {"ok": True, "pid": self.pid, "robots": [robot_status(r) for r in robots]}
        robot = self._find(req["robot"])
        if isinstance(robot, dict):
            return robot
        try:
            authority.check(caller, op, robot=robot.name, definition=type(robot).definition,
                            command=req.get("command"))
        except SafetyError as exc:
            return self._refused(exc, op, caller, robot)
        return self._act(robot, op, req, caller, uid)

    def _refused(self, exc: SafetyError, op: str, caller: Caller, robot: Any = None) -> dict[str, Any]:
        log.warning("operator: %s", exc)
        extra = {"status": robot_status(robot)} if robot is not None and Capability.READ in caller.capabilities else {}
        return error_response(exc.code, str(exc), **extra)

    def _act(self, robot: Any, op: str, req: dict[str, Any], caller: Caller, uid: int) -> dict[str, Any]:
        # The front end that asked is the cause the transition is journaled with; the
        # controller's arm/disarm route through the robot's flagged commands like the API.
        cause = caller.front_end
        ctl = robot.safety_controller
        try:
            if op == Op.EXECUTE:
                return self._execute(robot, req, caller)
            if op == Op.ARM:
                log.warning("operator: arm of robot %r requested by %s (uid %d)", robot.name, caller.describe(), uid)
                ctl.arm(robot, cause=cause)
            elif op == Op.DISARM:
                ctl.disarm(robot, cause=cause)
            else:
                operator = req.get("operator") or user_name(uid)
                log.warning("operator: force_disarm of robot %r requested by %s (uid %d, via %s): %s",
                            robot.name, operator, uid, cause, req["reason"])
                ctl.force_disarm(robot, operator=operator, reason=req["reason"], cause=cause)
        except DisarmFailed as exc:
            return error_response(exc.code, safe_text(exc),
                                  failures=[{"path": "/".join(p), "kind": k, "detail": safe_text(d)}
                                            for p, k, d in exc.failures],
                                  status=robot_status(robot))
        except SafetyError as exc:
            return error_response(exc.code, safe_text(exc), status=robot_status(robot))
        except Exception as exc:
            log.error("operator: %s of robot %r raised", op, robot.name, exc_info=True)
            return error_response("internal", f"{op} of robot {robot.name!r} raised {type(exc).__name__}: "
                                  f"{safe_text(exc)}", status=robot_status(robot))
        return {"ok": True, "pid": self.pid, "status": robot_status(robot)}

    def _disarm_every(self, caller: Caller, uid: int) -> dict[str, Any]:
        """``disarm`` without a robot: every robot of the process at once, each on its own thread."""
        robots = self.robots()
        answers: dict[int, dict[str, Any]] = {}

        def one(r: Any) -> None:
            try:
                authority.check(caller, "disarm", robot=r.name)
            except SafetyError as exc:
                answers[id(r)] = self._refused(exc, "disarm", caller, r)
                return
            answers[id(r)] = self._act(r, Op.DISARM, {"op": Op.DISARM}, caller, uid)

        threads = []
        for r in robots:
            t = threading.Thread(target=one, args=(r,), name=f"beambots-operator-disarm:{r.name}", daemon=True)
            try:
                t.start()
            except RuntimeError:
                # No thread to be had (the process is out of them): disarm this robot
                # here, after the ones already started, rather than not at all and
                # with no answer for any of them.
                log.error("operator: no thread to disarm robot %r; disarming it on the request's thread", r.name)
                one(r)
                continue
            threads.append(t)
        for t in threads:
            t.join()
        out = [{"name": r.name, **answers.get(id(r), error_response("internal", "no answer (logged)"))}
               for r in robots]
        return {"ok": all(a.get("ok") for a in out), "pid": self.pid, "robots": out}

    def _events(self, after: int, wait: float) -> dict[str, Any]:
        deadline = time.monotonic() + wait
        while True:
            events, last, dropped = self._feed.since(after)
            remaining = deadline - time.monotonic()
            if events or remaining <= 0 or self._stopping.is_set():
                return {"ok": True, "pid": self.pid, "events": events, "last": last, "dropped": dropped}
            # Queue subscriptions have no shared wake-up across robots: look again soon.
            self._stopping.wait(min(remaining, 0.01))

    def _execute(self, robot: Any, req: dict[str, Any], caller: Caller) -> dict[str, Any]:
        name = req["command"]
        cause = caller.front_end
        log.info("operator: command %r of robot %r requested via %s", name, robot.name, cause)
        token: int | None = None
        gate: UngrantedCommands | None = None
        if Capability.ARM not in caller.capabilities:
            # The definition says this command cannot arm; its code is held to that by the
            # robot's arm gate, closed from before it starts until its thread ends.
            with self._robots_lock:
                gate = self._gates.get(id(robot))
            if gate is None:
                return error_response("not_authorized", f"robot {robot.name!r}: execute {name!r} refused: the "
                                      f"caller {caller.describe()} lacks arm and the robot has no arm gate to "
                                      "hold the command to that (logged) (not_authorized)")
            token = gate.begin(caller, name)
        try:
            # The front end travels on the handle: a flip the command makes records it.
            handle = robot.execute_from(cause, name, req.get("goal") or {})
        except CommandRejected as exc:
            return error_response(exc.code, safe_text(exc), status=robot_status(robot))
        else:
            if gate is not None and token is not None:
                gate.started(token, handle)
                token = None
        finally:
            if gate is not None and token is not None:
                gate.end(token)  # it never started
        timeout = req.get("timeout", EXECUTE_TIMEOUT)
        try:
            value = handle.result(timeout)
        except TimeoutError:
            return error_response("timeout", f"command {name!r} of robot {robot.name!r} did not finish within "
                                  f"{timeout:g} s (it is still running)", status=robot_status(robot))
        except SafetyError:
            raise  # answered with its code by the caller
        except Exception as exc:
            return error_response("command_failed", f"command {name!r} of robot {robot.name!r} raised "
                                  f"{type(exc).__name__}: {safe_text(exc)}", status=robot_status(robot))
        return {"ok": True, "pid": self.pid, "result": jsonable(value), "status": robot_status(robot)}


@dataclass
class _Pending:
    """A connection still sending its request line (owned by the accept thread)."""

    uid: int
    pid: int  # the peer's, from SO_PEERCRED: what the front end is read from (_caller)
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


_hooks_installed = False


def _install_hooks() -> None:
    """The fork and exit hooks, installed with the first server (under ``_lock``):
    importing this module changes nothing about the process."""
    global _hooks_installed
    if not _hooks_installed:
        os.register_at_fork(after_in_child=_after_fork_in_child)
        atexit.register(_at_exit)
        _hooks_installed = True


def _at_exit() -> None:
    # An interpreter that exits with robots still enrolled leaves no socket behind.
    srv = _server
    if srv is not None and srv.pid == os.getpid():
        try:
            srv._remove_own_socket(srv.path)
        except OperatorError:
            pass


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
    if os.environ.get(ENV_DISABLE, "").lower() in ("off", "0", "no", "false"):
        return None
    with _lock:
        if _server is None:
            _install_hooks()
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
