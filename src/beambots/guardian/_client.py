"""The robot side of the guardian: the client (connect, channel loops, loss and recovery).

Split by concern: spawning a guardian is :mod:`._spawn`, disarm runs are
:mod:`._runner`, the journal proxy is :mod:`._proxy`, the published health is
:mod:`._health`; this module holds :class:`GuardianClient` and re-exports the rest.

Everything here runs in the ROBOT process. Its job is to keep the guardian's view of
the robot exact and current:

* registrations go to the guardian synchronously (it imports the callback and answers
  before :meth:`GuardianClient.validate_registration` returns);
* transitions go synchronously too, through :attr:`GuardianClient.journal_proxy`,
  which the controller calls under the robot's write lock before it publishes: when
  ``arm()`` returns, the guardian already knows the robot is armed;
* heartbeats go from a dedicated thread every ``window / 10`` seconds; the guardian
  answers each with ``alive``, so a guardian that is killed, hung or stopped is
  noticed within :attr:`GuardianClient.lost_after` seconds.

Disarm runs (:attr:`GuardianClient.runner`) are request/response on their own
connections, so a run never waits behind heartbeats or records.

A lost guardian is never silent (docs/guardian.md "When the guardian is lost"): it is
logged, published on ``("safety", "guardian")`` as a :class:`GuardianHealth`, shown
in status, an armed robot is disarmed (cause ``guardian_lost``), arming is refused
until a guardian is back, and a recovery thread restarts (spawned) or reconnects to
(connected) the guardian and registers every callback again.
"""

from __future__ import annotations

import logging
import os
import select
import shutil
import socket
import subprocess
import threading
import time
import weakref
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from beambots._generated import RejectCode
from beambots._wire import connect_unix
from beambots.errors import DisarmFailed, RegistrationError, SafetyError
from beambots.safety import Blocker, Entry

from . import _protocol as P
from ._callbacks import callback_ref, check_opts
from ._claim import Claim, DriveLock
from ._health import HEALTH_TOPIC, GuardianHealth
from ._proxy import JournalProxy
from ._runner import FALLBACK_WARM, GRACE, GuardianRunner, Unanswered, _RunnerConn
from ._spawn import start_guardian as _start_guardian

__all__ = ["GuardianClient", "GuardianRunner", "JournalProxy", "GuardianHealth", "HEALTH_TOPIC", "ACK_SECONDS",
           "FALLBACK_WARM", "GRACE"]

log = logging.getLogger("beambots.guardian.client")

SEND_TIMEOUT = 2.0  # a control send blocked this long means the guardian is not reading
REQUEST_TIMEOUT = 10.0  # registration round trip (the guardian bounds an import at 5 s)
LOST_FLOOR = 1.0  # never declare the guardian hung on less silence than this (a loaded machine)
# A spawned guardian must acknowledge a disarm request within this many seconds, or it
# is lost at once: SIGKILLed (so it can never wake and drive the bus beside the robot),
# reaped, and the callbacks run in-process (docs/guardian.md "Acknowledgement deadline").
ACK_SECONDS = 0.05
KILL_WAIT = 2.0  # longest wait for a SIGKILLed guardian to be reaped before running in-process
RETRY_SECONDS = (0.05, 0.2, 0.5, 1.0, 2.0)  # recovery back-off, then every 2 s
# Room a disarm request needs besides its entries: type, id, timeout, brackets.
REQUEST_OVERHEAD = 128


class GuardianClient:
    """A robot's connection to its guardian. Build with :meth:`spawn` or :meth:`connect`.

    Attributes:
        robot: the robot's name.
        runner: a :class:`GuardianRunner` for ``SafetyController.add_robot(runner=...)``.
        journal_path: the journal the guardian writes (None for none).
        healthy: False while no live guardian serves the robot (callbacks then run
            in-process; arming is refused; recovery is under way).
        guardian_pid: the guardian's pid (from ``SO_PEERCRED``).
        guardian_disarms: how many times the guardian told us it disarmed on its own.
        lost_after: seconds without any word from the guardian (it answers every
            heartbeat) before it counts as hung: ``max(3 * window, 1.0)``.
        ack_timeout: how long the guardian has to acknowledge a disarm request before
            the callbacks run in-process (:data:`ACK_SECONDS`): a spawned one is killed
            first, a shared one loses the request's claim (:mod:`._claim`).
        restarts: how many times a lost guardian was restarted or reconnected.
        alive_seen: answers to heartbeats received (over every connection).
        lost_reason: why the guardian was last lost (None while it never was).
    """

    def __init__(self, robot: str, socket_path: str, *, window: float = 0.5, disarm_timeout: float = 5.0,
                 journal_path: str | None = None, process: subprocess.Popen[bytes] | None = None,
                 rundir: str | None = None, ack_timeout: float = ACK_SECONDS) -> None:
        if not isinstance(robot, str) or not P.NAME.fullmatch(robot):
            raise ValueError(f"guardian: robot name {robot!r} must match {P.NAME.pattern}")
        for name, value in (("window", window), ("disarm_timeout", disarm_timeout), ("ack_timeout", ack_timeout)):
            if P._pos(value) is not None:
                raise ValueError(f"guardian: {name} must be {P._pos(value)}, got {value!r}")
        self.robot = robot
        self.socket_path = socket_path
        self.window = float(window)
        self.disarm_timeout = float(disarm_timeout)
        self.lost_after = max(3.0 * self.window, LOST_FLOOR)
        self.ack_timeout = float(ack_timeout)
        self.journal_path = journal_path
        self._process = process
        self._rundir = rundir
        self.healthy = True
        self.guardian_disarms = 0
        self.restarts = 0
        self.alive_seen = 0
        self.lost_reason: str | None = None
        self._controller: Any = None
        self._proxy = JournalProxy(self)
        self._proxy_used = False
        self.runner = GuardianRunner(self)
        self.runner.warm_fallback()
        self._refs: dict[Any, str] = {}
        self._wire_sizes: dict[tuple[str, ...], int] = {}  # bytes each entry adds to a disarm request
        # Entries the current guardian refused when recovery registered them again: a run
        # holding one goes in-process (that guardian cannot import its callback).
        self._refused: frozenset[tuple[str, ...]] = frozenset()
        self._ids = 0
        self._ids_lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._pool: list[_RunnerConn] = []
        self._pool_lock = threading.Lock()
        self._stop = threading.Event()
        self._subscription: Any = None
        # Health: _gen numbers the connection; a thread of an older one cannot touch it.
        self._health_lock = threading.Lock()
        self._gen = 0
        self._wake_recovery = threading.Event()
        self._last_heard = time.monotonic()
        self._session = ""  # the control connection's token, from its welcome
        # Held by whichever process drives this robot's callbacks outside a request (the
        # in-process runs here, the guardian's run for a lost robot): for the client's
        # life, and never closed by close(): a guardian acting on this robot after it
        # must still find an in-process run here (the finalizer closes it with the object).
        self.drive_lock = DriveLock.create()
        weakref.finalize(self, self.drive_lock.close)
        try:
            self._connect()
        except BaseException:
            self.runner.cool_fallback()  # a client that never connected must not leave its parked workers
            raise
        self._recovery = threading.Thread(target=self._recovery_loop, name=f"beambots-guardian-recovery:{robot}",
                                          daemon=True)
        self._recovery.start()

    def _connect(self) -> None:
        """Open the control connection and start its reader and heartbeat threads."""
        self._control = self._open(P.Role.CONTROL)
        self.guardian_pid = P.peer_credentials(self._control)[0]
        self._last_heard = time.monotonic()
        gen = self._gen
        self._reader = threading.Thread(target=self._read_loop, args=(gen,),
                                        name=f"beambots-guardian-reader:{self.robot}", daemon=True)
        self._reader.start()
        self._beat = threading.Thread(target=self._heartbeat_loop, args=(gen,),
                                      name=f"beambots-guardian-heartbeat:{self.robot}", daemon=True)
        self._beat.start()

    # ---------------------------------------------------------------- building
    @classmethod
    def spawn(cls, *, robot: str, journal_path: str | None = None, window: float = 0.5,
              disarm_timeout: float = 5.0, ready_timeout: float = 30.0,
              ack_timeout: float = ACK_SECONDS) -> GuardianClient:
        """Start ``python -m beambots.guardian --once`` for this robot and connect to it.

        The socket lives in a fresh 0700 directory (``$XDG_RUNTIME_DIR`` or the temp
        dir). The guardian runs in its own session, so a terminal's Ctrl-C or a kill
        of the robot's process group does not take it down with the robot; it gets the
        robot's ``sys.path`` so it imports the same callback modules. A spawned
        guardian that is lost is killed (if still there) and spawned again.

        Raises:
            SafetyError: code ``guardian_failed`` if it did not start within
                ``ready_timeout`` (its exit status is in the message).
        """
        journal = os.path.abspath(journal_path) if journal_path else None
        proc, rundir, sock = _start_guardian(robot, journal, window, ready_timeout)
        try:
            return cls(robot, sock, window=window, disarm_timeout=disarm_timeout, journal_path=journal,
                       process=proc, rundir=rundir, ack_timeout=ack_timeout)
        except BaseException:
            proc.kill()
            proc.wait()
            shutil.rmtree(rundir, ignore_errors=True)
            raise

    @classmethod
    def connect(cls, socket_path: str, *, robot: str, window: float = 0.5, disarm_timeout: float = 5.0,
                journal_path: str | None = None, ack_timeout: float = ACK_SECONDS) -> GuardianClient:
        """Connect to a guardian already running (``beambots guardian`` under systemd, say).

        A lost connection is retried (with back-off) on the same socket.
        """
        return cls(robot, socket_path, window=window, disarm_timeout=disarm_timeout, journal_path=journal_path,
                   ack_timeout=ack_timeout)

    def _open(self, role: str, timeout: float = REQUEST_TIMEOUT, claim: Claim | None = None) -> socket.socket:
        """A connection of ``role`` to the guardian, welcomed; a runner's hello carries
        the read end of its ``claim`` pipe (armed first), a control hello the drive lock."""
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            sock.settimeout(timeout)
            connect_unix(sock, self.socket_path, time.monotonic() + timeout)
            pid, uid, _ = P.peer_credentials(sock)
            if uid != os.geteuid():
                raise PermissionError(f"guardian socket {self.socket_path} is served by uid {uid}, not us "
                                      f"({os.geteuid()}): refusing to send it our callbacks")
            if self._process is not None and pid != self._process.pid:
                raise PermissionError(f"guardian socket {self.socket_path} is served by pid {pid}, not the "
                                      f"guardian we spawned ({self._process.pid})")
            hello: dict[str, Any] = {"type": P.Msg.HELLO, "v": P.VERSION, "role": role, "robot": self.robot}
            if role == P.Role.CONTROL:
                hello.update(window=self.window, timeout=self.disarm_timeout)
            else:
                hello["session"] = self._session
            data = P.encode(hello)
            if claim is not None:
                claim.arm()
            passed = claim.read_fd if claim is not None else self.drive_lock.fd
            data = data[socket.send_fds(sock, [data], [passed]):]
            sock.sendall(data)
            reader = P.LineReader(sock)
            line = reader.read_line()
            if line is None:
                raise ConnectionError(f"guardian at {self.socket_path} refused the {role} connection "
                                      "(see its log)")
            welcome = P.decode(line, {P.Msg.WELCOME})
            if role == P.Role.CONTROL:
                self._session = str(welcome["session"])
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

        Runs on the registering thread and waits for the guardian's answer. Every
        limit of the wire is checked here, before anything is sent: this entry's
        message, and the disarm request that would carry every entry with it.

        Raises:
            RegistrationError: a lambda, local function or class, bound method,
                ``__main__`` function or partial; opts that are not JSON or nested too
                deep; a registration that would make the disarm request exceed the
                wire's limit; the guardian could not import the callback (its reason in
                the message) or did not answer.
        """
        ref = callback_ref(disarm, path=path, robot=self.robot)
        wire_opts = check_opts(opts, path=path, robot=self.robot)
        where = "/".join(path)
        size = len(P.encode_unchecked({"path": list(path), "callback": ref, "opts": wire_opts})) + 1
        total = REQUEST_OVERHEAD + size + sum(n for p, n in self._wire_sizes.items() if p != path)
        if total > P.MAX_LINE:
            raise RegistrationError(f"robot {self.robot!r}: registering {where} ({size} bytes of callback and opts) "
                                    f"would make the disarm request {total} bytes, over the guardian's "
                                    f"{P.MAX_LINE}-byte limit; register smaller opts", robot=self.robot)
        msg = {"type": P.Msg.REGISTER, "path": list(path), "callback": ref, "opts": wire_opts}
        try:
            P.encode({**msg, "id": 0})
        except P.ProtocolError as exc:
            raise RegistrationError(f"robot {self.robot!r}: registration of {where} cannot be sent to "
                                    f"the guardian: {exc}", robot=self.robot) from exc
        self._refs[disarm] = ref
        self._wire_sizes[path] = size
        self._refused = self._refused - {path}  # registered anew: refused again below, or taken
        if not self.healthy:
            # Kept here: recovery registers every controller entry with the new guardian.
            log.critical("guardian: robot %r: guardian unavailable; %s registered in-process until it is back",
                         self.robot, where)
            return
        gen = self._gen
        try:
            reply = self._request(msg, frozenset({P.Msg.REGISTERED, P.Msg.REFUSED}), REQUEST_TIMEOUT)
        except P.ProtocolError as exc:
            self._wire_sizes.pop(path, None)
            raise RegistrationError(f"robot {self.robot!r}: the guardian's answer to the registration of {where} "
                                    f"was refused: {exc}", robot=self.robot) from exc
        except OSError as exc:
            if self.healthy and gen == self._gen and time.monotonic() - self._last_heard < self.lost_after:
                # The guardian is alive (it answers heartbeats) but not this request:
                # this registration failed, the guardian is not lost.
                self._wire_sizes.pop(path, None)
                raise RegistrationError(f"robot {self.robot!r}: the guardian did not answer the registration of "
                                        f"{where}: {exc}", robot=self.robot) from exc
            self._lost(f"registration failed: {exc}", gen)
            return
        if reply["type"] == P.Msg.REFUSED:
            self._wire_sizes.pop(path, None)
            raise RegistrationError(f"robot {self.robot!r}: the guardian refused the disarm callback for "
                                    f"{where} ({ref}): {reply['reason']}", robot=self.robot)

    def ack_within(self, timeout: float) -> float:
        """How long a disarm request with this per-callback ``timeout`` waits for ``accepted``.

        :attr:`ack_timeout`, spawned or shared (the guardian acknowledges before
        validating the request, so the bound does not grow with it). A spawned one that
        misses it is killed; a shared one, which this robot cannot kill, cannot run the
        request once the robot has taken its claim (:mod:`._claim`).
        """
        return min(timeout, self.ack_timeout)

    def _kill_unresponsive(self, proc: subprocess.Popen[bytes] | None, gen: int, why: str) -> bool:
        """SIGKILL and reap the spawned guardian ``proc`` that missed a deadline; mark it lost.

        Returns once the process is gone (or after :data:`KILL_WAIT`, logged), so the
        in-process run that follows is the only runner. False for a shared guardian.
        """
        if proc is None:
            return False
        self._lost(f"killed: {why}", gen)  # first, so that the reason is this one, not the reset it causes
        if proc.poll() is None:
            try:
                pidfd: int | None = os.pidfd_open(proc.pid)
            except OSError:  # pragma: no cover -- reaped by recovery since poll(), or no pidfd (Linux < 5.3)
                pidfd = None
            proc.kill()  # SIGKILL ends a stopped (SIGSTOP) process too
            try:
                if pidfd is not None:
                    # One blocking wait (Popen.wait(timeout) polls with sleeps, and each
                    # wake-up waits for the GIL again under load).
                    select.select([pidfd], [], [], KILL_WAIT)
                    os.close(pidfd)
                proc.wait(0 if pidfd is not None else KILL_WAIT)
            except subprocess.TimeoutExpired:  # pragma: no cover -- a SIGKILLed process stuck in D state
                log.critical("guardian: robot %r: guardian pid %d was sent SIGKILL and has not exited after %.1f s "
                             "(uninterruptible sleep?); running the callbacks in-process anyway", self.robot,
                             proc.pid, KILL_WAIT)
        log.critical("guardian: robot %r: guardian pid %d killed: %s", self.robot, proc.pid, why)
        return True

    def cannot_send(self, timeout: float) -> str | None:
        """Why a disarm with this per-callback ``timeout`` cannot go to the guardian, or None."""
        if P._pos(timeout) is not None:
            return (f"timeout {timeout!r} s is beyond what the guardian accepts "
                    f"({P._pos(timeout)})")
        return None

    def _refused_by_guardian(self, entries: Sequence[Entry]) -> str | None:
        """Why a run of ``entries`` cannot go to the guardian: it refused some of them, or None."""
        refused = ["/".join(e.path) for e in entries if e.path in self._refused]
        if not refused:
            return None
        return f"the guardian refused {', '.join(refused)} when they were registered again"

    def unregister(self, path: tuple[str, ...]) -> None:
        """Tell the guardian a component's entry is gone (the journal proxy does this for
        ``SafetyController.unregister`` on its own)."""
        self._wire_sizes.pop(tuple(path), None)
        self._send({"type": P.Msg.UNREGISTER, "path": list(path)})

    def attach(self, controller: Any, robot_name: str) -> None:
        """Bind to the controller that owns the robot; send its current state.

        When :attr:`journal_proxy` was not given to the controller, transitions are
        forwarded from its pub/sub instead, which is asynchronous: a robot killed right
        after ``arm()`` may then die before the guardian learns it was armed (logged).
        """
        if robot_name != self.robot:
            raise ValueError(f"guardian client for robot {self.robot!r} attached to robot {robot_name!r}")
        self._controller = controller
        controller.add_arm_gate(robot_name, self)  # no arm without a live guardian
        self._send_state()
        if not self._proxy_used:
            log.warning("guardian: robot %r: the controller has no guardian journal proxy; forwarding transitions "
                        "asynchronously from pub/sub", self.robot)
            self._subscription = controller.pubsub(robot_name).subscribe_callback(
                ("state_machine",), self._forward_transition)
        if not self.healthy:
            self._wake_recovery.set()  # lost before we could act on it

    def _send_state(self) -> None:
        controller = self._controller
        state = controller.state(self.robot)
        self._send({"type": P.Msg.STATE, "state": str(getattr(state, "value", state)),
                    "cause": controller.last_causes(self.robot).get("state")})

    def arm_blockers(self) -> Sequence[Blocker]:
        """Arm gate: refuse while the guardian is on but none is live (fast, never blocks).

        Registered with the controller by :meth:`attach`; called on every arm.
        """
        if self.healthy:
            return ()
        return (Blocker(RejectCode.GUARDIAN_UNAVAILABLE,
                        f"guardian unavailable ({self.lost_reason}); arming is refused until it is back"),)

    def health(self) -> GuardianHealth:
        """The guardian's health now, as published on ``("safety", "guardian")``."""
        return GuardianHealth(self.robot, self.healthy, "ok" if self.healthy else str(self.lost_reason),
                              self.guardian_pid, self.restarts)

    def _forward_transition(self, msg: Any) -> None:
        t = msg.payload
        self._send({"type": P.Msg.TRANSITION, "from_state": str(getattr(t.from_state, "value", t.from_state)),
                    "to_state": str(getattr(t.to_state, "value", t.to_state)), "event": None, "cause": t.cause})

    def clean_stop(self, robot_name: str) -> None:
        """Journal a clean stop (a restart then starts ``disarmed``); call before :meth:`close`."""
        if robot_name != self.robot:
            raise ValueError(f"guardian client for robot {self.robot!r} asked to clean-stop {robot_name!r}")
        if not self._send({"type": P.Msg.CLEAN_STOP}):
            self._proxy._record_locally("clean_stop", robot_name, {})

    def close(self, timeout: float = 5.0) -> None:
        """Stop heartbeating and recovering, close the connections; wait for a spawned guardian to exit.

        Closing while the robot is armed is a lost robot to the guardian: it disarms.
        """
        if self._stop.is_set():
            return
        self._stop.set()
        self._wake_recovery.set()
        self._recovery.join(timeout)
        with self._health_lock:
            self.healthy = False  # from now on a disarm runs in-process, records go to the local journal
        if self._subscription is not None:
            self._subscription.close()
        if self._controller is not None:
            try:
                self._controller.remove_arm_gate(self.robot, self)
            except SafetyError:
                pass  # the robot was removed first: its gates went with it
        self._disconnect(timeout)
        self._proxy.close()
        self._reap(timeout)
        self.runner.cool_fallback()

    def _disconnect(self, timeout: float) -> None:
        """Close the control connection and the runner pool; join this connection's threads."""
        for sock in [self._control, *(c.sock for c in self._pool)]:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        self._beat.join(timeout)
        self._reader.join(timeout)
        self._control.close()
        with self._pool_lock:
            for c in self._pool:
                c.close()
            self._pool.clear()

    def _reap(self, timeout: float, kill: bool = False) -> None:
        """Wait for (or, with ``kill``, kill) a spawned guardian; remove its folder."""
        if self._process is not None:
            if kill and self._process.poll() is None:
                self._process.kill()  # SIGKILL also ends a stopped (SIGSTOP) process
            try:
                self._process.wait(timeout)
            except subprocess.TimeoutExpired:
                log.error("guardian %d did not exit within %.1f s of its robot's clean stop; killing it",
                          self._process.pid, timeout)
                self._process.kill()
                self._process.wait()
        if self._rundir is not None:
            shutil.rmtree(self._rundir, ignore_errors=True)
            self._rundir = None

    # ---------------------------------------------------------------- losing and recovering
    def _lost(self, why: str, gen: int | None = None) -> None:
        """The guardian of connection ``gen`` (None: the current one) is lost; say so, once."""
        with self._health_lock:
            if gen is not None and gen != self._gen:
                return  # a thread of a connection already replaced
            if not self.healthy or self._stop.is_set():
                self.healthy = False
                return
            self.healthy = False
            self.lost_reason = why
        log.critical("guardian: robot %r lost its guardian (%s): callbacks now run in-process, arming is refused "
                     "and the guardian is being %s", self.robot, why,
                     "restarted" if self._process is not None else "reconnected")
        self._wake_recovery.set()

    def _publish(self) -> None:
        ctl = self._controller  # set: the recovery loop publishes only once attached
        try:
            ctl.pubsub(self.robot).publish(HEALTH_TOPIC, self.health())
        except SafetyError:
            pass  # the robot is gone

    def _recovery_loop(self) -> None:
        """Recovery thread: on a loss, publish, disarm an armed robot, then bring a guardian back."""
        while True:
            self._wake_recovery.wait()
            if self._stop.is_set():
                return
            self._wake_recovery.clear()
            if self.healthy or self._controller is None:
                continue  # nothing lost, or not attached yet (attach() wakes us again)
            self._publish()
            if self._process is not None:
                # Before this process runs the callbacks itself: a spawned guardian that is
                # lost but alive (stopping on SIGTERM, starved) must not run them too.
                self._reap(KILL_WAIT, kill=True)
            self._disarm_for_loss()
            attempt = 0
            while not self._stop.is_set() and not self.healthy:
                try:
                    self._restore()
                except Exception as exc:  # noqa: BLE001 - any failure is retried, and logged
                    if isinstance(exc, SafetyError) and exc.code == RejectCode.NOT_REGISTERED:
                        return  # the robot is gone (stopping): nothing left to guard
                    delay = RETRY_SECONDS[min(attempt, len(RETRY_SECONDS) - 1)]
                    if attempt < len(RETRY_SECONDS) or attempt % 30 == 0:
                        log.error("guardian: robot %r: bringing the guardian back failed (%s); retrying in %.2f s",
                                  self.robot, exc, delay)
                    attempt += 1
                    self._stop.wait(delay)
            if self.healthy:
                self._publish()

    def _disarm_for_loss(self) -> None:
        """Disarm an armed robot after the loss, deciding "armed" under the robot's write lock.

        An arm whose commit re-checked this gate just before the loss (healthy then)
        assigns ``armed`` after it, under the write lock; a lock-free read of the state
        before that assignment sees ``disarmed`` and would leave the robot armed with
        no guardian. So there is no such read here: the disarm is asked for at once
        (through the robot's flagged disarm command, when it has one), and when that
        answers ``already_disarmed`` (the routed path reads the state before any lock)
        the direct disarm, the one ``Robot.emergency_disarm`` uses, decides again under
        the lock: it waits for a commit in flight and disarms, or finds the robot
        really disarmed (nothing to do).
        """
        ctl = self._controller
        cause = P.CAUSE_GUARDIAN_LOST
        try:
            try:
                ctl.disarm(self.robot, cause=cause)
            except SafetyError as exc:
                if exc.code != RejectCode.ALREADY_DISARMED:
                    raise
                ctl.flip_disarm(self.robot, cause=cause)
        except DisarmFailed as exc:
            log.critical("guardian: robot %r: the disarm after losing the guardian failed: %s", self.robot, exc)
        except SafetyError as exc:
            log.info("guardian: robot %r: no disarm after losing the guardian: %s", self.robot, exc.code)
        else:
            log.critical("guardian: robot %r: was armed without a guardian: disarmed (cause guardian_lost)",
                         self.robot)

    def _restore(self) -> None:
        """Replace the lost connection (and a spawned guardian), then re-register everything.

        Runs on the recovery thread. Raises on any failure; the caller retries.
        """
        with self._health_lock:
            self._gen += 1  # threads of the old connection can no longer mark anything lost
        self._disconnect(1.0)
        if self._process is not None:
            self._reap(2.0, kill=True)
            journal = self.journal_path
            self._process, self._rundir, self.socket_path = _start_guardian(self.robot, journal, self.window,
                                                                            30.0)
        self._connect()
        if self._stop.is_set():
            # close() ran meanwhile and did not see this connection: undo it here.
            self._disconnect(1.0)
            self._reap(2.0, kill=True)
            return
        ctl = self._controller
        refused: set[tuple[str, ...]] = set()
        for e in ctl.registrations(self.robot):
            msg = {"type": P.Msg.REGISTER, "path": list(e.path), "callback": self._ref(e),
                   "opts": check_opts(e.opts, path=e.path, robot=self.robot)}
            reply = self._request(msg, frozenset({P.Msg.REGISTERED, P.Msg.REFUSED}), REQUEST_TIMEOUT)
            if reply["type"] == P.Msg.REFUSED:
                refused.add(e.path)
                log.critical("guardian: robot %r: the new guardian refused %s: %s (disarms run in-process)",
                             self.robot, "/".join(e.path), reply["reason"])
        with self._health_lock:
            self._refused = frozenset(refused)
            self.restarts += 1
            self.healthy = True
        self._send_state()  # after healthy: _send only sends to a healthy guardian
        log.critical("guardian: robot %r: guardian %s (pid %d, %d callbacks registered again)", self.robot,
                     "restarted" if self._process is not None else "reconnected", self.guardian_pid,
                     len(ctl.registrations(self.robot)))

    # ---------------------------------------------------------------- internals
    def _ref(self, e: Entry) -> str:
        ref = self._refs.get(e.disarm)
        if ref is None:
            ref = self._refs[e.disarm] = callback_ref(e.disarm, path=e.path, robot=self.robot)
        return ref

    def _send(self, msg: dict[str, Any]) -> bool:
        if not self.healthy:
            return False
        gen = self._gen
        try:
            data = P.encode(msg)
            with self._send_lock:
                self._control.sendall(data)
            return True
        except P.ProtocolError as exc:
            log.error("guardian: robot %r: not sending %s: %s", self.robot, msg.get("type"), exc)
            return False
        except OSError as exc:
            self._lost(f"send failed: {exc}", gen)
            return False

    def _request(self, msg: dict[str, Any], expect: frozenset[str], timeout: float,
                 ack_within: float | None = None) -> dict[str, Any]:
        self._number(msg)
        conn = self._pooled()
        if conn is None:
            # A disarm cannot wait REQUEST_TIMEOUT for a stopped guardian's welcome.
            claim = Claim()
            try:
                conn = _RunnerConn(self._open(P.Role.RUNNER, min(timeout, ack_within or timeout), claim), claim)
            except BaseException:
                claim.close()
                raise
        try:
            start = conn.send(msg, timeout)
        except BaseException:
            conn.close()
            raise
        return self._receive(conn, msg, expect, timeout, ack_within, start)

    def _number(self, msg: dict[str, Any]) -> None:
        with self._ids_lock:
            self._ids += 1
            msg["id"] = self._ids

    def _pooled(self) -> _RunnerConn | None:
        """A connected runner connection from the pool (None when none is free)."""
        with self._pool_lock:
            return self._pool.pop() if self._pool else None

    def _receive(self, conn: _RunnerConn, msg: dict[str, Any], expect: frozenset[str], timeout: float,
                 ack_within: float | None, start: float) -> dict[str, Any]:
        """Read the answer to ``msg`` sent on ``conn``; the connection goes back to the pool.

        Raises:
            Unanswered: a disarm (``ack_within`` given) past its deadline; the connection
                is NOT closed: the caller kills the guardian, then reads what it left
                there, then closes it (:meth:`GuardianRunner._after_deadline`).
        """
        try:
            reply = conn.receive(msg, expect, timeout, ack_within, start)
        except TimeoutError as exc:
            if ack_within is None:
                conn.close()
                raise
            raise Unanswered(str(exc), conn, msg, start, timeout) from None
        except BaseException:
            conn.close()  # a half-read answer would confuse the next request
            raise
        if ack_within is not None:
            try:
                conn.claim.arm()  # the next disarm's claim (the guardian took this one's)
            except OSError:  # pragma: no cover -- a write of one byte to our own empty pipe does not fail
                conn.close()
                return reply
        with self._pool_lock:
            if self._stop.is_set():
                conn.close()
            else:
                self._pool.append(conn)
        return reply

    def _heartbeat_loop(self, gen: int) -> None:
        """Heartbeat thread: a short period so GIL starvation, not jitter, is what trips the window.

        Also the hang detector: the guardian answers every heartbeat, so silence longer
        than :attr:`lost_after` means it is stopped, hung or gone.
        """
        period = min(max(self.window / 10.0, 0.001), 0.1)
        proc = self._process  # this connection's guardian (started before the connection)
        seq = 0
        while not self._stop.wait(period):
            if gen != self._gen:
                return
            silent = time.monotonic() - self._last_heard
            if silent > self.lost_after and not _readable(self._control):
                # (Unread answers waiting mean this process was starved, not the guardian.)
                why = f"no answer from guardian pid {self.guardian_pid} for {silent:.1f} s (stopped or hung)"
                # A spawned one is killed at once: a run it accepted and then sat on fails
                # now (its connection closes), not at the run's timeout, and it runs in-process.
                if not self._kill_unresponsive(proc, gen, why):
                    self._lost(why, gen)
                return
            seq += 1
            if not self._send({"type": P.Msg.HEARTBEAT, "seq": seq}):
                return

    def _read_loop(self, gen: int) -> None:
        """Reader thread of the control connection: liveness answers and guardian notices."""
        reader = self._control_reader
        while not self._stop.is_set() and gen == self._gen:
            try:
                line = reader.read_line()
            except TimeoutError:
                continue
            except (OSError, P.ProtocolError) as exc:
                self._lost(f"control connection: {exc}", gen)
                return
            if line is None:
                self._lost("the guardian closed the control connection", gen)
                return
            try:
                msg = P.decode(line, P.TO_ROBOT[P.Role.CONTROL])
            except P.ProtocolError as exc:
                self._lost(f"guardian sent an invalid message: {exc}", gen)
                return
            self._last_heard = time.monotonic()
            if msg["type"] == P.Msg.ALIVE:
                self.alive_seen += 1  # only this reader writes it
            else:
                self._on_guardian_disarm(msg)

    def _on_guardian_disarm(self, msg: dict[str, Any]) -> None:
        self.guardian_disarms += 1
        log.critical("guardian: robot %r: the guardian ran every disarm callback on its own (%s) and recorded "
                     "%s; this process goes to error", self.robot, msg["reason"], msg["state"])
        ctl = self._controller
        if ctl is None:
            return
        try:
            ctl.escalate(self.robot, cause=P.CAUSE_GUARDIAN, reason=f"guardian disarmed: {msg['reason']}")
        except SafetyError as exc:
            log.info("guardian: robot %r: escalation after the guardian's disarm: %s", self.robot, exc.code)


def _readable(sock: socket.socket) -> bool:
    try:
        r, _, _ = select.select([sock], [], [], 0)
    except (OSError, ValueError):
        return False  # closed: the reader reports that
    return bool(r)
