"""The robot side's disarm runner: one request to the guardian per run, in-process when it cannot go.

:class:`GuardianRunner` is the controller's runner (and launcher) when the guardian is
on. A request goes out on a pooled :class:`_RunnerConn` holding the GIL; the answer
is read with kernel timeouts. When the guardian cannot take it (gone, not
acknowledged in time, not answered, a wire limit), the callbacks run in an
in-process :class:`~beambots.safety.ThreadExecutor` whose workers are parked in
advance; a spawned guardian that missed a deadline is killed first
(:meth:`GuardianClient._kill_unresponsive`), so only one runner drives them, and what
it had sent by then is read after the kill: an answer there is the run's, and only
what it may not have run runs in-process (:meth:`GuardianRunner._after_deadline`). A
shared guardian is not the robot's to kill: the request's claim (:mod:`._claim`)
decides who runs it, the robot or the guardian, never both.
"""

from __future__ import annotations

import ctypes
import logging
import socket
import struct
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from beambots.errors import BeambotsError, RegistrationError
from beambots.safety import CallbackResult, DisarmReport, Entry, ThreadExecutor

from . import _protocol as P
from ._claim import Claim, close_holding_gil, not_run, run_holding

if TYPE_CHECKING:
    from ._client import GuardianClient

__all__ = ["GuardianRunner", "GRACE", "FALLBACK_WARM"]

log = logging.getLogger("beambots.guardian.client")

GRACE = 1.0  # seconds past a run's timeout before the guardian counts as unresponsive
FALLBACK_WARM = 16  # in-process workers parked for a run after a lost guardian

# Sending a disarm request while HOLDING the GIL. Any Python socket call releases the
# GIL around its syscall; with CPU-bound threads waiting, getting it back costs at
# least one switch interval (5 ms) and often several, which is the delay the guardian
# exists to avoid. libc send() through ctypes.PyDLL keeps the GIL (PyDLL does not
# release it), and with MSG_DONTWAIT it cannot block: a short request fits in the
# socket buffer; anything left over goes through sock.sendall.
# The same for reading what a killed guardian left in its runner socket: libc recv()
# with MSG_DONTWAIT, so the hung-guardian path releases the GIL no more than before.
try:
    _libc = ctypes.PyDLL(None, use_errno=True)
    _libc_send: Any = _libc.send
    _libc_send.argtypes = (ctypes.c_int, ctypes.c_char_p, ctypes.c_size_t, ctypes.c_int)
    _libc_send.restype = ctypes.c_ssize_t
    _libc_recv: Any = _libc.recv
    _libc_recv.argtypes = (ctypes.c_int, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int)
    _libc_recv.restype = ctypes.c_ssize_t
except (OSError, AttributeError):  # pragma: no cover -- not glibc/musl: the plain path still works
    _libc_send = _libc_recv = None
_SEND_FLAGS = getattr(socket, "MSG_DONTWAIT", 0) | getattr(socket, "MSG_NOSIGNAL", 0)
_RECV_FLAGS = getattr(socket, "MSG_DONTWAIT", 0)
_RECV_CHUNK = 65536


def _send_holding_gil(sock: socket.socket, data: bytes) -> None:
    if _libc_send is not None:  # pragma: no branch -- None only without glibc/musl (above)
        n = _libc_send(sock.fileno(), data, len(data), _SEND_FLAGS)
        if n == len(data):
            return
        data = data[max(n, 0):]
    sock.sendall(data)


def _recv_ready(sock: socket.socket) -> bytes:
    """One read of what is in ``sock`` now, never waiting: b"" at the end of the stream
    and also when nothing is there (the caller stops reading either way)."""
    if _libc_recv is not None:  # pragma: no branch -- None only without glibc/musl (above)
        buf = ctypes.create_string_buffer(_RECV_CHUNK)
        n = _libc_recv(sock.fileno(), buf, _RECV_CHUNK, _RECV_FLAGS)
        return buf.raw[:n] if n > 0 else b""
    sock.setblocking(False)  # pragma: no cover -- the plain path, without glibc/musl
    try:  # pragma: no cover -- the plain path, without glibc/musl
        return sock.recv(_RECV_CHUNK)
    except OSError:  # pragma: no cover -- BlockingIOError: nothing there
        return b""


class Unanswered(BeambotsError, TimeoutError):
    """A disarm request missed its deadline (not accepted, or not answered, in time).

    Its connection is handed over still open: once the guardian is killed and reaped,
    what it sent before it died is still readable (:meth:`_RunnerConn.leftover`), and
    is what tells whether any callback ran there; a shared guardian's answer can still
    come there, when it took the request's claim (:meth:`_RunnerConn.answer_of_taken`).
    ``start`` is when the request was sent, ``answer_within`` how long it had to be
    answered.
    """

    def __init__(self, text: str, conn: _RunnerConn, msg: dict[str, Any], start: float,
                 answer_within: float) -> None:
        super().__init__(text)
        self.conn = conn
        self.msg = msg
        self.start = start
        self.answer_within = answer_within


class ClosedAfterAccept(BeambotsError, ConnectionError):
    """The runner connection closed between a disarm's ``accepted`` and its ``result``
    (the guardian died or was killed mid-run): its callbacks may have run there."""


def _timeval(seconds: float) -> bytes:
    seconds = max(seconds, 0.001)
    return struct.pack("ll", int(seconds), int((seconds % 1) * 1e6))


class _RunnerConn:
    """A request/response connection; used by one thread at a time (pooled).

    ``claim`` is its claim pipe, whose read end went to the guardian with the hello:
    it holds one byte whenever no disarm is outstanding (:mod:`._claim`).
    """

    def __init__(self, sock: socket.socket, claim: Claim) -> None:
        # Blocking mode with kernel timeouts (SO_RCVTIMEO): a blocking recv releases the
        # GIL once; Python's own timeout mode would poll() first and release it twice.
        sock.settimeout(None)
        self.sock = sock
        self.claim = claim
        self.reader = P.LineReader(sock)
        self.accepted = False  # the request in flight has been acknowledged (its callbacks may run)

    def send(self, msg: dict[str, Any], timeout: float, data: bytes | None = None) -> float:
        """Send ``msg`` (already encoded as ``data``, if given) holding the GIL (no switch
        interval on the way); when it was sent."""
        start = time.monotonic()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO, _timeval(timeout))
        _send_holding_gil(self.sock, P.encode(msg) if data is None else data)
        return start

    def receive(self, msg: dict[str, Any], expect: frozenset[str], timeout: float, ack_within: float | None,
                start: float) -> dict[str, Any]:
        """The answer to ``msg`` sent at ``start``, of a type in ``expect``, within ``timeout``.

        With ``ack_within``, an ``accepted`` must come first within that many seconds
        (a disarm: a guardian that does not even read the request is found long
        before the callbacks' timeout).
        """
        self.accepted = False
        if ack_within is not None:
            self._read(msg, frozenset({P.Msg.ACCEPTED}), start + ack_within, "accept")
            self.accepted = True
        return self._read(msg, expect, start + timeout, "answer")

    def leftover(self, msg: dict[str, Any]) -> tuple[bool, dict[str, Any] | None]:
        """What a guardian that is now DEAD (killed and reaped) said about the disarm ``msg``.

        Returns ``(may_have_run, result)``: the guardian sends ``accepted`` before any
        callback starts, so without it (a half line included) none ran there; with it
        and its ``result``, that result is the run's; with it and no usable result
        (killed mid-run or mid-answer, or a line that does not decode), some may have
        run, and which is unknown. Reads only what is there, never waiting: the peer
        is dead, so nothing more can come.
        """
        data = bytearray(self.reader.take_buffered())
        while len(data) <= 2 * P.MAX_LINE + 2:  # an accepted and a result at most
            chunk = _recv_ready(self.sock)
            if not chunk:
                break
            data += chunk
        accepted = self.accepted
        for line in bytes(data).split(b"\n")[:-1]:  # the part after the last newline is a half line
            try:
                reply = P.decode(line, frozenset({P.Msg.RESULT if accepted else P.Msg.ACCEPTED}))
            except P.ProtocolError:
                return True, None  # not what the guardian sends: assume the worst
            if reply.get("id") != msg["id"]:
                return True, None
            if accepted:
                return True, reply
            accepted = True
        return accepted, None

    def answer_of_taken(self, msg: dict[str, Any], deadline: float) -> dict[str, Any]:
        """The result of disarm ``msg`` past its deadline, whose claim the guardian took
        (so it runs the callbacks, and its answer may still come), by ``deadline``.

        Raises:
            TimeoutError: no result by then. ConnectionError: the connection closed.
            ProtocolError: an unusable answer.
        """
        if not self.accepted:
            self._read(msg, frozenset({P.Msg.ACCEPTED}), deadline, "accept")
            self.accepted = True
        return self._read(msg, frozenset({P.Msg.RESULT}), deadline, "answer")

    def _read(self, msg: dict[str, Any], expect: frozenset[str], deadline: float, what: str) -> dict[str, Any]:
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, _timeval(deadline - time.monotonic()))
        try:
            line = self.reader.read_line()
        except BlockingIOError:  # SO_RCVTIMEO expired
            raise TimeoutError(f"guardian did not {what} the {msg['type']} request in time") from None
        if line is None:
            if self.accepted:
                raise ClosedAfterAccept("guardian closed the connection after it accepted the request")
            raise ConnectionError("guardian closed the connection")
        reply = P.decode(line, expect)
        if reply.get("id") != msg["id"]:
            raise P.ProtocolError(f"reply for request {reply.get('id')}, expected {msg['id']}")
        return reply

    def close(self) -> None:
        # Without releasing the GIL: a timed-out connection is closed on the way to the
        # in-process run (socket.close and os.close release it; each costs a switch
        # interval or more with CPU-bound threads waiting).
        try:
            fd = self.sock.detach()
        except OSError:  # pragma: no cover -- detach() of a socket object does not fail
            fd = -1
        if fd >= 0:
            close_holding_gil(fd)
        self.claim.close()


class GuardianRunner:
    """Runner protocol (docs/internals.md): ``run(robot, entries, timeout) -> DisarmReport``.

    Runs the callbacks IN THE GUARDIAN: the calling thread sends one request and
    blocks on the answer, so it needs the robot's GIL only to send and to return. When
    the guardian is gone, does not accept the request within
    :meth:`GuardianClient.ack_within` (a spawned one is then SIGKILLed first, so that
    only one runner ever drives the callbacks) or does not answer within ``timeout +
    1 s`` (likewise; an answer it sent before it died is used), and when the run
    cannot go on the wire at all (a timeout over its cap, a request over its size),
    the run falls back to an in-process :class:`~beambots.safety.ThreadExecutor`
    (logged CRITICAL): the callbacks run either way.
    """

    def __init__(self, client: GuardianClient) -> None:
        self._client = client
        self._fallback: ThreadExecutor | None = None
        self._lock = threading.Lock()

    def warm_fallback(self) -> None:
        """Park the in-process fallback's workers now, so that a run after a lost guardian
        does not start threads on the disarm's path (four CPU-bound threads make each
        start wait for the GIL)."""
        with self._lock:
            if self._fallback is None:
                self._fallback = ThreadExecutor(warm=FALLBACK_WARM)
                self._fallback.warm_up()

    def cool_fallback(self) -> None:
        """Let the fallback's parked workers exit (the client closes)."""
        with self._lock:
            fallback, self._fallback = self._fallback, None
        if fallback is not None:
            fallback.cool_down()

    def launch(self, robot: str, entries: Sequence[Entry], timeout: float) -> _GuardianRun:
        """Send the disarm request now, on a pooled connection, and return at once.

        The controller calls this under the robot's write lock right after the state
        is assigned: nothing here logs, waits or opens a connection, and the request
        goes out holding the GIL. Whatever keeps it from going (no pooled connection,
        a wire limit, a lost guardian) is left to :meth:`_GuardianRun.wait`, which
        then takes the full :meth:`run` path (and its logging).
        """
        entries = tuple(entries)
        c = self._client
        if entries and c.healthy and c.cannot_send(timeout) is None and c._refused_by_guardian(entries) is None:
            try:
                msg = self._wire(entries, timeout)
                c._number(msg)
                data = P.encode(msg)  # every limit checked, once, before anything is sent
            except (RegistrationError, P.ProtocolError):
                return _GuardianRun(self, robot, entries, timeout)  # run() says why
            gen, proc = c._gen, c._process
            conn = c._pooled()
            if conn is not None:
                try:
                    start = conn.send(msg, timeout + GRACE, data)
                except OSError:
                    conn.close()  # the wait's run() finds out why (and whether the guardian is gone)
                else:
                    return _GuardianRun(self, robot, entries, timeout, conn, msg, gen, start, proc)
        return _GuardianRun(self, robot, entries, timeout)

    def _wire(self, entries: tuple[Entry, ...], timeout: float) -> dict[str, Any]:
        c = self._client
        wire = [{"path": list(e.path), "callback": c._ref(e), "opts": dict(e.opts)} for e in entries]
        return {"type": P.Msg.DISARM, "timeout": timeout, "entries": wire}

    def _message(self, entries: tuple[Entry, ...], timeout: float) -> dict[str, Any]:
        msg = self._wire(entries, timeout)
        P.encode({**msg, "id": 0})  # every limit checked before anything is sent
        return msg

    def run(self, robot: str, entries: Sequence[Entry], timeout: float) -> DisarmReport:
        """Run every entry's callback in the guardian, each within ``timeout`` seconds.

        Runs on the caller's thread (the controller's), which only waits.
        """
        entries = tuple(entries)
        c = self._client
        if not entries:
            return DisarmReport(robot, timeout, (), 0.0)
        why = c.cannot_send(timeout) or c._refused_by_guardian(entries)
        if why is not None:
            # A limit of the wire, or callbacks this guardian cannot import: not a fault
            # of the guardian, but this run goes in-process.
            log.critical("guardian runner: robot %r: %s; running this disarm in-process", robot, why)
        elif c.healthy:
            try:
                msg = self._message(entries, timeout)
            except (RegistrationError, P.ProtocolError) as exc:
                log.critical("guardian runner: robot %r: %s; running this disarm in-process", robot, exc)
            else:
                report = self._answer(robot, entries, timeout, c._gen, c._process, lambda: c._request(
                    msg, frozenset({P.Msg.RESULT}), timeout + GRACE, ack_within=c.ack_within(timeout)))
                if report is not None:
                    return report
        return self._in_process(robot, entries, timeout)

    def _answer(self, robot: str, entries: tuple[Entry, ...], timeout: float, gen: int,
                proc: subprocess.Popen[bytes] | None,
                reply_of: Callable[[], dict[str, Any]]) -> DisarmReport | None:
        """The report from the guardian's answer, or None (logged) when the callbacks
        must run in-process after all."""
        c = self._client
        try:
            reply = reply_of()
        except Unanswered as exc:
            try:
                return self._after_deadline(robot, entries, timeout, gen, proc, exc)
            finally:
                exc.conn.close()
        except TimeoutError as exc:
            # No request went out (a new runner connection's welcome did not come in
            # time): nothing can have run there, but a spawned guardian that sits on a
            # connection is killed all the same, before the callbacks run here.
            c._kill_unresponsive(proc, gen, f"guardian pid {c.guardian_pid}: {exc}")
            log.critical("guardian runner: robot %r: %s; running this disarm in-process", robot, exc)
        except OSError as exc:  # the connection is gone: so is the guardian
            c._lost(f"disarm request failed: {exc}", gen)
            if isinstance(exc, ClosedAfterAccept):
                self._say_may_have_run(robot, entries, str(exc))
        except P.ProtocolError as exc:  # this answer was unusable: this request failed
            log.critical("guardian runner: robot %r: the guardian's answer was refused (%s)", robot, exc)
        else:
            return self._report(robot, entries, timeout, reply)
        return None

    def _report(self, robot: str, entries: tuple[Entry, ...], timeout: float,
                reply: dict[str, Any]) -> DisarmReport | None:
        results = tuple(CallbackResult(tuple(r["path"]), r["ok"], r["kind"], r["detail"], r["seconds"])
                        for r in reply["results"])
        if len(results) == len(entries):
            return DisarmReport(robot, timeout, results, reply["seconds"])
        log.critical("guardian runner: robot %r: the guardian answered %d results for %d callbacks",
                     robot, len(results), len(entries))
        return None

    def _after_deadline(self, robot: str, entries: tuple[Entry, ...], timeout: float, gen: int,
                        proc: subprocess.Popen[bytes] | None, exc: Unanswered) -> DisarmReport | None:
        """A disarm not accepted (or answered) in time: the callbacks must not wait any longer.

        A guardian we spawned is SIGKILLed and reaped FIRST, and only then is its
        connection read: the robot's deadline is the kernel's, but acting on it needs
        the GIL, and a guardian that woke in between may have accepted the request,
        run the callbacks and answered. Its result, when it is there, is the run's
        (the callbacks ran exactly once, in the guardian); with no ``accepted`` none
        ran there and they run in-process (exactly once); with ``accepted`` and no
        result they run in-process again (at least once: the fail-safe choice for a
        disarm whose state is unknown). A shared guardian is not ours to kill:
        :meth:`_after_shared_deadline`.
        """
        c = self._client
        if proc is None:
            return self._after_shared_deadline(robot, entries, timeout, exc)
        c._kill_unresponsive(proc, gen, f"guardian pid {c.guardian_pid}: {exc}")
        may_have_run, reply = exc.conn.leftover(exc.msg)
        if reply is not None:
            report = self._report(robot, entries, timeout, reply)
            if report is not None:
                log.critical("guardian runner: robot %r: %s, but it ran the disarm and answered before it was "
                             "killed: its result stands, no callback runs in-process", robot, exc)
                return report
        if may_have_run:
            self._say_may_have_run(robot, entries, f"{exc}; it had accepted the request and was killed before it "
                                                   "answered")
        else:
            log.critical("guardian runner: robot %r: %s; it never accepted the request (no callback ran there): "
                         "running this disarm in-process", robot, exc)
        return None

    def _after_shared_deadline(self, robot: str, entries: tuple[Entry, ...], timeout: float,
                               exc: Unanswered) -> DisarmReport | None:
        """A shared guardian's disarm past its deadline: whoever takes its claim runs it.

        The robot takes the claim byte: when it gets it, the guardian never took the
        request and now never will (it drops it when it wakes), and the callbacks run
        in-process, exactly once. When the guardian has it, the guardian runs them,
        and its answer is waited for until the request's own answer deadline; with
        none by then they may still be running there, so they run nowhere else: every
        one is reported failed (``timeout``) and the robot goes to error. A connection
        that closes, or an answer that cannot be used, means the guardian's run is over
        (in part, perhaps): they run in-process again, at least once.
        """
        conn = exc.conn
        if conn.claim.take():
            log.critical("guardian runner: robot %r: %s; the shared guardian never took the request, and now cannot "
                         "(its claim is ours): running this disarm in-process", robot, exc)
            return None
        try:
            reply = conn.answer_of_taken(exc.msg, exc.start + exc.answer_within)
        except TimeoutError:
            return self._taken_unanswered(robot, entries, timeout, exc)
        except OSError as err:
            self._say_may_have_run(robot, entries, f"{exc}; the shared guardian took the request, then its "
                                                   f"connection closed ({err})")
            return None
        except P.ProtocolError as err:
            log.critical("guardian runner: robot %r: %s; the shared guardian took the request and its answer was "
                         "refused (%s): running this disarm in-process", robot, exc, err)
            return None
        report = self._report(robot, entries, timeout, reply)
        if report is not None:
            log.critical("guardian runner: robot %r: %s, but the shared guardian had taken the request and answered: "
                         "its result stands, no callback runs in-process", robot, exc)
        return report

    def _taken_unanswered(self, robot: str, entries: tuple[Entry, ...], timeout: float,
                          exc: Unanswered) -> DisarmReport:
        waited = time.monotonic() - exc.start
        detail = (f"the shared guardian pid {self._client.guardian_pid} took this disarm and did not answer within "
                  f"{exc.answer_within:g} s; it may still be running it, so it is not run in-process too")
        log.critical("guardian runner: robot %r: %s: %s run in neither process again (two runners never drive "
                     "them at once), and the robot goes to error", robot, detail,
                     ", ".join("/".join(e.path) for e in entries))
        return not_run(robot, entries, timeout, detail, waited)

    @staticmethod
    def _say_may_have_run(robot: str, entries: tuple[Entry, ...], why: str) -> None:
        log.critical("guardian runner: robot %r: %s, so %s may have run there (in part): running every one "
                     "in-process again (at least once)", robot, why, ", ".join("/".join(e.path) for e in entries))

    def _in_process(self, robot: str, entries: tuple[Entry, ...], timeout: float) -> DisarmReport:
        """Run them here, holding the robot's drive lock (:mod:`._claim`): a guardian
        running them for a robot it found lost holds it, and they never run beside that."""
        with self._lock:
            if self._fallback is None:
                self._fallback = ThreadExecutor(warm=0)
            fallback = self._fallback
        within = timeout + GRACE

        def waiting() -> None:
            log.critical("guardian runner: robot %r: the guardian is running its disarm callbacks (it found the robot "
                         "lost): waiting for that run to end (at most %.1f s) before running them here", robot,
                         within)

        start = time.monotonic()
        log.critical("guardian runner: robot %r: guardian unavailable; running %d disarm callbacks in-process (once "
                     "no other process drives them)", robot, len(entries))
        report = run_holding(self._client.drive_lock, fallback, robot, entries, timeout, within, waiting)
        if report is not None:
            return report
        waited = time.monotonic() - start
        detail = (f"the guardian (pid {self._client.guardian_pid}) has been running this robot's disarm "
                  f"callbacks for {waited:.1f} s (it found the robot lost); not run in-process too")
        log.critical("guardian runner: robot %r: %s: the robot goes to error", robot, detail)
        return not_run(robot, entries, timeout, detail, waited)


class _GuardianRun:
    """A disarm of :meth:`GuardianRunner.launch`: sent (``conn`` set) or left to :meth:`wait`."""

    def __init__(self, runner: GuardianRunner, robot: str, entries: tuple[Entry, ...], timeout: float,
                 conn: _RunnerConn | None = None, msg: dict[str, Any] | None = None, gen: int = 0,
                 start: float = 0.0, proc: subprocess.Popen[bytes] | None = None) -> None:
        self._runner, self._robot, self._entries, self._timeout = runner, robot, entries, timeout
        self._conn, self._msg, self._gen, self._start, self._proc = conn, msg, gen, start, proc

    def wait(self) -> DisarmReport:
        """The guardian's report (or, when the request did not go or was not answered,
        the in-process run's, as :meth:`GuardianRunner.run`)."""
        runner, conn, msg = self._runner, self._conn, self._msg
        if conn is None or msg is None:
            return runner.run(self._robot, self._entries, self._timeout)
        c = runner._client
        report = runner._answer(self._robot, self._entries, self._timeout, self._gen, self._proc,
                                lambda: c._receive(conn, msg, frozenset({P.Msg.RESULT}), self._timeout + GRACE,
                                                   c.ack_within(self._timeout), self._start))
        if report is not None:
            return report
        return runner._in_process(self._robot, self._entries, self._timeout)
