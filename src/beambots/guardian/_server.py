"""The guardian process: runs disarm callbacks off the robot's GIL and watches the robot.

One guardian serves one robot (spawned by it, ``--once``) or many (run on its
own, ``beambots guardian``, under systemd say). Per robot it keeps a *session*: the
registered callbacks (imported here, by reference), the robot's safety state as the
robot reports it (synchronously, before each transition is published), and the time
of the last heartbeat.

Watch rule: when the robot's control connection closes (the process died, or sent a
line we refused) or no heartbeat arrived for longer than the session's window, the
robot is lost, and the guardian executes the generated machine's ``process_lost``
cell for the state the robot last reported (:mod:`._decide`): its actions in the
listed order (``run_callbacks`` runs EVERY registered callback, each on its own
executor thread with the robot's timeout), a transient target committed before the
callbacks and left by the outcome event (``callbacks_ok`` / ``callbacks_failed``)
after them, each commit journaled as a transition naming the spec event (cause
``guardian``). A watchdog heartbeat
driven by the robot (``beambots.hardware.watchdog``) is a registered component whose
disarm callback drops the enable line, so running every callback also stops it and
the external watchdog cuts power (docs/guardian.md "Watchdog").

Threads (all owned by :class:`Guardian`, joined by :meth:`Guardian.stop`): the accept
loop (the caller of :meth:`Guardian.serve`), one reader per connection, one watch
thread, one thread per heartbeat-loss action, and the executor's workers.

Signals. A Python signal handler runs only on the main thread, between bytecodes,
and the kernel may hand a process-directed SIGTERM to any thread (or to the main
thread just before it enters ``epoll_wait``): the C-level handler then only sets a
flag and the accept loop, blocked without a timeout, never looks at it. So the
guardian never relies on its Python handler: :func:`main` makes the wake pipe the
interpreter's signal wakeup fd (``signal.set_wakeup_fd``), the C handler writes the
signal number into it from whichever thread caught the signal, and the accept loop
reads it and stops. The Python-level handler does nothing (it takes no lock, logs
nothing: it may interrupt code holding the logging or ``Event`` locks).
"""

from __future__ import annotations

import faulthandler
import logging
import os
import secrets
import select
import selectors
import signal
import socket
import stat
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

from beambots.safety import CallbackResult, DisarmReport, Entry, ThreadExecutor

from . import _claim
from . import _protocol as P
from ._callbacks import resolve
from ._decide import Machine, Pending, load_machine
from ._writer import JournalWriter

__all__ = ["Guardian", "default_socket_path"]

log = logging.getLogger("beambots.guardian")

HELLO_SECONDS = 5.0  # a connection must introduce itself within this
POLL = 1.0  # socket timeout of reader threads: how often they notice stop()
GONE_WAIT = 0.5  # after a channel closed: how long to wait for the process to finish exiting
DRIVE_GRACE = 1.0  # past a robot's timeout, how long its own in-process run may hold its drive lock
LATE_WAKE = 0.05  # the watch woke this much past its deadline: this process was stopped or starved
CATCH_UP = 0.1  # how long a due action is put off after a late wake, for the readers to handle their backlog
IMPORT_SECONDS = 5.0  # longest a callback module may take to import here (the robot waits 10 s)
RESULT_ROOM = P.MAX_LINE - 4096  # bytes a result may use: details are cut to fit, never dropped


def default_socket_path() -> str:
    """``$BEAMBOTS_GUARDIAN_SOCKET``, else ``$XDG_RUNTIME_DIR/beambots/guardian.sock``,
    else ``/tmp/beambots-<uid>/guardian.sock``."""
    env = os.environ.get("BEAMBOTS_GUARDIAN_SOCKET")
    if env:
        return env
    base = os.environ.get("XDG_RUNTIME_DIR")
    d = os.path.join(base, "beambots") if base else f"/tmp/beambots-{os.getuid()}"
    return os.path.join(d, "guardian.sock")


class _Process:
    """The robot process, watched through a pidfd (no PID-reuse race) or /proc."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.fd: int | None = None
        try:
            self.fd = os.pidfd_open(pid)
        except (AttributeError, OSError):
            self.fd = None

    def gone(self, wait: float = 0.0) -> bool:
        """True once the process has exited (a zombie counts as exited)."""
        if self.fd is not None:
            r, _, _ = select.select([self.fd], [], [], wait)
            return bool(r)
        deadline = time.monotonic() + wait
        while True:
            try:
                with open(f"/proc/{self.pid}/stat", "rb") as f:
                    state = f.read().rsplit(b")", 1)[1].split()[0]
                if state in (b"Z", b"X"):
                    return True
            except (OSError, IndexError):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)  # only without pidfd (Linux < 5.3): no event to wait on

    def stopped(self) -> bool:
        """True while every thread of the process is stopped (``SIGSTOP``; a debugger
        may stop one thread and leave the others running): it drives nothing."""
        try:
            tasks = os.listdir(f"/proc/{self.pid}/task")
            for tid in tasks:
                with open(f"/proc/{self.pid}/task/{tid}/stat", "rb") as f:
                    if f.read().rsplit(b")", 1)[1].split()[0] not in (b"T", b"t"):
                        return False
        except (OSError, IndexError):
            return False
        return bool(tasks)

    def close(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


class _Session:
    """One robot's connection state. Fields guarded by ``lock`` unless noted."""

    def __init__(self, robot: str, token: str, control: socket.socket, process: _Process, uid: int,
                 window: float, timeout: float) -> None:
        self.robot = robot
        self.token = token
        self.control = control
        # Liveness answers go out on a non-blocking twin of the control socket: in
        # Python's timeout mode a send first waits (up to the timeout) for room, even
        # with MSG_DONTWAIT, which would stall the reader behind a robot that does not read.
        self.nowait = control.dup()
        self.nowait.setblocking(False)
        self.process = process
        self.uid = uid
        self.window = window
        self.timeout = timeout
        self.lock = threading.Lock()
        self.send_lock = threading.Lock()
        self.entries: dict[tuple[str, ...], Entry] = {}
        self.state: str | None = None
        self.pending: Pending | None = None  # a step the robot announced and has not committed yet
        self.acted_beat: float | None = None  # last_beat when a heartbeat loss was acted on
        self.last_beat = time.monotonic()  # written by the reader only; a float store is atomic
        self.reader: P.LineReader | None = None  # the control reader, once the session reads
        self.lines_handled = 0  # lines of the control reader handled so far (written by the reader only)
        self.drive: _claim.DriveLock | None = None  # the robot's drive lock (:mod:`._claim`), from the control hello
        self.postponed_beat: float | None = None  # last_beat when a due action was put off (a late watch)
        self.acting = False
        self.idle = threading.Event()  # set while no action runs (guarded with `lock`)
        self.idle.set()
        self.closed = False
        self.runners: set[socket.socket] = set()
        self.busy: set[socket.socket] = set()  # runner connections whose disarm request is running
        self.running = 0  # disarm requests of the robot's running now (guarded by `lock`)
        self.ran = threading.Condition(self.lock)  # notified when one ends
        self.refs: dict[str, Any] = {}  # callback reference -> the object imported at registration
        self.ended = threading.Event()  # set by the reader when the session is over (acted, closed)


class Guardian:
    """The guardian server.

    Args:
        socket_path: where to listen. Its directory must be owned by us and not writable
            by group or others (else a local user could swap the socket); 0700 is what
            :meth:`GuardianClient.spawn` creates and what docs/guardian.md recommends.
        journal_path: the safety journal to write, or None.
        window: heartbeat window for robots whose hello does not give one.
        once: serve a single robot session, then exit (the spawned mode).
        allowed_uid: the only uid allowed to connect (default: our own effective uid),
            checked with ``SO_PEERCRED``.
        accept_timeout: in ``once`` mode, exit if no robot connected within this.
        machine: the generated machine whose ``process_lost`` row decides a lost robot
            (default: the package's own; see :mod:`._decide`).
    """

    def __init__(self, socket_path: str, *, journal_path: str | None = None, window: float = 0.5,
                 once: bool = False, allowed_uid: int | None = None, accept_timeout: float = 60.0,
                 machine: Machine | None = None) -> None:
        self.machine = Machine() if machine is None else machine
        self.socket_path = os.path.abspath(socket_path)
        self.journal_path = journal_path
        self.window = window
        self.once = once
        self.allowed_uid = os.geteuid() if allowed_uid is None else allowed_uid
        self.accept_timeout = accept_timeout
        self.executor = ThreadExecutor(warm=16)
        self.journal: Any = None
        self._sessions: dict[str, _Session] = {}
        # Each robot's drive lock and the sessions using it (guarded by _cond): a robot
        # that reconnects with the same memfd shares the lock's count with the runs of
        # its earlier session, which may still drive (a callback past its timeout).
        self._drives: dict[str, tuple[_claim.DriveLock, int]] = {}
        self._cond = threading.Condition()  # guards _sessions; wakes the watch thread
        self._stopping = threading.Event()
        self._stopped = False
        self._threads: set[threading.Thread] = set()
        self._threads_lock = threading.Lock()
        self._listener: socket.socket | None = None
        # Wakes the accept loop: stop_async() writes b"\0"; with stop_on_signals() the
        # interpreter's C signal handler writes the signal number (module docstring).
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)  # set_wakeup_fd requires it; a full pipe already wakes
        self._stop_signals: frozenset[int] = frozenset()
        self._served = 0

    # --------------------------------------------------------------- lifecycle
    def bind(self) -> None:
        """Check the runtime directory, bind and listen; open the journal; warm the executor.

        Raises:
            PermissionError: the directory is not ours or is writable by others.
            FileExistsError: another guardian is listening on the socket.
        """
        d = os.path.dirname(self.socket_path)
        st = os.stat(d)
        if st.st_uid != os.geteuid() or st.st_mode & 0o022:
            raise PermissionError(f"guardian: runtime directory {d} must be owned by uid {os.geteuid()} and not "
                                  f"writable by group/others (mode {stat.filemode(st.st_mode)}, owner {st.st_uid}); "
                                  "use a 0700 directory")
        if st.st_mode & 0o077:
            log.warning("guardian: runtime directory %s is accessible to other users (%s); only the peer uid "
                        "check keeps them out: prefer mode 0700", d, stat.filemode(st.st_mode))
        if os.path.exists(self.socket_path):
            probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                probe.connect(self.socket_path)
            except OSError:
                os.unlink(self.socket_path)  # stale socket of a dead guardian
            else:
                raise FileExistsError(f"guardian: another guardian is listening on {self.socket_path}")
            finally:
                probe.close()
        lst = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o177)
        try:
            lst.bind(self.socket_path)
        finally:
            os.umask(old)
        lst.listen(128)  # a queue drained at once: idle clients must not make the robot's own connect fail
        lst.setblocking(False)
        self._listener = lst
        if self.journal_path:
            import sqlite3

            from beambots.journal import Journal

            try:
                journal = Journal(self.journal_path)
            except sqlite3.Error as exc:
                raise ValueError(f"journal {self.journal_path}: {exc}") from exc
            # Readers and actions only enqueue: journal I/O never delays a heartbeat.
            self.journal = JournalWriter(journal)
        self.executor.warm_up()
        self._spawn(self._watch, "beambots-guardian-watch")
        log.info("guardian %d listening on %s (journal %s)", os.getpid(), self.socket_path, self.journal_path)

    def stop_on_signals(self, signals: Sequence[int] = (signal.SIGTERM, signal.SIGINT)) -> None:
        """Stop serving when one of ``signals`` arrives, whichever thread the kernel gives it to.

        Call from the main thread (Python's rule for signal handlers), before
        :meth:`bind` so that a signal during start-up is not lost. Makes the wake pipe
        the interpreter's signal wakeup fd; the Python-level handler is a no-op, the
        accept loop acts on the signal number it reads from the pipe (module docstring,
        "Signals").
        """
        self._stop_signals = frozenset(int(s) for s in signals)
        signal.set_wakeup_fd(self._wake_w, warn_on_full_buffer=False)
        for sig in self._stop_signals:
            signal.signal(sig, _ignore_signal)

    def serve(self) -> None:
        """Accept connections until :meth:`stop` (or, with ``once``, until the session ended)."""
        assert self._listener is not None, "bind() first"
        sel = selectors.DefaultSelector()
        sel.register(self._listener, selectors.EVENT_READ)
        sel.register(self._wake_r, selectors.EVENT_READ)
        started = time.monotonic()
        try:
            while not self._stopping.is_set():
                timeout = None
                if self.once and self._served == 0:
                    timeout = max(0.0, started + self.accept_timeout - time.monotonic())
                    if timeout == 0.0:
                        log.error("guardian: no robot connected within %.0f s; exiting", self.accept_timeout)
                        break
                for key, _ in sel.select(timeout):
                    if key.fileobj is self._listener:
                        self._accept()
                    else:
                        self._drain_wake()
        finally:
            sel.close()
            self.stop()

    def _drain_wake(self) -> None:
        """Empty the wake pipe; a stop signal's number in it stops the accept loop."""
        while True:
            try:
                data = os.read(self._wake_r, 4096)
            except (BlockingIOError, InterruptedError):
                return
            if not data:
                return  # pragma: no cover -- the write end stays open for the guardian's life
            for sig in set(data) & self._stop_signals:
                log.warning("guardian: signal %d: stopping", sig)
                self._stopping.set()

    def stop(self) -> None:
        """Stop serving: act for every robot still live (fail safe), close, join threads.

        Every wait here is bounded: a session's reader gets the robot's disarm timeout
        plus a margin to apply what the robot already sent and act; after that this
        thread acts for it. Threads are then joined against one shared deadline.
        """
        with self._cond:
            if self._stopped:
                return
            self._stopped = True
        self.stop_async()
        with self._cond:
            # Under _cond: a control hello registering after this sees _stopping and is refused.
            sessions = list(self._sessions.values())
            self._cond.notify_all()
        for s in sessions:
            # Shut only our read side: the reader still gets every line the robot sent
            # before this (an "armed" transition in flight must count), then end of
            # stream; it acts ("guardian_stopping") and can still tell the robot.
            try:
                s.control.shutdown(socket.SHUT_RD)
            except OSError:
                pass
        deadline = time.monotonic() + max((s.timeout for s in sessions), default=0.0) + GONE_WAIT + 3 * POLL
        for s in sessions:
            s.ended.wait(max(0.0, deadline - time.monotonic()))
        for s in sessions:
            if not s.ended.is_set():
                # Its reader is stuck (it cannot be in recv: we shut that down). The
                # guardian is going away while the robot is live: nobody would watch it.
                log.error("guardian: robot %r: session reader did not finish; acting from stop()", s.robot)
                self._act(s, P.Lost.GUARDIAN_STOPPING)
                self._close_session_sockets(s)
        if self._listener is not None:
            self._listener.close()
            try:
                os.unlink(self.socket_path)
            except FileNotFoundError:
                pass
        me = threading.current_thread()
        with self._threads_lock:
            threads = [t for t in self._threads if t is not me]
        deadline = time.monotonic() + POLL * 3
        for t in threads:
            t.join(max(0.0, deadline - time.monotonic()))
        if self.journal is not None:
            self.journal.close(POLL * 3)

    def _spawn(self, target: Any, name: str, *args: Any) -> threading.Thread:
        def body() -> None:
            try:
                target(*args)
            finally:
                with self._threads_lock:
                    self._threads.discard(threading.current_thread())

        t = threading.Thread(target=body, name=name, daemon=True)
        with self._threads_lock:
            self._threads.add(t)
        t.start()
        return t

    # ------------------------------------------------------------- connections
    def _accept(self) -> None:
        assert self._listener is not None
        try:
            conn, _ = self._listener.accept()
        except (BlockingIOError, InterruptedError):  # pragma: no cover -- one accept loop: readable means queued
            return
        conn.setblocking(True)
        try:
            pid, uid, _gid = P.peer_credentials(conn)
        except OSError as exc:  # pragma: no cover -- SO_PEERCRED of an accepted AF_UNIX socket does not fail
            log.warning("guardian: refused a connection: cannot read its credentials: %s", exc)
            conn.close()
            return
        if uid != self.allowed_uid:
            # SO_PEERCRED is recorded by the kernel at connect(): it cannot be forged.
            log.warning("guardian: refused connection from pid %d uid %d: only uid %d may connect",
                        pid, uid, self.allowed_uid)
            conn.close()
            return
        self._spawn(self._connection, f"beambots-guardian-conn:{pid}", conn, pid, uid)

    def _refuse(self, conn: socket.socket, pid: int, why: str) -> None:
        log.warning("guardian: refused message from pid %d, dropping its connection: %s", pid, why)
        try:
            conn.shutdown(socket.SHUT_RDWR)
        except OSError:  # pragma: no cover -- an accepted socket shuts down even after its peer closed
            pass
        conn.close()

    def _connection(self, conn: socket.socket, pid: int, uid: int) -> None:
        """Reader thread of one connection: hello, then the role's loop."""
        conn.settimeout(HELLO_SECONDS)
        reader = P.LineReader(conn)
        fds: list[int] = []
        try:
            line, fds = reader.read_line_and_fds(1)
            if line is None:
                conn.close()
                return
            hello = P.decode(line, {P.Msg.HELLO})
            if hello["v"] != P.VERSION:
                raise P.ProtocolError(f"hello: protocol version {hello['v']}, this guardian speaks {P.VERSION}")
            if not fds:
                raise P.ProtocolError(f"hello: a {hello['role']} connection must pass its "
                                      f"{'claim pipe' if hello['role'] == P.Role.RUNNER else 'drive lock'} with the "
                                      "hello (SCM_RIGHTS); none came")
            adopt = _claim.adopt if hello["role"] == P.Role.RUNNER else _claim.adopt_lock
            fds.insert(0, adopt(fds.pop(0)))  # ours replaces the passed one (closed)
        except (P.ProtocolError, OSError, ValueError) as exc:
            for fd in fds:
                os.close(fd)
            self._refuse(conn, pid, f"bad hello: {exc}")
            return
        conn.settimeout(POLL)
        if hello["role"] == P.Role.CONTROL:
            self._control(conn, reader, hello, pid, uid, fds[0])  # the session's drive lock owns the descriptor
        else:
            try:
                self._runner(conn, reader, hello, pid, uid, fds[0])
            finally:
                os.close(fds[0])

    def _send(self, s: _Session, conn: socket.socket, msg: dict[str, Any]) -> bool:
        try:
            data = P.encode(msg)
            with s.send_lock:
                conn.sendall(data)
            return True
        except (OSError, P.ProtocolError) as exc:
            log.warning("guardian: robot %r: cannot send %s: %s", s.robot, msg.get("type"), exc)
            return False

    def _send_nowait(self, s: _Session, msg: dict[str, Any]) -> None:
        """Send a liveness answer only if it cannot block this reader (else skip it).

        A robot that does not read (stopped, starved) must not stall the reader that
        watches its heartbeats; a skipped ``alive`` only makes the robot doubt us sooner.
        """
        if not s.send_lock.acquire(blocking=False):
            return
        try:
            # A line this short goes into one socket buffer or not at all (EAGAIN), so a
            # skipped answer never leaves half a line in the stream.
            s.nowait.send(P.encode(msg), socket.MSG_DONTWAIT | socket.MSG_NOSIGNAL)
        except OSError:
            pass  # full buffer or closing: the robot's own reader will tell it
        finally:
            s.send_lock.release()

    # ----------------------------------------------------------------- control
    def _control(self, conn: socket.socket, reader: P.LineReader, hello: dict[str, Any], pid: int, uid: int,
                 drive: int) -> None:
        """A control connection: its session, refused or served; ``drive`` (the robot's
        drive lock) is the session's from here, closed with it or with the refusal."""
        lock = _claim.DriveLock(drive)
        robot = hello["robot"]
        if "session" in hello:
            lock.close()
            self._refuse(conn, pid, "hello: a control connection carries no session token")
            return
        with self._cond:
            if self._stopping.is_set():
                stopping = True
                busy = False
            elif robot in self._sessions or (self.once and self._served):
                stopping = False
                busy = True
            else:
                stopping = False
                busy = False
                self._served += 1
                s = _Session(robot, secrets.token_hex(16), conn, _Process(pid), uid,
                             float(hello.get("window", self.window)), float(hello.get("timeout", 5.0)))
                s.drive = self._drive_for(robot, lock)
                self._sessions[robot] = s
        if stopping or busy:
            lock.close()
            self._refuse(conn, pid, f"hello: robot {robot!r}: the guardian is stopping" if stopping else
                         f"hello: robot {robot!r} already has a session with this guardian")
            return
        log.info("guardian: robot %r (pid %d) connected, window %.3f s, timeout %.3f s", robot, pid, s.window,
                 s.timeout)
        try:
            self._control_session(s, conn, reader, pid)
        finally:
            s.ended.set()  # stop() waits for this (bounded)
        if self.once:
            self.stop_async()

    def _control_session(self, s: _Session, conn: socket.socket, reader: P.LineReader, pid: int) -> None:
        """Read the robot's control messages until end of stream; then act if it is live.

        Ends on end of stream: the robot closed, or stop() shut our read side (after
        the lines already received, so a transition the robot sent counts). A read
        timeout while stopping also ends it (nothing was in flight).
        """
        robot = s.robot
        reason: str = P.Lost.CHANNEL_CLOSED
        s.lines_handled = reader.lines_out  # the hello was read and handled before
        s.reader = reader
        if self._send(s, conn, {"type": P.Msg.WELCOME, "v": P.VERSION, "session": s.token, "pid": os.getpid()}):
            try:
                while True:
                    try:
                        line = reader.read_line()
                    except TimeoutError:
                        if self._stopping.is_set():
                            break
                        continue
                    if line is None:
                        break
                    self._on_control(s, P.decode(line, P.TO_GUARDIAN[P.Role.CONTROL]))
                    s.lines_handled += 1
            except P.ProtocolError as exc:
                reason = f"dropped: {exc}"
                log.warning("guardian: robot %r: refused message from pid %d, dropping its connection: %s",
                            robot, pid, exc)
            except ConnectionResetError:
                # The robot went away with our answers still unread in its buffer (a
                # kill -9 between two heartbeats): a closed channel like any other.
                pass
            except OSError as exc:  # pragma: no cover -- not a reset: only a socket stop() closed under a stuck reader
                reason = f"channel_error: {exc}"
            except Exception as exc:  # noqa: BLE001  # pragma: no cover -- a bug here; it must still leave the robot disarmed
                reason = f"internal_error: {type(exc).__name__}: {exc}"
                log.critical("guardian: robot %r: control reader failed", robot, exc_info=True)
        if self._stopping.is_set() and reason == P.Lost.CHANNEL_CLOSED:
            # The guardian is going away while the robot may be live: nobody would watch
            # it. Its channel is still open for writing, so _act tells it.
            self._act(s, P.Lost.GUARDIAN_STOPPING)
            with s.lock:
                s.closed = True
        else:
            with s.lock:
                s.closed = True
            self._act(s, reason)
        self._close_session_sockets(s)
        s.idle.wait()  # a heartbeat-loss action may still be using the pidfd
        s.process.close()
        if s.drive is not None:
            self._drive_done(robot, s.drive)
        with self._cond:
            if self._sessions.get(robot) is s:
                del self._sessions[robot]
        log.info("guardian: robot %r session ended (%s)", robot, reason)

    def _drive_for(self, robot: str, lock: _claim.DriveLock) -> _claim.DriveLock:
        """The drive lock a new session of ``robot`` uses (caller holds ``_cond``).

        The same memfd as an earlier session's (the robot reconnected): that lock, so
        the runs of both count together. Another memfd (a new client, a restarted
        robot) while runs of the earlier one still drive: the new lock is held for as
        long as they do, so the robot's runs under it wait for them.
        """
        old = self._drives.get(robot)
        if old is not None and old[0].same_file(lock.fd):
            lock.close()
            self._drives[robot] = (old[0], old[1] + 1)
            return old[0]
        if old is not None and not lock.inherit(old[0]):
            log.critical("guardian: robot %r: a run of its earlier session still drives its callbacks, and its new "
                         "session already runs them itself", robot)
        if old is not None and old[1] == 0:
            old[0].close()
        self._drives[robot] = (lock, 1)
        return lock

    def _drive_done(self, robot: str, lock: _claim.DriveLock) -> None:
        """A session of ``robot`` ended: its drive lock closes once no session uses it
        and no run holds it."""
        with self._cond:
            entry = self._drives.get(robot)
            if entry is not None and entry[0] is lock:
                if entry[1] > 1:
                    self._drives[robot] = (lock, entry[1] - 1)
                    return
                if not lock.held():
                    del self._drives[robot]
                else:
                    # Kept for the next session of this robot to inherit from while a run
                    # of this one still drives; closed once that run ends.
                    self._drives[robot] = (lock, 0)
                    lock.when_free(lambda: self._forget_drive(robot, lock))
                    return
        lock.close()  # now, or when the last run holding it has ended

    def _forget_drive(self, robot: str, lock: _claim.DriveLock) -> None:
        """The last run of an ended session's lock is over: close it, unless a new
        session of the robot took it up (the same memfd) meanwhile."""
        with self._cond:
            entry = self._drives.get(robot)
            if entry is not None and entry[0] is lock:
                if entry[1] > 0:
                    return  # in use again: its session's end closes it
                del self._drives[robot]
        lock.close()

    def stop_async(self) -> None:
        """Ask the accept loop to stop (safe from any thread, including readers)."""
        self._stopping.set()
        try:
            os.write(self._wake_w, b"\0")  # 0 is no signal number
        except BlockingIOError:
            pass  # the pipe is full: the accept loop is woken already

    def _on_control(self, s: _Session, msg: dict[str, Any]) -> None:
        t = msg["type"]
        if t == P.Msg.HEARTBEAT:
            s.last_beat = time.monotonic()
            self._send_nowait(s, {"type": P.Msg.ALIVE, "seq": msg["seq"]})
        elif t in (P.Msg.STATE, P.Msg.TRANSITION, P.Msg.PENDING):
            with s.lock:
                if t == P.Msg.PENDING:
                    s.pending = Pending(msg["from_state"], msg["to_state"], msg["event"], msg["cause"])
                else:
                    s.state = msg["state"] if t == P.Msg.STATE else msg["to_state"]
                    s.pending = None  # committed (or superseded by a full report)
                watched = self.machine.watched(_effective(s))
            if t == P.Msg.TRANSITION:
                self._journal("transition", s.robot, from_state=msg["from_state"], to_state=msg["to_state"],
                              event=msg["event"], cause=msg["cause"])
            if watched:
                with self._cond:
                    self._cond.notify_all()  # the watch computes a new deadline
        elif t == P.Msg.RECORD:
            self._journal(msg["kind"], s.robot, **msg["fields"])
            if msg["kind"] == "deregistration" and P._path(msg["fields"].get("path")) is None:
                with s.lock:
                    s.entries.pop(tuple(msg["fields"]["path"]), None)
        elif t == P.Msg.UNREGISTER:
            with s.lock:
                s.entries.pop(tuple(msg["path"]), None)
        else:  # clean_stop: the last control type decode() admits
            self._journal("clean_stop", s.robot, pid=s.process.pid, state=s.state)

    def _close_session_sockets(self, s: _Session) -> None:
        """Close the session's connections, except a runner whose disarm request is
        running: the robot takes a closed connection after ``accepted`` for a run that
        is over, so that one closes after its answer (its thread does it)."""
        with s.lock:
            idle = [r for r in s.runners if r not in s.busy]
            socks = [s.control, *idle]
            s.runners.difference_update(idle)
            busy = len(s.busy)
        if busy:
            log.info("guardian: robot %r: session over; %d runner connection(s) with a disarm running close after "
                     "its answer", s.robot, busy)
        for c in socks:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            c.close()
        s.nowait.close()

    # ------------------------------------------------------------------ runner
    def _runner(self, conn: socket.socket, reader: P.LineReader, hello: dict[str, Any], pid: int, uid: int,
                claim: int) -> None:
        """A runner connection's loop; ``claim`` is its claim pipe (:mod:`._claim`): a
        disarm request runs here only when this guardian took its byte first."""
        with self._cond:
            s = self._sessions.get(hello["robot"])
        if s is None or hello.get("session") != s.token or uid != s.uid:
            self._refuse(conn, pid, f"hello: runner for robot {hello['robot']!r} without a valid session token")
            return
        with s.lock:
            if s.closed:
                conn.close()
                return
            s.runners.add(conn)
        if not self._send(s, conn, {"type": P.Msg.WELCOME, "v": P.VERSION, "session": s.token, "pid": os.getpid()}):
            return
        try:
            while not self._stopping.is_set():
                try:
                    line = reader.read_line()
                except TimeoutError:
                    continue
                if line is None:
                    break
                # Said before any callback starts, and before a large request is checked
                # (256 KiB take tens of ms to validate): the robot waits only a short,
                # fixed time for it, so a hung guardian is found at once.
                early = P.disarm_request_id(line)
                if early is not None and not self._take(s, conn, claim, early):
                    break
                msg = P.decode(line, P.TO_GUARDIAN[P.Role.RUNNER])
                if msg["type"] == P.Msg.REGISTER:
                    reply = self._register(s, msg)
                else:
                    if early != msg["id"]:
                        if early is not None:  # pragma: no cover -- the tail is the last key, the id decode() read
                            raise P.ProtocolError(f"disarm: id {msg['id']} is not the {early} it ended with")
                        if not self._take(s, conn, claim, msg["id"]):
                            break
                    with s.lock:
                        s.running += 1
                        s.busy.add(conn)
                    try:
                        reply = self._disarm_request(s, msg)
                    finally:
                        with s.lock:
                            s.running -= 1
                            s.ran.notify_all()
                if not self._send(s, conn, reply):
                    break
                with s.lock:
                    s.busy.discard(conn)
                    if s.closed:
                        break  # the session ended while this request ran: closed now, after its answer
        except P.ProtocolError as exc:
            log.warning("guardian: robot %r: refused runner message from pid %d, dropping the connection: %s",
                        s.robot, pid, exc)
        except OSError as exc:
            if not s.closed:
                log.warning("guardian: robot %r: runner connection of pid %d failed, dropping it: %s", s.robot, pid,
                            exc)
        with s.lock:
            s.busy.discard(conn)
            s.runners.discard(conn)
        try:
            conn.close()
        except OSError:  # pragma: no cover -- close(2) of an open socket fd does not fail
            pass

    def _take(self, s: _Session, conn: socket.socket, claim: int, request: int) -> bool:
        """Take disarm ``request``'s claim, then say ``accepted``: False (drop the
        connection) when the robot took the claim first or the answer cannot go."""
        if not _claim.take(claim):
            # The robot's deadline passed before this guardian read the request (it was
            # stopped, hung or starved), and the robot runs the callbacks itself: running
            # them here too would drive the same hardware from two processes at once.
            log.warning("guardian: robot %r took disarm request %d back before this guardian took it (it runs the "
                        "callbacks itself): not running it here", s.robot, request)
            return False
        return self._send(s, conn, {"type": P.Msg.ACCEPTED, "id": request})

    def _resolve(self, ref: str, limit: float) -> Any:
        """``resolve(ref)`` on its own thread, waiting at most ``limit`` seconds.

        A module that takes longer to import is refused (the robot's request would
        time out and be taken for a lost guardian otherwise). The import thread goes
        on (threads cannot be killed); a later import of that module waits for it.

        Raises:
            LookupError: the reference does not resolve, or not within ``limit``.
        """
        box: dict[str, Any] = {}
        done = threading.Event()

        def work() -> None:
            try:
                box["fn"] = resolve(ref)
            except LookupError as exc:
                box["exc"] = exc
            finally:
                done.set()

        self._spawn(work, "beambots-guardian-import")
        if not done.wait(limit):
            raise LookupError(f"importing {ref} took longer than {limit:g} s in the guardian; make the module "
                              "import quickly (move slow set-up out of import time)")
        if "exc" in box:
            raise box["exc"]
        return box["fn"]

    def _register(self, s: _Session, msg: dict[str, Any]) -> dict[str, Any]:
        path = tuple(msg["path"])
        try:
            fn = self._resolve(msg["callback"], IMPORT_SECONDS)
        except LookupError as exc:
            log.error("guardian: robot %r: refused registration of %s: %s", s.robot, "/".join(path), exc)
            return {"type": P.Msg.REFUSED, "id": msg["id"], "reason": f"the guardian cannot use it: {exc}"}
        with s.lock:
            s.entries[path] = Entry(path, fn, msg["opts"])
            s.refs[msg["callback"]] = fn
        return {"type": P.Msg.REGISTERED, "id": msg["id"]}

    def _disarm_request(self, s: _Session, msg: dict[str, Any]) -> dict[str, Any]:
        """A disarm the robot's controller asked for: run it, answer with the report."""
        entries: list[Entry] = []
        unresolved: dict[int, CallbackResult] = {}
        timeout = float(msg["timeout"])
        with s.lock:
            known = dict(s.refs)
        for i, e in enumerate(msg["entries"]):
            path = tuple(e["path"])
            try:
                # Registered callbacks were imported then; only a new one imports now,
                # bounded by the run's own timeout.
                fn = known.get(e["callback"]) or self._resolve(e["callback"], min(timeout, IMPORT_SECONDS))
                entries.append(Entry(path, fn, e["opts"]))
            except LookupError as exc:
                unresolved[i] = CallbackResult(path, False, "exception", f"guardian: {exc}", 0.0)
        assert s.drive is not None  # a session is made with its drive lock

        def waiting() -> None:
            log.critical("guardian: robot %r: disarm request %d waits for the robot's own in-process run of its "
                         "callbacks to end (at most %.1f s)", s.robot, msg["id"], timeout + DRIVE_GRACE)

        report = _claim.run_holding(s.drive, self.executor, s.robot, entries, timeout, timeout + DRIVE_GRACE,
                                    waiting)
        if report is None:
            # The robot is running them itself (in-process) and has been for longer than
            # their timeout: not beside that run.
            detail = (f"guardian: the robot's own in-process run held its drive lock for {timeout + DRIVE_GRACE:g} s; "
                      "not run in the guardian too")
            log.critical("guardian: robot %r: disarm request %d not run: %s", s.robot, msg["id"], detail)
            report = _claim.not_run(s.robot, entries, timeout, detail, 0.0)
        ran = iter(report.results)
        results = [unresolved[i] if i in unresolved else next(ran) for i in range(len(msg["entries"]))]
        return result_message(msg["id"], report.seconds, results)

    # ------------------------------------------------------------------- watch
    def _watch(self) -> None:
        """The watch thread: acts for every live robot whose heartbeat is older than its window.

        A silence is the robot's only when this guardian was there to hear it. A robot
        whose words are waiting unread (in its socket, or received and not handled yet)
        is not lost: this process was stopped or starved, not the robot. And when the
        watch itself woke late (by more than :data:`LATE_WAKE`), every reader was as
        late: an action that fell due then is put off once, by :data:`CATCH_UP`, so the
        readers handle what came meanwhile first (a robot really lost is acted on then).
        """
        wake_at: float | None = None
        while not self._stopping.is_set():
            due: list[_Session] = []
            with self._cond:
                now = time.monotonic()
                late = wake_at is not None and now - wake_at > LATE_WAKE
                nxt: float | None = None
                for s in self._sessions.values():
                    if s.acting or s.closed or s.last_beat == s.acted_beat or not self.machine.watched(_effective(s)):
                        continue
                    when = _silence(s, now, late)
                    if when is None:
                        due.append(s)
                    else:
                        nxt = when if nxt is None else min(nxt, when)
                if not due:
                    if self._stopping.is_set():
                        break  # checked under _cond: stop() notifies under it, no lost wake-up
                    # Woken early by a transition into a live state or by stop().
                    wake_at = None if nxt is None else nxt + 0.001
                    self._cond.wait(None if nxt is None else nxt - now + 0.001)
                    continue
                wake_at = None
            for s in due:
                with s.lock:
                    if s.acting:
                        continue
                    s.acting = True  # claimed here so the next pass does not spawn another
                    s.idle.clear()
                self._spawn(self._act, f"beambots-guardian-act:{s.robot}", s, P.Lost.HEARTBEAT, True)

    def _act(self, s: _Session, reason: str, claimed: bool = False) -> DisarmReport | None:
        """The robot is lost: execute the machine's ``process_lost`` cell, journal, notify.

        A step the robot announced (:class:`~._decide.Pending`) and did not commit
        counts as committed: its process was running that step's callbacks toward
        that target when it was lost, so the guardian journals the step and decides
        from where it was going.
        """
        m = self.machine
        with s.lock:
            if not claimed:
                if s.acting:
                    return None
                s.acting = True
                s.idle.clear()
            if reason == P.Lost.HEARTBEAT:
                s.acted_beat = s.last_beat  # act once per silence, not once per window
            pending, s.pending = s.pending, None
            if pending is not None and pending.from_state != s.state:
                pending = None  # announced from a state the robot has left since: stale
            src = _effective_of(s.state, pending)
            plan = m.lost(src) if src is not None and src in m.states else None
            if pending is None and (plan is None or not plan.acts):
                s.acting = False
                s.idle.set()
                return None
            entries = list(s.entries.values())
        try:
            if pending is not None:
                log.critical("guardian: robot %r lost during its step %s -> %s (%s): committing it", s.robot,
                             pending.from_state, pending.to_state, pending.event)
                self._commit(s, pending.from_state, pending.to_state, pending.event, pending.cause or P.CAUSE_GUARDIAN)
            if plan is None or plan.target is None:
                log.critical("guardian: robot %r lost while %s (%s): the machine rejects %s there (%s)", s.robot,
                             src, reason, m.process_lost, None if plan is None else plan.rejected)
                return None
            src = plan.source
            log.critical("guardian: robot %r lost while %s (%s): %s -> %s, actions %s", s.robot, src, reason,
                         m.process_lost, plan.target, ", ".join(plan.actions) or "none")
            if plan.transient:
                self._commit(s, src, plan.target, m.process_lost, P.CAUSE_GUARDIAN)
            report: DisarmReport | None = None
            for action in plan.actions:  # in the order the cell lists them
                if action == m.run_callbacks:
                    self._await_requests(s)
                    report = self._run_driving(s, entries, reason)
                elif action == m.cancel_commands:
                    # The robot's commands run in the robot's process: a dead one's died
                    # with it; a stopped one cancels them itself when it reads our notice.
                    log.info("guardian: robot %r: %s: the commands of a lost process are its own", s.robot, action)
                else:
                    log.error("guardian: robot %r: action %s of the %s cell has no meaning in the guardian",
                              s.robot, action, m.process_lost)
            gone = s.process.gone(GONE_WAIT if reason != P.Lost.HEARTBEAT else 0.0)
            self._journal("guardian", s.robot, event=m.process_lost, reason=reason, state=src, target=plan.target,
                          actions=list(plan.actions), pid=s.process.pid, process_gone=gone)
            if plan.transient:
                ok = report is not None and report.ok
                final = m.after_callbacks(plan.target, ok)
                self._commit(s, plan.target, final, m.outcome_event(ok), P.CAUSE_GUARDIAN)
            else:
                final = plan.target
                self._commit(s, src, final, m.process_lost, P.CAUSE_GUARDIAN)
            with s.lock:
                closed = s.closed
            if not closed and plan.actions:
                # The robot is alive but was stopped or starved: tell it, so its own
                # controller acts too when (if) it runs again.
                failures = [] if report is None else report.failures
                self._send(s, s.control, {"type": P.Msg.GUARDIAN_DISARM, "state": final, "reason": reason,
                                          "failures": [{"path": list(p), "kind": k, "detail": d}
                                                       for p, k, d in failures]})
            return report
        finally:
            with s.lock:
                s.acting = False
                s.idle.set()

    def _run_driving(self, s: _Session, entries: list[Entry], reason: str) -> DisarmReport | None:
        """Run the lost robot's callbacks holding its drive lock (:mod:`._claim`).

        A robot running them itself (in-process) holds it until every callback of its
        run has returned. For a robot found lost they run here once that run is over
        (or the robot died: the kernel releases the lock), waiting at most its timeout
        plus :data:`DRIVE_GRACE`; never beside it. Past that, or at once for a stopping
        guardian: a robot stopped in the middle of its run (every thread) drives
        nothing, and they run here anyway (fail safe; if it resumes, both drive); a
        live one is still driving, and they do not run here (None: the step ends
        failed, error, journaled and told).
        """
        stopping = reason == P.Lost.GUARDIAN_STOPPING
        drive = s.drive
        assert drive is not None  # a session is made with its drive lock
        within = 0.0 if stopping else s.timeout + DRIVE_GRACE

        def waiting() -> None:
            if not stopping:
                log.critical("guardian: robot %r is running its disarm callbacks itself (in-process): waiting for "
                             "that run to end (at most %.1f s) before running them here", s.robot, within)

        try:
            report = _claim.run_holding(drive, self.executor, s.robot, entries, s.timeout, within, waiting)
        except OSError as exc:  # pragma: no cover -- a drive lock that cannot be tried is a bug
            log.critical("guardian: robot %r: its drive lock cannot be used (%s): running the callbacks here anyway",
                         s.robot, exc)
            report = self.executor.run(s.robot, entries, s.timeout)
        if report is not None:
            return self._ran(s, report, reason)
        if s.process.stopped() or s.process.gone():
            # Stopped in the middle of its own run: it drives nothing now (gone: a child
            # it forked keeps the lock's description open). Fail safe: disarm from here
            # (a stopped one that resumes drives too: docs/guardian.md).
            log.critical("guardian: robot %r (pid %d) is %s in the middle of its own disarm run and holds its drive "
                         "lock: running the callbacks here anyway", s.robot, s.process.pid,
                         "gone" if s.process.gone() else "stopped")
            return self._ran(s, self.executor.run(s.robot, entries, s.timeout), reason)
        if stopping:
            log.critical("guardian: robot %r is running its disarm callbacks itself (in-process): the stopping "
                         "guardian leaves them to that run", s.robot)
            return None
        # Alive and still holding it: a callback past its timeout is still running there
        # (the lock is held until it returns). Never beside it; and a disarm must end:
        # this step ends failed (error), for an operator to look at.
        log.critical("guardian: robot %r (pid %d) is alive and still holds its drive lock after %.1f s (a callback "
                     "past its timeout is still running there): not running them beside it; the step ends failed",
                     s.robot, s.process.pid, within)
        return None

    def _await_requests(self, s: _Session) -> None:
        """Let a disarm the robot asked for (still running here when it was lost) end first,
        so that the same callbacks never run twice at once; bounded by the robot's
        timeout (each run abandons a callback past it) plus a margin."""
        deadline = time.monotonic() + s.timeout + GONE_WAIT + POLL
        with s.lock:
            while s.running and (left := deadline - time.monotonic()) > 0:
                s.ran.wait(left)
            if s.running:  # pragma: no cover -- the executor abandons a callback at the timeout, inside this bound
                log.error("guardian: robot %r: a disarm it requested is still running after %.1f s; running the "
                          "callbacks for the loss beside it", s.robot, s.timeout + GONE_WAIT + POLL)

    def _ran(self, s: _Session, report: DisarmReport, reason: str) -> DisarmReport:
        """The cell's ``run_callbacks`` has run here: logged and journaled as a guardian run."""
        if report.ok:
            log.critical("guardian: robot %r: every callback succeeded in %.4f s", s.robot, report.seconds)
        else:
            log.critical("guardian: robot %r: disarm callbacks failed: %s", s.robot, "; ".join(
                f"{'/'.join(p)}: {k} ({d})" for p, k, d in report.failures))
        self._journal("disarm_run", s.robot, runner=P.CAUSE_GUARDIAN, trigger=reason, ok=report.ok,
                      seconds=report.seconds, timeout=s.timeout,
                      results=[(r.path, r.ok, r.kind, r.detail, r.seconds) for r in report.results])
        return report

    def _commit(self, s: _Session, src: str, target: str, event: str, cause: str) -> None:
        """Commit ``target`` in the guardian's view and journal it (a self-loop changes
        nothing and records nothing, as in the robot's controller)."""
        with s.lock:
            s.state = target
        if target != src:
            self._journal("transition", s.robot, from_state=src, to_state=target, event=event, cause=cause)

    def _journal(self, kind: str, robot: str, **fields: Any) -> None:
        if self.journal is not None:
            # Only enqueues (never raises): the writer thread logs a write that fails.
            self.journal.record(kind, robot, **fields)


def _silence(s: _Session, now: float, late: bool) -> float | None:
    """When to look at watched session ``s`` again, or None: its robot is lost (act now).

    A silence is confirmed once, :data:`CATCH_UP` later, before it is acted on: the
    watch may have run while a reader had just taken the robot's words out of the
    socket and not yet into its buffer (a gap of a few bytecodes, wide under load),
    and in that wait the readers run. While words are waiting it is put off again.
    ``late``: the watch woke more than :data:`LATE_WAKE` past its deadline (this
    guardian was stopped or starved; said in the log).
    """
    deadline = s.last_beat + s.window
    if now <= deadline:
        return deadline
    waiting = _words_waiting(s)
    if waiting or s.postponed_beat != s.last_beat:
        if s.postponed_beat != s.last_beat and (waiting or late):
            log.info("guardian: robot %r: %.3f s since its last heartbeat was handled, but this guardian was late "
                     "(stopped or starved: %s), not the robot; its readers catch up first", s.robot,
                     now - s.last_beat, "its words are waiting unread" if waiting else "the watch woke late")
        s.postponed_beat = s.last_beat  # confirmed once per silence; while words wait, put off again
        return now + CATCH_UP
    return None


def _words_waiting(s: _Session) -> bool:
    """The robot said something this guardian has not handled yet: its control socket
    holds unread bytes, its reader holds a whole line, or has returned one that is not
    handled yet. Half a line does not count: a robot that stopped in the middle of one
    says nothing more, and is lost."""
    reader = s.reader
    if reader is not None and (reader.has_line() or reader.lines_out > s.lines_handled):
        return True
    try:
        readable, _, _ = select.select([s.control], [], [], 0)
    except (OSError, ValueError):
        return False  # closed: the reader reports that
    return bool(readable)


def _effective_of(state: str | None, pending: Pending | None) -> str | None:
    """Where the robot is, for the guardian: the announced step's target while one is
    pending from the reported state, else the reported state."""
    if pending is not None and pending.from_state == state:
        return pending.to_state
    return state


def _effective(s: _Session) -> str | None:
    return _effective_of(s.state, s.pending)


def _ignore_signal(signum: int, frame: Any) -> None:
    """The Python-level handler of stop signals: nothing (the wake pipe carries them)."""


def result_message(request: int, seconds: float, results: Sequence[CallbackResult]) -> dict[str, Any]:
    """The ``result`` answer, with failure details cut so that it always fits one line.

    Five callbacks failing with 100 KB reasons would otherwise make a result the wire
    refuses: the connection would drop and the robot would run every callback again.
    A detail is cut (and says so), never dropped.
    """
    limit = 60000
    while True:
        msg = {"type": P.Msg.RESULT, "id": request, "seconds": seconds,
               "results": [_result_json(r, limit) for r in results]}
        if len(P.encode_unchecked(msg)) <= RESULT_ROOM or limit <= 64:
            return msg
        limit = max(64, min(limit // 2, RESULT_ROOM // (6 * max(1, len(results)))))


def _result_json(r: CallbackResult, limit: int) -> dict[str, Any]:
    detail = r.detail if len(r.detail) <= limit else r.detail[:limit] + f"... [{len(r.detail) - limit} chars cut]"
    return {"path": list(r.path), "ok": r.ok, "kind": r.kind, "detail": detail, "seconds": r.seconds}


def main(argv: Sequence[str] | None = None) -> int:
    """``beambots guardian [--socket PATH] [--journal PATH] [--window S] [--once]``.

    Runs the guardian in the foreground until SIGTERM/SIGINT (or, with ``--once``,
    until its one robot session ended); on either signal it acts for every robot still
    live and exits 0. SIGUSR1 dumps every thread's stack to the log. Prints ``ready
    <pid>`` on stdout once it listens, then detaches stdout (so a dead robot's pipe
    cannot kill it).

    Returns:
        The exit code: 0, or 2 when it cannot start (the reason is logged).
    """
    import argparse

    p = argparse.ArgumentParser(prog="beambots guardian",
                                description="Run disarm callbacks off the robot's GIL; disarm a lost robot.")
    p.add_argument("--socket", default=None, help=f"Unix socket to listen on (default: {default_socket_path()})")
    p.add_argument("--journal", default=None, help="safety journal to write (SQLite)")
    p.add_argument("--window", type=float, default=0.5, help="default heartbeat window in seconds")
    p.add_argument("--once", action="store_true", help="serve one robot session, then exit (spawned mode)")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    p.add_argument("--machine", default=None, metavar="FILE",
                   help="a generated safety_machine.py (or the folder `beambots generate --out` wrote) whose "
                        "process_lost row decides a lost robot (default: the installed package's; for "
                        "conformance tests and spec experiments)")
    args = p.parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format=f"beambots-guardian[{os.getpid()}] %(levelname)s %(message)s")
    if not 0 < args.window <= 3600:
        log.error("guardian: --window must be in (0, 3600] seconds, got %s", args.window)
        return 2
    path = args.socket or default_socket_path()
    if args.socket is None:
        os.makedirs(os.path.dirname(path), mode=0o700, exist_ok=True)
    try:
        machine = load_machine(args.machine)
    except ValueError as exc:
        log.error("guardian: cannot start: %s", exc)
        return 2
    if args.machine is not None:
        log.warning("guardian: deciding lost robots with the machine of %s (spec sha256 %s)", args.machine,
                    machine.sha256)
    g = Guardian(path, journal_path=args.journal, window=args.window, once=args.once, machine=machine)
    # Before bind(): from the moment robots can connect, a SIGTERM stops us in order.
    g.stop_on_signals((signal.SIGTERM, signal.SIGINT))
    # `kill -USR1 <pid>` writes every thread's stack to the log (stderr): the way to see
    # what a guardian that does not stop is waiting on (tests send it before giving up).
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    try:
        g.bind()
    except (OSError, ValueError) as exc:
        log.error("guardian: cannot start: %s", exc)
        return 2
    sys.stdout.write(f"ready {os.getpid()}\n")
    sys.stdout.flush()
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.close(devnull)
    g.serve()
    return 0
