"""The safety controller: owns every robot's safety state.

Every decision comes from the generated machine (``step(state, event)``); this file
only gives the spec's actions their runtime meaning, as spec/safety.toml's header
says:

* a rejection raises ``SafetyError(code)``; a self-loop changes and publishes nothing
  (its actions still run: "topology_down in error: callbacks, stays error");
* ``run_callbacks`` with a TRANSIENT target commits the target first, runs the
  callbacks without the write lock and then fires the outcome event
  (``callbacks_ok`` / ``callbacks_failed``); with any other target the callbacks run
  under the robot's write lock and the target is committed after them;
* ``acknowledge`` records operator and reason; ``cancel_commands`` calls the router's
  ``cancel_commands()`` hook when it has one.

Concurrency (DESIGN.md "Runtime semantics"): a robot's state is a plain attribute of
its record, so reads take no lock and never wait behind a disarm; writes are
serialised by a per-robot lock, so two robots never block each other. Journal and
pub/sub are called under that lock so every reader sees transitions in order;
publishing never blocks.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

from beambots._generated.safety_machine import TRANSIENT, Event, RejectCode, SafetyState, step
from beambots.errors import DisarmFailed, SafetyError
from beambots.pubsub import DisarmCompleted, HardwareError, PubSub, Transition

from . import _shutdown
from ._executor import DisarmReport, Entry, Runner, ThreadExecutor
from ._gates import ArmGate, Blocker
from ._registry import Registry, Validator

__all__ = ["SafetyController", "CAUSES", "ROUTING_EVENTS"]

_log = logging.getLogger("beambots.safety")

CAUSES = frozenset({"api", "command", "callbacks", "topology_failure", "robot_down",
                    "shutdown", "signal", "guardian", "estop", "unclean_shutdown",
                    # the operator front ends (operator socket ``caller``)
                    "console", "mcp"})
ROUTING_EVENTS = frozenset({"arm_command_failed", "disarm_command_failed",
                            "command_failed_after_flip"})

_ARMED = SafetyState.ARMED
_DISARMED = SafetyState.DISARMED
_DISARMING = SafetyState.DISARMING
_ERROR = SafetyState.ERROR
_OUTCOME_OK = Event("callbacks_ok")
_OUTCOME_FAILED = Event("callbacks_failed")


class _Robot:
    """Per-robot record. ``state`` is read without a lock (a plain attribute)."""

    __slots__ = ("name", "state", "lock", "owner", "driver", "registry", "pubsub", "timeout", "router",
                 "runner", "journal", "causes", "acknowledged", "run_id", "run_done",
                 "last_report", "leaving", "gates")

    def __init__(self, name: str, state: SafetyState, pubsub: PubSub, timeout: float,
                 router: Any, runner: Runner, journal: Any, validator: Validator | None,
                 cause: str | None) -> None:
        self.name = name
        self.state = state
        self.lock = threading.Lock()
        self.owner: int | None = None  # thread holding `lock`
        self.driver: int | None = None  # thread waiting on a transient disarm's callbacks
        self.registry = Registry(name, validator)
        self.pubsub = pubsub
        self.timeout = timeout
        self.router = router
        self.runner = runner
        self.journal = journal
        self.causes: dict[str, str | None] = {"arm": None, "disarm": None, "state": cause}
        self.acknowledged: dict[str, Any] | None = None
        self.run_id = 0
        self.run_done = threading.Event()
        self.run_done.set()
        self.last_report: DisarmReport | None = None
        # Set (under `lock`) from the moment a transition out of armed begins (its
        # cancel_commands action) until its target is committed: the robot still reads
        # armed meanwhile, but must admit no new command (see leaving_armed()).
        self.leaving = False
        # Replaced, never mutated, so an arm reads it without a lock.
        self.gates: tuple[ArmGate, ...] = ()


_SHARED: list[ThreadExecutor] = []
_SHARED_LOCK = threading.Lock()


def _shared_executor() -> ThreadExecutor:
    with _SHARED_LOCK:
        if not _SHARED:
            _SHARED.append(ThreadExecutor())
        return _SHARED[0]


def _check_cause(cause: str) -> str:
    if cause not in CAUSES:
        raise ValueError(f"unknown cause {cause!r}; expected one of {sorted(CAUSES)}")
    return cause


def _check_timeout(timeout: object) -> float:
    if isinstance(timeout, bool) or not isinstance(timeout, int | float) or not timeout > 0:
        raise ValueError(f"disarm timeout must be a positive number of seconds, got {timeout!r}")
    return float(timeout)


class SafetyController:
    """Owns the safety state of every robot added to it.

    Args:
        clock: monotonic clock for disarm timeouts (injectable in tests).
        install_shutdown_hooks: when True, the first :meth:`add_robot` enrols this
            controller in the process-wide atexit and SIGTERM/SIGINT hooks
            (:mod:`beambots.safety._shutdown`).
        executor: the default :class:`Runner` for robots added without one; by default
            one process-wide :class:`ThreadExecutor` shared by every controller on the
            real monotonic clock (so test suites building many controllers do not
            multiply warm worker threads), or a private one on an injected clock.

    Attributes:
        executor: the in-process executor (its ``abandoned`` / ``abandoned_paths``
            count hung callbacks, of every robot that uses it).
    """

    def __init__(self, *, clock: Callable[[], float] = time.monotonic,
                 install_shutdown_hooks: bool = True, executor: Runner | None = None) -> None:
        self.clock = clock
        if executor is None:
            executor = _shared_executor() if clock is time.monotonic else ThreadExecutor(clock=clock)
        self.executor = executor
        self._install_hooks = install_shutdown_hooks
        self._records: dict[str, _Robot] = {}
        self._lock = threading.Lock()  # guards add/remove only, never a state change
        self._abandoned: list[tuple[str, tuple[str, ...]]] = []

    # -- robots -------------------------------------------------------------
    def add_robot(self, name: str, *, pubsub: PubSub | None = None, disarm_timeout: float = 5.0,
                  router: Any = None, runner: Runner | None = None, journal: Any = None,
                  initial_state: SafetyState | str = _DISARMED, initial_cause: str | None = None,
                  registration_validator: Validator | None = None) -> None:
        """Start owning robot ``name``.

        Args:
            pubsub: where transitions are published (a fresh :class:`PubSub` if None).
            disarm_timeout: default per-callback timeout (``Settings.disarm_timeout``).
            router: routing hooks of the robot runtime (see docs/safety-runtime.md).
            runner: executor for this robot (the guardian's, say); default the
                controller's :attr:`executor`.
            journal: ``journal.record(kind, robot, **fields)``, called synchronously
                before each publication.
            initial_state: state to start in (a restarted process may restore one).
            registration_validator: ``fn(path, disarm, opts)``; raising refuses a
                registration (the guardian checks importability).

        Raises:
            SafetyError: ``already_registered`` if the name is taken.
            ValueError / TypeError: bad name or arguments.
        """
        if not isinstance(name, str) or not name:
            raise TypeError(f"robot name must be a non-empty str, got {name!r}")
        timeout = _check_timeout(disarm_timeout)
        state = SafetyState(initial_state)
        if registration_validator is not None and not callable(registration_validator):
            raise TypeError(f"registration_validator must be callable, got {registration_validator!r}")
        rec = _Robot(name, state, pubsub if pubsub is not None else PubSub(clock=self.clock),
                     timeout, router, runner if runner is not None else self.executor, journal,
                     registration_validator, initial_cause)
        with self._lock:
            if name in self._records:
                raise SafetyError("already_registered",
                                  f"robot {name!r} is already added to this safety controller",
                                  robot=name)
            self._records[name] = rec
        warm = getattr(rec.runner, "warm_up", None)
        if warm is not None:
            warm()
        if self._install_hooks:
            _shutdown.enroll(self)
        _log.info("robot %r added in state %s", name, state)

    def remove_robot(self, robot: Any) -> None:
        """Forget a robot: its registry entries and state go (the robot stopped)."""
        name = self._name(robot)
        with self._lock:
            rec = self._records.pop(name, None)
        if rec is None:
            raise self._not_registered(name)
        self._forgotten(rec)
        _log.info("robot %r removed in state %s", name, rec.state)

    def _drop(self, rec: _Robot) -> None:
        """Forget ``rec`` unless the name was already taken over by a newer robot."""
        with self._lock:
            mine = self._records.get(rec.name) is rec
            if mine:
                del self._records[rec.name]
        if mine:
            self._forgotten(rec)

    @staticmethod
    def _forgotten(rec: _Robot) -> None:
        """Pair of the runner's ``warm_up`` in add_robot: the last robot drains the pool."""
        cool = getattr(rec.runner, "cool_down", None)
        if cool is not None:
            cool()

    def robots(self) -> list[str]:
        """Names of every robot this controller owns."""
        return list(self._records)

    def pubsub(self, robot: Any) -> PubSub:
        return self._rec(robot).pubsub

    def router_of(self, robot: Any) -> Any:
        """The router a robot was added with, or None if no robot of that name is here."""
        rec = self._records.get(self._name(robot))
        return None if rec is None else rec.router

    def set_router(self, robot: Any, router: Any) -> None:
        """Install (or clear with None) the robot runtime's routing hooks."""
        self._rec(robot).router = router

    def set_registration_validator(self, robot: Any, validator: Validator | None) -> None:
        if validator is not None and not callable(validator):
            raise TypeError(f"registration_validator must be callable, got {validator!r}")
        self._rec(robot).registry.validator = validator

    # -- reads: no lock, never wait ------------------------------------------
    def state(self, robot: Any) -> SafetyState:
        """The robot's :class:`SafetyState`; a plain attribute read, never blocks."""
        try:
            return self._records[robot].state
        except (KeyError, TypeError):
            return self._rec(robot).state

    def is_armed(self, robot: Any) -> bool:
        return self.state(robot) is _ARMED

    def in_error(self, robot: Any) -> bool:
        return self.state(robot) is _ERROR

    def is_disarming(self, robot: Any) -> bool:
        return self.state(robot) is _DISARMING

    def leaving_armed(self, robot: Any) -> bool:
        """True while a transition out of ``armed`` is under way but not yet committed.

        A topology failure runs every callback before committing ``error``, so the
        state still reads ``armed`` for that long; the robot runtime refuses new
        commands meanwhile (invariant no_command_while_disarming, in spirit).
        """
        return self._rec(robot).leaving

    def last_causes(self, robot: Any) -> dict[str, Any]:
        """Why the robot is where it is.

        Returns:
            ``{"arm": cause of the last entry into armed, "disarm": cause of the last
            disarm request (what ran the callbacks or left armed), "state": cause of
            the last transition, "acknowledged": {"operator", "reason", "wall"} of the
            last force_disarm or None}``.
        """
        rec = self._rec(robot)
        out: dict[str, Any] = dict(rec.causes)
        out["acknowledged"] = dict(rec.acknowledged) if rec.acknowledged else None
        return out

    def last_report(self, robot: Any) -> DisarmReport | None:
        """The robot's most recent :class:`DisarmReport` (None before the first disarm)."""
        return self._rec(robot).last_report

    def abandoned_callbacks(self) -> list[tuple[str, tuple[str, ...]]]:
        """``(robot, path)`` of every callback of THIS controller's robots whose thread
        the executor abandoned (a hung callback), oldest first."""
        return list(self._abandoned)

    def arm_blockers(self, robot: Any) -> list[str]:
        """Every reason an arm would be refused now.

        The machine's rejection code for ``arm`` in the current state, then every arm
        gate's blocker reasons, then whatever the router's optional
        ``prearm_blockers()`` reports (pre-arm checks).
        """
        rec = self._rec(robot)
        out: list[str] = []
        st = step(rec.state, Event.ARM)
        if st.reject is not None:
            out.append(st.reject)
        out.extend(b.reason for b in self._gate_blockers(rec))
        out.extend(self._prearm_blockers(rec))
        return out

    def add_arm_gate(self, robot: Any, gate: ArmGate) -> None:
        """Let ``gate`` refuse every later arm of the robot (see :class:`ArmGate`).

        Raises:
            TypeError: ``gate`` has no ``arm_blockers`` method.
            SafetyError: ``not_registered``.
        """
        if not isinstance(gate, ArmGate):
            raise TypeError(f"arm gate must implement arm_blockers() -> Sequence[Blocker], got {gate!r}")
        rec = self._rec(robot)
        with rec.lock:
            if gate not in rec.gates:
                rec.gates = (*rec.gates, gate)

    def remove_arm_gate(self, robot: Any, gate: ArmGate) -> None:
        """Stop asking ``gate`` (no error if it was not added)."""
        rec = self._rec(robot)
        with rec.lock:
            rec.gates = tuple(g for g in rec.gates if g is not gate)

    # -- registry -----------------------------------------------------------
    def register(self, robot: Any, path: tuple[str, ...], disarm: Callable[[Mapping[str, Any]], object],
                 opts: Mapping[str, Any] | None = None) -> None:
        """Register ``disarm(opts)`` for component ``path``; replaces an earlier entry.

        The entry stays when the component dies (its callback still runs) and goes
        with :meth:`remove_robot`.

        Raises:
            RegistrationError: code ``invalid_registration``: path not a non-empty
                tuple of non-empty str, disarm not callable, opts not a mapping, or
                the robot's registration validator refused.
            SafetyError: ``not_registered`` for an unknown robot.
        """
        rec = self._rec(robot)
        entry, replaced = rec.registry.add(path, disarm, opts)
        self._journal(rec, "registration", path=entry.path, replaced=replaced,
                      disarm=getattr(disarm, "__qualname__", repr(disarm)))
        _log.debug("robot %r: %s disarm callback for %s", rec.name,
                   "replaced" if replaced else "registered", "/".join(entry.path))

    def unregister(self, robot: Any, path: tuple[str, ...]) -> bool:
        """Drop the entry of ``path``; returns whether there was one."""
        rec = self._rec(robot)
        removed = rec.registry.remove(tuple(path))
        if removed:
            self._journal(rec, "deregistration", path=tuple(path))
        return removed

    def registrations(self, robot: Any) -> list[Entry]:
        """The robot's entries, in registration order."""
        return list(self._rec(robot).registry.snapshot())

    def report_error(self, robot: Any, path: tuple[str, ...], error: object) -> None:
        """Publish ``HardwareError(path, error)`` on ``("safety", "error")``; no state change.

        Escalation is the supervisor's job (reference "Hardware Error Reporting").
        """
        rec = self._rec(robot)
        if not isinstance(path, tuple) or not all(isinstance(p, str) for p in path):
            raise TypeError(f"robot {rec.name!r}: report_error path must be a tuple of str, "
                            f"got {path!r}")
        _log.warning("robot %r: hardware error at %s: %s", rec.name, "/".join(path), error)
        self._journal(rec, "hardware_error", path=path, error=repr(error))
        rec.pubsub.publish(("safety", "error"), HardwareError(path, error))

    # -- requests -----------------------------------------------------------
    def arm(self, robot: Any, *, cause: str = "api", direct: bool = False,
            timeout: float | None = None) -> None:
        """Arm the robot: through its flagged arm command if it has one, else directly.

        Args:
            direct: bypass routing (same as :meth:`flip_arm`).
            timeout: passed to ``router.route_arm(timeout)`` when routed.

        Raises:
            SafetyError: ``already_armed``, ``disarming``, ``in_error``,
                ``prearm_failed``, ``not_registered``, or whatever routing raises.
        """
        rec = self._rec(robot)
        router = rec.router
        if not direct and router is not None and getattr(router, "has_arm_command", False):
            if step(rec.state, Event.ARM).reject is None:
                self._raise_gate_blockers(rec)
            router.route_arm(timeout)
            return
        self.flip_arm(rec.name, cause=cause)

    def flip_arm(self, robot: Any, *, cause: str = "command") -> None:
        """Flip to armed directly, bypassing routing (called from the arm command).

        Raises:
            SafetyError: the machine's rejection code, or ``prearm_failed`` with the
                blockers in ``.reason``.
        """
        rec = self._rec(robot)
        _check_cause(cause)
        if step(rec.state, Event.ARM).reject is None:
            self._raise_gate_blockers(rec)
            # Pre-arm checks run outside the write lock: they call into the robot
            # layer, which must never wait on a lock we hold.
            blockers = self._prearm_blockers(rec)
            if blockers:
                raise SafetyError("prearm_failed",
                                  f"robot {rec.name!r}: cannot arm: {'; '.join(blockers)}",
                                  robot=rec.name, reason=blockers)
        self._fire(rec, Event.ARM, cause)

    def disarm(self, robot: Any, timeout: float | None = None, *, cause: str = "api",
               direct: bool = False) -> DisarmReport | None:
        """Disarm: through the flagged disarm command if any, else run every callback.

        Args:
            timeout: per-callback timeout; default the robot's ``disarm_timeout``.
            direct: bypass routing (same as :meth:`flip_disarm`).

        Returns:
            The :class:`DisarmReport` of a direct disarm; None when routed.

        Raises:
            DisarmFailed: a callback failed, raised or timed out; robot is in error.
            SafetyError: ``already_disarmed``, ``already_disarming``,
                ``already_in_error``, ``in_error`` (escalated while disarming),
                ``not_registered``, or whatever routing raises.
        """
        rec = self._rec(robot)
        router = rec.router
        if not direct and router is not None and getattr(router, "has_disarm_command", False):
            router.route_disarm(self._timeout(rec, timeout))
            return None
        return self.flip_disarm(rec.name, timeout, cause=cause)

    def flip_disarm(self, robot: Any, timeout: float | None = None, *,
                    cause: str = "command") -> DisarmReport:
        """Run the disarm directly, bypassing routing (called from the disarm command).

        Blocks until every callback returned or its timeout passed. Another request
        for the robot meanwhile is answered at once (``already_disarming``).
        """
        rec = self._rec(robot)
        _check_cause(cause)
        t = self._timeout(rec, timeout)
        report = self._fire(rec, Event.DISARM, cause, timeout=t)
        assert report is not None
        self._raise_unless(rec, report, _DISARMED)
        return report

    def force_disarm(self, robot: Any, *, operator: str | None = None, reason: str | None = None,
                     cause: str = "api") -> None:
        """Acknowledge an error: ``error`` → ``disarmed``, recording who and why.

        Raises:
            SafetyError: ``not_in_error`` unless the robot is in error.
        """
        rec = self._rec(robot)
        _check_cause(cause)
        self._fire(rec, Event.FORCE_DISARM, cause, operator=operator, reason=reason)

    def escalate(self, robot: Any, *, cause: str = "command", reason: object = None) -> SafetyState:
        """Routing: put the robot in error (idempotent in error).

        Raises:
            SafetyError: ``already_disarmed`` from disarmed.
        """
        rec = self._rec(robot)
        _check_cause(cause)
        self._fire(rec, Event.ESCALATE, cause, reason=reason)
        return rec.state

    def fire_routing(self, robot: Any, event: str, *, cause: str = "command",
                     reason: object = None) -> SafetyState:
        """Fire a routing outcome (``arm_command_failed``, ``disarm_command_failed``,
        ``command_failed_after_flip``); the robot layer keeps the policy.

        Returns:
            The state after the event.

        Raises:
            SafetyError: the spec's rejection code (``arm_command_failed`` is always a
                rejection, carrying ``reason``).
        """
        if event not in ROUTING_EVENTS:
            raise ValueError(f"unknown routing event {event!r}; expected one of "
                             f"{sorted(ROUTING_EVENTS)}")
        rec = self._rec(robot)
        _check_cause(cause)
        self._fire(rec, Event(event), cause, reason=reason)
        return rec.state

    def topology_down(self, robot: Any, reason: object = None) -> DisarmReport | None:
        """Supervision: the topology supervisor stopped (not because the robot is stopping).

        Runs every callback, then the robot is in error (spec ``topology_down``).
        Callback failures are in the returned report, not raised: the robot is in
        error either way.
        """
        rec = self._rec(robot)
        _log.critical("robot %r: topology supervisor stopped (%s); running disarm callbacks",
                      rec.name, reason)
        return self._fire(rec, Event.TOPOLOGY_DOWN, "topology_failure", reason=reason)

    def robot_down(self, robot: Any, reason: object = None) -> DisarmReport | None:
        """Supervision: the robot's root supervisor failed; disarm, error, then forget it."""
        rec = self._rec(robot)
        _log.critical("robot %r: root supervisor failed (%s); disarming and forgetting it",
                      rec.name, reason)
        try:
            return self._fire(rec, Event.ROBOT_DOWN, "robot_down", reason=reason)
        finally:
            self._drop(rec)

    def stop_robot(self, robot: Any, *, cause: str = "shutdown") -> DisarmReport | None:
        """The robot is stopping: disarm it if armed or disarming, then remove it.

        Best effort: callback failures are logged (CRITICAL) and returned, not raised.
        """
        rec = self._rec(robot)
        try:
            return self._shutdown_one(rec, _check_cause(cause))
        finally:
            self._drop(rec)

    def shutdown(self, cause: str = "shutdown") -> None:
        """Disarm every armed or disarming robot, best effort (errors are logged)."""
        _check_cause(cause)
        for rec in list(self._records.values()):
            try:
                self._shutdown_one(rec, cause)
            except Exception:
                _log.critical("robot %r: shutdown disarm failed; hardware may not be safe",
                              rec.name, exc_info=True)

    # -- internals ----------------------------------------------------------
    def _shutdown_one(self, rec: _Robot, cause: str) -> DisarmReport | None:
        me = threading.get_ident()
        if rec.owner == me or rec.driver == me:
            # A signal handler interrupted this very thread's write or disarm (Python runs
            # handlers on the main thread between bytecodes): waiting for it would wait
            # for ourselves. Callbacks are stateless and idempotent, so run them again
            # rather than risk not running them at all.
            _log.critical("robot %r: shutdown interrupted its own disarm; running callbacks "
                          "again", rec.name)
            run_id = rec.run_id
            report = self._run(rec, rec.registry.snapshot(), rec.timeout)
            if rec.owner != me:
                self._finish_run(rec, run_id, _DISARMING, report)
            return report
        if rec.state is _DISARMING:
            if not rec.run_done.wait(rec.timeout + 1.0):
                _log.critical("robot %r: disarm still running at shutdown", rec.name)
            return rec.last_report
        if rec.state is not _ARMED:
            return None
        try:
            return self._fire(rec, Event.CONTROLLER_SHUTDOWN, cause, timeout=rec.timeout)
        except SafetyError as exc:
            # Raced with another request; whatever it was, it is handling the robot.
            _log.info("robot %r: shutdown disarm not needed: %s", rec.name, exc.code)
            return None

    def _fire(self, rec: _Robot, event: Event, cause: str, *, timeout: float | None = None,
              operator: str | None = None, reason: object = None) -> DisarmReport | None:
        """Apply ``event`` per the generated machine; returns the callbacks' report."""
        me = threading.get_ident()
        with rec.lock:
            rec.owner = me
            try:
                src = rec.state
                st = step(src, event)
                if st.reject is not None:
                    raise SafetyError(
                        st.reject, f"robot {rec.name!r}: cannot {event.value} while "
                        f"{src.value} ({st.reject})", robot=rec.name, reason=reason)
                target = st.target
                assert target is not None
                if event is Event.ARM:
                    # Again under the write lock: a gate that closed while an arm
                    # command worked still stops the flip.
                    self._raise_gate_blockers(rec)
                actions = st.actions
                if "cancel_commands" in actions:
                    if src is _ARMED and target is not _ARMED:
                        rec.leaving = True  # cleared by _commit (or below, whatever happens)
                    self._cancel_commands(rec)
                if "acknowledge" in actions:
                    self._acknowledge(rec, operator, reason)
                if "run_callbacks" not in actions:
                    if target is not src:
                        self._commit(rec, src, target, event, cause, reason)
                    return None
                if target is not src and target in TRANSIENT:
                    self._commit(rec, src, target, event, cause, reason)
                    rec.run_id += 1
                    run_id = rec.run_id
                    done = rec.run_done = threading.Event()
                    entries = rec.registry.snapshot()
                else:
                    # Non-transient target: callbacks first, under the write lock, then
                    # the target ("callbacks, then error" is what every reader sees).
                    self._note_disarm_cause(rec, src, event, cause)
                    try:
                        return self._run(rec, rec.registry.snapshot(),
                                         timeout if timeout is not None else rec.timeout)
                    finally:
                        if target is not src:
                            self._commit(rec, src, target, event, cause, reason)
            finally:
                rec.leaving = False
                rec.owner = None
        # Transient target: the lock is released so reads and other requests are
        # answered at once (`already_disarming`) while the callbacks run.
        rec.driver = me
        report: DisarmReport | None = None
        try:
            report = self._run(rec, entries, timeout if timeout is not None else rec.timeout)
        finally:
            rec.driver = None
            if report is None:
                _log.critical("robot %r: disarm interrupted before its callbacks were confirmed; "
                              "treating as failed", rec.name)
            self._finish_run(rec, run_id, target, report)
            done.set()
        return report

    def _finish_run(self, rec: _Robot, run_id: int, transient: SafetyState,
                    report: DisarmReport | None) -> None:
        """Fire the outcome event of disarm run ``run_id`` (failed if no report)."""
        outcome = _OUTCOME_OK if report is not None and report.ok else _OUTCOME_FAILED
        with rec.lock:
            rec.owner = threading.get_ident()
            try:
                # Only this run's outcome may leave this disarming period; an escalation
                # or topology_down meanwhile already decided (spec: both end in error).
                if rec.run_id == run_id and rec.state is transient:
                    st = step(transient, outcome)
                    if st.reject is None and st.target is not transient:
                        assert st.target is not None
                        self._commit(rec, transient, st.target, outcome, "callbacks", None)
            finally:
                rec.owner = None

    def _run(self, rec: _Robot, entries: tuple[Entry, ...], timeout: float) -> DisarmReport:
        report = rec.runner.run(rec.name, entries, timeout)
        rec.last_report = report
        self._abandoned.extend((rec.name, p) for p in report.abandoned)
        self._journal(rec, "disarm_run", ok=report.ok, seconds=report.seconds, timeout=timeout,
                      results=[(r.path, r.ok, r.kind, r.detail, r.seconds) for r in report.results])
        if report.ok:
            _log.info("robot %r: %d disarm callbacks ok in %.4f s", rec.name, len(report.results),
                      report.seconds)
        else:
            _log.error("robot %r: disarm callbacks failed: %s", rec.name, "; ".join(
                f"{'/'.join(p)}: {k} ({d})" for p, k, d in report.failures))
        rec.pubsub.publish(("safety", "disarm"), DisarmCompleted(report))
        return report

    def _commit(self, rec: _Robot, src: SafetyState, target: SafetyState, event: Event,
                cause: str, reason: object) -> None:
        # Caller holds rec.lock. Assignment is the linearisation point readers see.
        self._note_disarm_cause(rec, src, event, cause)
        rec.state = target
        rec.leaving = False
        rec.causes["state"] = cause
        if target is _ARMED:
            rec.causes["arm"] = cause
        self._journal(rec, "transition", from_state=src.value, to_state=target.value,
                      event=event.value, cause=cause)
        if target is _ERROR:
            _log.critical("robot %r: %s -> error (%s, cause %s%s); hardware may not be safe "
                          "until an operator force-disarms", rec.name, src, event.value, cause,
                          f", {reason}" if reason is not None else "")
        else:
            _log.info("robot %r: %s -> %s (%s, cause %s)", rec.name, src, target, event.value,
                      cause)
        rec.pubsub.publish(("state_machine",), Transition(src, target, cause))

    @staticmethod
    def _note_disarm_cause(rec: _Robot, src: SafetyState, event: Event, cause: str) -> None:
        if event not in (Event.ARM, _OUTCOME_OK, _OUTCOME_FAILED, Event.FORCE_DISARM) and (
                src is _ARMED or "run_callbacks" in step(src, event).actions):
            rec.causes["disarm"] = cause

    def _acknowledge(self, rec: _Robot, operator: str | None, reason: object) -> None:
        rec.acknowledged = {"operator": operator, "reason": reason, "wall": time.time()}
        _log.warning("robot %r: error acknowledged by %s: %s", rec.name,
                     operator or "an unnamed operator", reason or "no reason given")
        self._journal(rec, "force_disarm", operator=operator, reason=reason)

    def _cancel_commands(self, rec: _Robot) -> None:
        cancel = getattr(rec.router, "cancel_commands", None)
        if cancel is None:
            return
        try:
            cancel()
        except Exception:
            # The disarm must go on whatever the command layer does.
            _log.error("robot %r: cancelling running commands failed", rec.name, exc_info=True)

    def _prearm_blockers(self, rec: _Robot) -> list[str]:
        check = getattr(rec.router, "prearm_blockers", None)
        if check is None:
            return []
        try:
            return [str(b) for b in check()]
        except Exception as exc:
            return [f"pre-arm check raised {type(exc).__name__}: {exc}"]

    @staticmethod
    def _gate_blockers(rec: _Robot) -> list[Blocker]:
        out: list[Blocker] = []
        for gate in rec.gates:
            try:
                out.extend(gate.arm_blockers())
            except Exception as exc:
                # A gate that cannot answer refuses: an arm is never granted in doubt.
                out.append(Blocker(RejectCode.PREARM_FAILED,
                                   f"arm gate {gate!r} raised {type(exc).__name__}: {exc}"))
        return out

    def _raise_gate_blockers(self, rec: _Robot) -> None:
        blockers = self._gate_blockers(rec)
        if blockers:
            first = blockers[0]
            raise SafetyError(first.code, f"robot {rec.name!r}: cannot arm: "
                              f"{'; '.join(b.reason for b in blockers)}", robot=rec.name,
                              reason=[b.reason for b in blockers])

    def _journal(self, rec: _Robot, kind: str, **fields: Any) -> None:
        if rec.journal is None:
            return
        try:
            rec.journal.record(kind, rec.name, **fields)
        except Exception:
            _log.error("robot %r: journal failed to record %s", rec.name, kind, exc_info=True)

    def _raise_unless(self, rec: _Robot, report: DisarmReport, expected: SafetyState) -> None:
        if not report.ok:
            raise DisarmFailed(report.failures, robot=rec.name)
        if rec.state is not expected and rec.state is _ERROR:
            raise SafetyError("in_error", f"robot {rec.name!r}: entered error while disarming "
                              f"(cause {rec.causes['state']})", robot=rec.name)

    def _timeout(self, rec: _Robot, timeout: float | None) -> float:
        return rec.timeout if timeout is None else _check_timeout(timeout)

    @staticmethod
    def _name(robot: Any) -> str:
        if isinstance(robot, str):
            return robot
        name = getattr(robot, "name", None)
        if not isinstance(name, str):
            raise TypeError(f"robot must be a robot name (str) or an object with a str .name, "
                            f"got {robot!r}")
        return name

    def _rec(self, robot: Any) -> _Robot:
        name = self._name(robot)
        try:
            return self._records[name]
        except KeyError:
            raise self._not_registered(name) from None

    def _not_registered(self, name: str) -> SafetyError:
        return SafetyError("not_registered",
                           f"robot {name!r} is not registered with this safety controller",
                           robot=name)
