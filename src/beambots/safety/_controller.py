"""The safety controller: owns every robot's safety state and executes the machine.

Every decision comes from the generated machine (``step(state, event)`` and the sets
and maps beside it); this file gives the spec's actions their runtime meaning, as
spec/safety.toml's header says, and nothing else:

* a rejection raises ``SafetyError(code)``; a self-loop changes and publishes nothing
  (its actions still run: "topology_down in error: callbacks, stays error");
* actions run in the order the cell lists them. ``run_callbacks`` toward a transient
  target commits the target first, runs the callbacks without the write lock and then
  fires the outcome event (``callbacks_ok`` / ``callbacks_failed``); toward any other
  target the callbacks run under the robot's write lock and the target is committed
  after them ("callbacks, then error" is what every reader sees);
* ``acknowledge`` records operator and reason; ``cancel_commands`` calls
  :meth:`RobotHooks.cancel_commands`.

How requests reach it (docs/design.md "The flow of a disarm request"): routing is
decided in :meth:`arm` / :meth:`disarm` before the machine is stepped; a routed
request runs the robot's flagged command, whose handler flips the state with
:meth:`flip_arm` / :meth:`flip_disarm`. Nothing below those entry points calls back
up into the robot except through the declared seams (:mod:`._seams`).

Concurrency: a robot's state is a plain attribute of its record, so reads take no
lock and never wait behind a disarm; writes are serialised by a per-robot lock, so two
robots never block each other. Transitions toward safety are committed before
anything is recorded, and the journal only queues them (its disk I/O is on its own
thread); an arm is written durably *before* it takes effect, outside the write lock
(docs/safety-runtime.md "Journal ordering").
"""

from __future__ import annotations

import itertools
import logging
import math
import re
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple, Protocol, runtime_checkable

from beambots._generated import (
    FAULT_STATES,
    INITIAL,
    OPERATIONAL_STATES,
    OUTCOME_EVENTS,
    ROUTING_EVENTS,
    SAFE_STATES,
    START_STATES,
    TRANSIENT_STATES,
    Action,
    Event,
    RejectCode,
    SafetyState,
    step,
)
from beambots.errors import DisarmFailed, SafetyError
from beambots.pubsub import DisarmCompleted, HardwareError, PubSub, Transition

from . import _shutdown
from ._executor import DisarmReport, Entry, Runner, ThreadExecutor, describe
from ._gates import ArmGate, Blocker
from ._registry import Registry, Validator
from ._seams import Launched, Launching, Pooled, Recorder, RobotHooks, Router, StateSync

__all__ = ["SafetyController", "CAUSES", "STATE_INDEX"]

_log = logging.getLogger("beambots.safety")

#: The causes the runtime itself records. Callers may give any ``[a-z_]+`` cause
#: (``guardian_lost``, ``fleet_estop``, ...); it is recorded as given.
CAUSES = frozenset({"api", "command", "callbacks", "topology_failure", "robot_down",
                    "shutdown", "signal", "guardian", "estop", "unclean_shutdown", "process_lost",
                    "journal_lost"})
_CAUSE = re.compile(r"[a-z][a-z_]{0,63}\Z")

#: name (of a robot of the default controller) or robot object -> its record. The
#: fast path of ``safety.state(robot)``: one dict lookup and one attribute read,
#: whether the caller holds the robot's name or the robot itself.
STATE_INDEX: dict[object, _Robot] = {}

_SETTLED = SAFE_STATES | FAULT_STATES  # a robot may be forgotten only in one of these
_ARM_IDS = itertools.count(1)


class _Robot:
    """Per-robot record. ``state`` is read without a lock (a plain attribute)."""

    __slots__ = ("name", "state", "lock", "owner", "driver", "registry", "pubsub", "timeout", "router",
                 "hooks", "runner", "recorder", "sync", "causes", "acknowledged", "run_id", "run_done",
                 "last_report", "leaving", "gates", "stopping", "stop_done", "stop_report", "arming",
                 "handle", "controller", "launch")

    def __init__(self, name: str, state: SafetyState, pubsub: PubSub, timeout: float,
                 router: Router | None, hooks: RobotHooks | None, runner: Runner,
                 recorder: Recorder | None, sync: StateSync | None, validator: Validator | None,
                 cause: str | None, handle: object, controller: SafetyController) -> None:
        self.name = name
        self.controller = controller
        self.state = state
        self.lock = threading.Lock()
        self.owner: int | None = None  # thread holding `lock`
        self.driver: int | None = None  # thread waiting on a transient disarm's callbacks
        self.registry = Registry(name, validator)
        self.pubsub = pubsub
        self.timeout = timeout
        self.router = router
        self.hooks = hooks
        self.runner = runner
        # Decided once: an isinstance against a runtime-checkable protocol costs
        # microseconds, too much on every disarm.
        self.launch = runner.launch if isinstance(runner, Launching) else None
        self.recorder = recorder
        self.sync = sync
        self.causes: dict[str, str | None] = {"arm": None, "disarm": None, "state": cause}
        self.acknowledged: dict[str, Any] | None = None
        self.run_id = 0
        self.run_done = threading.Event()
        self.run_done.set()
        self.last_report: DisarmReport | None = None
        # The target of a transition under way (set under `lock` before its first
        # action, cleared when the target is committed): the state still reads the
        # source meanwhile, but command admission already follows the target.
        self.leaving: SafetyState | None = None
        # Replaced, never mutated, so an arm reads it without a lock.
        self.gates: tuple[ArmGate, ...] = ()
        # Set under `lock` when a stop begins: from then on every arm is refused.
        self.stopping = False
        self.stop_done = threading.Event()
        self.stop_report: DisarmReport | None = None
        # An arm between its checks and its commit (its journal write in flight).
        self.arming = False
        # The object callers pass as the robot (the running Robot), indexed for reads.
        self.handle = handle


_SHARED: list[ThreadExecutor] = []
_SHARED_LOCK = threading.Lock()


def _shared_executor() -> ThreadExecutor:
    with _SHARED_LOCK:
        if not _SHARED:
            _SHARED.append(ThreadExecutor())
        return _SHARED[0]


def _check_cause(cause: object) -> str:
    if not isinstance(cause, str) or not _CAUSE.match(cause):
        raise ValueError(f"cause must be a short [a-z_]+ word (api, guardian_lost, ...), got {cause!r}")
    return cause


def _check_timeout(timeout: object) -> float:
    if isinstance(timeout, bool) or not isinstance(timeout, int | float) or not timeout > 0 \
            or math.isnan(timeout):
        raise ValueError(f"disarm timeout must be a positive number of seconds, got {timeout!r}")
    return float(timeout)



def _callback_name(disarm: object) -> str:
    """``module:qualname`` of a callback, as the journal records it (a reader must be
    able to find the code that ran: ``Servo.disarm`` alone names no file)."""
    qualname = getattr(disarm, "__qualname__", None)
    if qualname is None:
        return repr(disarm)
    module = getattr(disarm, "__module__", None)
    return f"{module}:{qualname}" if module else qualname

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
        index_names: robots of this controller are found by name in
            ``safety.state(name)``'s fast path (the process-wide default controller).

    Attributes:
        executor: the in-process executor (its ``abandoned`` / ``abandoned_paths``
            count hung callbacks, of every robot that uses it).
    """

    def __init__(self, *, clock: Callable[[], float] = time.monotonic,
                 install_shutdown_hooks: bool = True, executor: Runner | None = None,
                 index_names: bool = False) -> None:
        self.clock = clock
        if executor is None:
            executor = _shared_executor() if clock is time.monotonic else ThreadExecutor(clock=clock)
        self.executor = executor
        self._install_hooks = install_shutdown_hooks
        self._index_names = index_names
        self._records: dict[str, _Robot] = {}
        self._lock = threading.Lock()  # guards add/remove only, never a state change
        self._abandoned: list[tuple[str, tuple[str, ...]]] = []

    # -- robots -------------------------------------------------------------
    def add_robot(self, name: str, *, pubsub: PubSub | None = None, disarm_timeout: float = 5.0,
                  router: Router | None = None, hooks: RobotHooks | None = None,
                  runner: Runner | None = None, recorder: Recorder | None = None,
                  state_sync: StateSync | None = None, initial_state: SafetyState | str | None = None,
                  initial_cause: str | None = None, registration_validator: Validator | None = None,
                  handle: object = None) -> None:
        """Start owning robot ``name``.

        Args:
            pubsub: where transitions are published (a fresh :class:`PubSub` if None).
            disarm_timeout: default per-callback timeout (``Settings.disarm_timeout``).
            router: the robot's flagged arm/disarm commands (:class:`Router`).
            hooks: the robot runtime's ``cancel_commands`` and pre-arm checks.
            runner: executor for this robot (the guardian's, say); default the
                controller's :attr:`executor`.
            recorder: the journal (:class:`Recorder`).
            state_sync: the guardian's view (:class:`StateSync`).
            initial_state: state to start in, one of the spec's start states
                (``START_STATES``); default the spec's initial state. A restarted
                process passes what the journal's restart rule says.
            initial_cause: the cause recorded for ``initial_state``.
            registration_validator: ``fn(path, disarm, opts)``; raising refuses a
                registration (the guardian checks importability).
            handle: the object callers pass as the robot (the running ``Robot``), so
                ``safety.state(robot)`` finds it in one lookup.

        Raises:
            SafetyError: ``already_registered`` if the name is taken.
            ValueError: ``initial_state`` is not a start state of the spec.
            TypeError: bad name or arguments.
        """
        if not isinstance(name, str) or not name:
            raise TypeError(f"robot name must be a non-empty str, got {name!r}")
        timeout = _check_timeout(disarm_timeout)
        state = self._start_state(name, initial_state)
        if registration_validator is not None and not callable(registration_validator):
            raise TypeError(f"registration_validator must be callable, got {registration_validator!r}")
        for what, value, proto in (("router", router, Router), ("hooks", hooks, RobotHooks),
                                   ("recorder", recorder, Recorder), ("state_sync", state_sync, StateSync)):
            if value is not None and not isinstance(value, proto):
                raise TypeError(f"{what} must implement {proto.__name__}, got {value!r}")
        if initial_cause is not None:
            _check_cause(initial_cause)
        rec = _Robot(name, state, pubsub if pubsub is not None else PubSub(clock=self.clock),
                     timeout, router, hooks, runner if runner is not None else self.executor, recorder,
                     state_sync, registration_validator, initial_cause, handle, self)
        with self._lock:
            if name in self._records:
                raise SafetyError(RejectCode.ALREADY_REGISTERED,
                                  f"robot {name!r} is already added to this safety controller",
                                  robot=name)
            self._records[name] = rec
            if self._index_names:
                STATE_INDEX[name] = rec
            if handle is not None:
                STATE_INDEX[handle] = rec
        if isinstance(rec.runner, Pooled):
            rec.runner.warm_up()
        if self._install_hooks:
            _shutdown.enroll(self)
        _log.info("robot %r added in state %s", name, state)

    @staticmethod
    def _start_state(name: str, initial_state: SafetyState | str | None) -> SafetyState:
        if initial_state is None:
            return INITIAL
        try:
            state = SafetyState(initial_state)
        except ValueError:
            raise ValueError(f"robot {name!r}: unknown initial state {initial_state!r} "
                             f"(start states: {', '.join(sorted(START_STATES))})") from None
        if state not in START_STATES:
            raise ValueError(f"robot {name!r}: cannot start in {state.value!r}; a robot starts in one of "
                             f"{', '.join(sorted(START_STATES))} (spec: start = true)")
        return state

    def remove_robot(self, robot: Any) -> None:
        """Forget a robot that is safe or in a fault state: its registry entries and state go.

        Raises:
            SafetyError: ``not_registered``; ``robot_live`` when the robot is armed or
                disarming (stop it with :meth:`stop_robot`, which disarms first).
        """
        name = self._name(robot)
        rec = self._records.get(name)
        if rec is None:
            raise self._not_registered(name)
        with rec.lock:
            if rec.state not in _SETTLED or rec.leaving is not None:
                raise SafetyError(RejectCode.ROBOT_LIVE, f"robot {name!r} is {rec.state.value}: it cannot "
                                  "be forgotten until it is safe (stop_robot disarms it first)", robot=name)
            self._drop(rec)
        _log.info("robot %r removed in state %s", name, rec.state)

    def _drop(self, rec: _Robot) -> None:
        """Forget ``rec`` unless the name was already taken over by a newer robot."""
        with self._lock:
            mine = self._records.get(rec.name) is rec
            if mine:
                del self._records[rec.name]
                for key in (rec.name, rec.handle):
                    if STATE_INDEX.get(key) is rec:
                        del STATE_INDEX[key]
        if mine:
            # Pair of the runner's warm_up in add_robot: the last robot drains the pool.
            if isinstance(rec.runner, Pooled):
                rec.runner.cool_down()

    def robots(self) -> list[str]:
        """Names of every robot this controller owns."""
        return list(self._records)

    def pubsub(self, robot: Any) -> PubSub:
        return self._rec(robot).pubsub

    def router_of(self, robot: Any) -> Router | None:
        """The router a robot was added with, or None if no robot of that name is here."""
        rec = self._records.get(self._name(robot))
        return None if rec is None else rec.router

    def owns(self, robot: Any, handle: object) -> bool:
        """Whether the robot of that name is here and was added with ``handle``."""
        rec = self._records.get(self._name(robot))
        return rec is not None and rec.handle is handle

    def set_router(self, robot: Any, router: Router | None, hooks: RobotHooks | None = None) -> None:
        """Install (or clear with None) the robot runtime's routing and action hooks."""
        rec = self._rec(robot)
        if router is not None and not isinstance(router, Router):
            raise TypeError(f"router must implement Router, got {router!r}")
        if hooks is not None and not isinstance(hooks, RobotHooks):
            raise TypeError(f"hooks must implement RobotHooks, got {hooks!r}")
        rec.router, rec.hooks = router, hooks

    def set_registration_validator(self, robot: Any, validator: Validator | None) -> None:
        """Install (or clear with None) the robot's registration validator."""
        self._rec(robot).registry.validator = validator

    # -- reads (no lock) ----------------------------------------------------
    def state(self, robot: Any) -> SafetyState:
        """The robot's safety state: a dict lookup and an attribute read, no lock.

        Raises:
            SafetyError: ``not_registered``.
        """
        try:
            return self._records[robot].state
        except (KeyError, TypeError):
            return self._rec(robot).state

    def is_armed(self, robot: Any) -> bool:
        return self.state(robot) in OPERATIONAL_STATES

    def in_error(self, robot: Any) -> bool:
        return self.state(robot) in FAULT_STATES

    def is_disarming(self, robot: Any) -> bool:
        return self.state(robot) in TRANSIENT_STATES

    def admission_state(self, robot: Any) -> SafetyState:
        """The state command admission follows: the target of a transition under way
        (a topology failure runs every callback before committing ``error``, so the
        state still reads ``armed`` that long), else the state."""
        rec = self._rec(robot)
        leaving = rec.leaving  # read before the state: set before the first action runs
        return leaving if leaving is not None else rec.state

    def leaving_armed(self, robot: Any) -> bool:
        """True while a transition out of an operational state is under way and not yet
        committed (the state still reads ``armed``; admission already follows the
        target, see :meth:`admission_state`)."""
        rec = self._rec(robot)
        leaving = rec.leaving
        return leaving is not None and leaving not in OPERATIONAL_STATES and rec.state in OPERATIONAL_STATES

    def is_stopping(self, robot: Any) -> bool:
        """Whether a stop of the robot has begun (every arm is then refused)."""
        return self._rec(robot).stopping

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

        ``stopping`` while a stop is under way, the machine's rejection code for
        ``arm`` in the current state, every arm gate's blocker reasons, then the
        robot's pre-arm checks.
        """
        rec = self._rec(robot)
        out: list[str] = []
        if rec.stopping:
            out.append(RejectCode.STOPPING.value)
        st = step(rec.state, Event.ARM)
        if st.reject is not None:
            out.append(st.reject.value)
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
        self._tell(rec, "registration", path=entry.path, replaced=replaced, disarm=_callback_name(disarm))
        _log.debug("robot %r: %s disarm callback for %s", rec.name,
                   "replaced" if replaced else "registered", "/".join(entry.path))

    def unregister(self, robot: Any, path: tuple[str, ...]) -> bool:
        """Drop the entry of ``path``; returns whether there was one."""
        rec = self._rec(robot)
        removed = rec.registry.remove(tuple(path))
        if removed:
            self._tell(rec, "deregistration", path=tuple(path))
        return removed

    def registrations(self, robot: Any) -> list[Entry]:
        """The robot's entries, in registration order."""
        return list(self._rec(robot).registry.snapshot())

    def report_error(self, robot: Any, path: tuple[str, ...], error: object) -> None:
        """Publish ``HardwareError(path, error)`` on ``("safety", "error")``; no state change.

        Escalation is the supervisor's job (docs/concepts.md "Hardware errors").
        """
        rec = self._rec(robot)
        if not isinstance(path, tuple) or not all(isinstance(p, str) for p in path):
            raise TypeError(f"robot {rec.name!r}: report_error path must be a tuple of str, "
                            f"got {path!r}")
        text = describe(error, repr)  # the caller's object: its __repr__ may raise
        _log.warning("robot %r: hardware error at %s: %s", rec.name, "/".join(path), text)
        self._tell(rec, "hardware_error", path=path, error=text)
        rec.pubsub.publish(("safety", "error"), HardwareError(path, error))

    def record(self, robot: Any, kind: str, **fields: Any) -> None:
        """Journal (and tell the guardian) a record of the robot runtime's own
        (``motion_refused``, ...); never blocks, never raises for a journal fault."""
        self._tell(self._rec(robot), kind, **fields)

    # -- requests -----------------------------------------------------------
    def arm(self, robot: Any, *, cause: str = "api", direct: bool = False,
            timeout: float | None = None) -> None:
        """Arm the robot: through its flagged arm command if it has one, else directly.

        Args:
            cause: recorded with the transition (also when routed).
            direct: bypass routing (same as :meth:`flip_arm`).
            timeout: how long a routed arm waits for its command.

        Raises:
            SafetyError: ``stopping``, ``already_armed``, ``disarming``, ``in_error``,
                ``busy``, a gate's code, ``prearm_failed``, ``journal_unavailable``,
                ``not_registered``, or what routing raises (``arm_command_failed``).
        """
        rec = self._rec(robot)
        _check_cause(cause)
        router = rec.router
        if not direct and router is not None and router.routes_arm:
            # The checks that need no command refuse at once, before one runs.
            self._check_arm(rec, reserve=False)
            router.route_arm(timeout, cause)
            return
        self._arm(rec, cause)

    def flip_arm(self, robot: Any, *, cause: str = "command") -> None:
        """Flip to armed directly, bypassing routing (called from the arm command).

        Raises:
            SafetyError: as :meth:`arm` (direct).
        """
        rec = self._rec(robot)
        self._arm(rec, _check_cause(cause))

    def disarm(self, robot: Any, timeout: float | None = None, *, cause: str = "api",
               direct: bool = False) -> DisarmReport:
        """Disarm: through the flagged disarm command if any, else run every callback.

        Args:
            timeout: per-callback timeout; default the robot's ``disarm_timeout``.
            cause: recorded with the transitions (also when routed).
            direct: bypass routing (same as :meth:`flip_disarm`).

        Returns:
            The :class:`DisarmReport` of the disarm that ran (routed or not).

        Raises:
            DisarmFailed: a callback failed, raised or timed out; robot is in error.
            SafetyError: ``already_disarmed``, ``already_disarming``,
                ``already_in_error``, ``in_error`` (escalated while disarming),
                ``stopping``, ``not_registered``, or what routing raises.
        """
        rec = self._rec(robot)
        _check_cause(cause)
        t = self._timeout(rec, timeout)
        router = rec.router
        if not direct and router is not None and router.routes_disarm:
            return router.route_disarm(t, cause)
        return self._disarm(rec, t, cause)

    def flip_disarm(self, robot: Any, timeout: float | None = None, *,
                    cause: str = "command") -> DisarmReport:
        """Run the disarm directly, bypassing routing (called from the disarm command).

        Blocks until every callback returned or its timeout passed. Another request
        for the robot meanwhile is answered at once (``already_disarming``).
        """
        rec = self._rec(robot)
        return self._disarm(rec, self._timeout(rec, timeout), _check_cause(cause))

    def force_disarm(self, robot: Any, *, operator: str | None = None, reason: str | None = None,
                     cause: str = "api") -> None:
        """Acknowledge an error: ``error`` → ``disarmed``, recording who and why.

        Raises:
            SafetyError: ``not_in_error`` unless the robot is in error.
        """
        rec = self._rec(robot)
        self._fire(rec, Event.FORCE_DISARM, _check_cause(cause), operator=operator, reason=reason)

    def escalate(self, robot: Any, *, cause: str = "command", reason: object = None) -> SafetyState:
        """Routing: put the robot in error (idempotent in error).

        Raises:
            SafetyError: ``already_disarmed`` from disarmed.
        """
        return self.fire(robot, Event.ESCALATE, cause=cause, reason=reason)

    def fire_routing(self, robot: Any, event: str, *, cause: str = "command",
                     reason: object = None) -> SafetyState:
        """Fire a routing event (``arm_command_failed``, ``disarm_command_failed``,
        ``command_failed_after_flip``, ``escalate``); the robot layer keeps the policy.

        Returns:
            The state after the event.

        Raises:
            ValueError: not a routing event of the spec.
            SafetyError: the spec's rejection code (``arm_command_failed`` is always a
                rejection, carrying ``reason``).
        """
        try:
            ev = Event(event)
        except ValueError:
            ev = None
        if ev not in ROUTING_EVENTS:
            raise ValueError(f"unknown routing event {event!r}; expected one of "
                             f"{sorted(e.value for e in ROUTING_EVENTS)}")
        return self.fire(robot, ev, cause=cause, reason=reason)

    def fire(self, robot: Any, event: Event | str, *, cause: str, reason: object = None,
             timeout: float | None = None, operator: str | None = None) -> SafetyState:
        """Apply one event of the spec to the robot, exactly as the table says.

        The entry point for supervision and routing events (``process_lost``,
        ``topology_down``, ``escalate``...); requests have their own methods, which
        this delegates to for ``arm``. Outcome events come only from the disarm run
        that is under way: firing one while the robot is in a transient state raises.

        Returns:
            The state after the event (after the outcome of any disarm it started).

        Raises:
            SafetyError: the spec's rejection code for the pair.
            ValueError: unknown event or cause, or an outcome event during a run.
        """
        rec = self._rec(robot)
        ev = Event(event)
        _check_cause(cause)
        if ev is Event.ARM:
            self._arm(rec, cause)
            return rec.state
        if ev in OUTCOME_EVENTS and rec.state in TRANSIENT_STATES:
            raise ValueError(f"robot {rec.name!r}: {ev.value} comes from the disarm run under way, "
                             "not from a caller")
        t = self._timeout(rec, timeout)
        self._fire(rec, ev, cause, timeout=t, operator=operator, reason=reason)
        return rec.state

    def topology_down(self, robot: Any, reason: object = None) -> DisarmReport | None:
        """Supervision: the topology supervisor stopped (not because the robot is stopping).

        Applies the spec's ``topology_down`` row. Callback failures are in the returned
        report, not raised.
        """
        rec = self._rec(robot)
        _log.critical("robot %r: topology supervisor stopped (%s); spec event topology_down",
                      rec.name, reason)
        return self._fire(rec, Event.TOPOLOGY_DOWN, "topology_failure", reason=reason)

    def robot_down(self, robot: Any, reason: object = None) -> DisarmReport | None:
        """Supervision: the robot's root supervisor failed; the spec's ``robot_down`` row,
        then the robot is forgotten once it is safe or in a fault state."""
        rec = self._rec(robot)
        _log.critical("robot %r: root supervisor failed (%s); spec event robot_down", rec.name, reason)
        try:
            return self._fire(rec, Event.ROBOT_DOWN, "robot_down", reason=reason)
        finally:
            self._forget_if_settled(rec, "robot_down")

    def stop_robot(self, robot: Any, *, cause: str = "shutdown") -> DisarmReport | None:
        """The robot is stopping: refuse every arm from now, apply the spec's
        ``controller_shutdown`` row, then forget the robot if that left it safe or in a
        fault state (otherwise it stays registered, and that is logged and journaled).

        Best effort: callback failures are logged (CRITICAL) and returned, not raised.
        """
        rec = self._rec(robot)
        _check_cause(cause)
        if rec.owner == threading.get_ident():
            # A signal handler on the thread that holds the write lock (see
            # _shutdown_one): taking the lock would wait for ourselves.
            rec.stopping = True
        else:
            with rec.lock:
                rec.stopping = True  # before anything else: no arm may slip in after the disarm
        try:
            report = self._shutdown_one(rec, cause)
            rec.stop_report = report
            return report
        finally:
            rec.stop_done.set()
            self._forget_if_settled(rec, "stop")

    def await_stop(self, robot: Any, timeout: float | None = None) -> DisarmReport:
        """Wait for the stop under way and return the report of its disarm.

        A routed disarm that meets a stopping robot joins the stop's own disarm rather
        than fail for want of command supervision.

        Raises:
            SafetyError: ``stopping`` when the stop ran no disarm (there was nothing to
                disarm) or did not finish within ``timeout``; ``not_registered``.
            DisarmFailed: the stop's disarm failed.
        """
        rec = self._rec(robot)
        if not rec.stop_done.wait(timeout):
            raise SafetyError(RejectCode.STOPPING, f"robot {rec.name!r} is stopping; its disarm did not end "
                              f"within {timeout} s", robot=rec.name)
        report = rec.stop_report
        if report is None:
            raise SafetyError(RejectCode.STOPPING, f"robot {rec.name!r} is stopping; the stop had nothing "
                              "to disarm", robot=rec.name)
        if not report.ok:
            raise DisarmFailed(report.failures, robot=rec.name)
        return report

    def shutdown(self, cause: str = "shutdown") -> None:
        """Apply ``controller_shutdown`` to every robot, best effort (errors are logged)."""
        _check_cause(cause)
        for rec in list(self._records.values()):
            try:
                self._shutdown_one(rec, cause)
            except Exception:
                _log.critical("robot %r: shutdown disarm failed; hardware may not be safe",
                              rec.name, exc_info=True)

    # -- internals: shutdown --------------------------------------------------
    def _shutdown_one(self, rec: _Robot, cause: str) -> DisarmReport | None:
        me = threading.get_ident()
        if rec.owner == me or rec.driver == me:
            # Not a table lookup (docs/design.md "Decisions outside the table"): a
            # signal handler interrupted this very thread's write or disarm (Python runs
            # handlers on the main thread between bytecodes), so waiting for it would
            # wait for ourselves. Callbacks are stateless and idempotent: run them
            # again rather than risk not running them at all.
            _log.critical("robot %r: shutdown interrupted its own disarm; running callbacks "
                          "again", rec.name)
            run_id = rec.run_id
            report = self._run(rec, rec.registry.snapshot(), rec.timeout)
            if rec.owner != me and rec.state in TRANSIENT_STATES:
                self._finish_run(rec, run_id, rec.state, report)
            return report
        waited = False
        if rec.state in TRANSIENT_STATES:
            # A transient state is left only by its run's outcome: wait for it.
            waited = True
            if not rec.run_done.wait(rec.timeout + 1.0):
                _log.critical("robot %r: disarm still running at shutdown", rec.name)
        if step(rec.state, Event.CONTROLLER_SHUTDOWN).reject is not None:
            return rec.last_report if waited else None
        try:
            return self._fire(rec, Event.CONTROLLER_SHUTDOWN, cause, timeout=rec.timeout)
        except SafetyError as exc:
            # Raced with another request; whatever it was, it is handling the robot.
            _log.info("robot %r: shutdown disarm not needed: %s", rec.name, exc.code)
            if rec.state in TRANSIENT_STATES:
                rec.run_done.wait(rec.timeout + 1.0)
                return rec.last_report
            return None

    def _forget_if_settled(self, rec: _Robot, what: str) -> None:
        # A robot is forgotten only in a safe or fault state: forgetting a live one
        # would leave nothing that remembers its hardware may move.
        if rec.state in TRANSIENT_STATES:
            rec.run_done.wait(rec.timeout + 1.0)
        if rec.state in _SETTLED:
            self._drop(rec)
            return
        _log.critical("robot %r: %s left it %s; it stays registered (hardware may be live)", rec.name, what,
                      rec.state.value)
        self._tell(rec, "stop_failed", state=rec.state.value, stage=what)

    # -- internals: the machine -------------------------------------------------
    def _check_arm(self, rec: _Robot, *, reserve: bool) -> None:
        """Refuse an arm now if anything says no; with ``reserve``, mark it in flight.

        Called under ``rec.lock`` when ``reserve`` (and at the commit), else lock-free
        for an early answer before routing.
        """
        if rec.stopping:
            raise SafetyError(RejectCode.STOPPING, f"robot {rec.name!r} is stopping: arm refused",
                              robot=rec.name)
        st = step(rec.state, Event.ARM)
        if st.reject is not None:
            raise SafetyError(st.reject, f"robot {rec.name!r}: cannot arm while {rec.state.value} "
                              f"({st.reject.value})", robot=rec.name)
        if reserve and rec.arming:
            raise SafetyError(RejectCode.BUSY, f"robot {rec.name!r}: another arm is in flight",
                              robot=rec.name)
        self._raise_gate_blockers(rec)

    def _arm(self, rec: _Robot, cause: str) -> None:
        """An arm toward ``armed``: checked, journaled durably, then committed.

        1. under the write lock: stopping, the machine, another arm in flight, the
           gates; the arm is then marked in flight;
        2. outside it: the pre-arm checks, then the durable journal record (a disk or
           another process's lock may make it wait; no disarm waits with it);
        3. under the write lock again: every check once more, then the commit.
        """
        with rec.lock:
            self._check_arm(rec, reserve=True)
            rec.arming = True
        arm_id = next(_ARM_IDS)
        journaled = False
        try:
            blockers = self._prearm_blockers(rec)
            if blockers:
                raise SafetyError(RejectCode.PREARM_FAILED,
                                  f"robot {rec.name!r}: cannot arm: {'; '.join(blockers)}",
                                  robot=rec.name, reason=blockers)
            src = rec.state
            if rec.recorder is not None:
                # From here the record may land even if the call fails (a write that
                # timed out still commits later), so a refusal is recorded as well.
                journaled = True
                try:
                    rec.recorder.record_durably("arming", rec.name, from_state=src, cause=cause, arm_id=arm_id)
                except Exception as exc:
                    _log.error("robot %r: arm refused: the journal could not record it: %s", rec.name, exc)
                    raise SafetyError(RejectCode.JOURNAL_UNAVAILABLE,
                                      f"robot {rec.name!r}: arm refused: the journal could not record it "
                                      f"durably ({type(exc).__name__}: {exc})", robot=rec.name,
                                      reason=exc) from exc
            with rec.lock:
                rec.owner = threading.get_ident()
                try:
                    self._check_arm(rec, reserve=False)
                    self._apply(rec, Event.ARM, cause)
                finally:
                    rec.owner = None
        except BaseException:
            if journaled:
                # The arm recorded above never took effect: say so, or a restart would
                # take the robot for one that died armed.
                self._record(rec, "arm_withdrawn", arm_id=arm_id, state=rec.state.value)
            raise
        finally:
            rec.arming = False

    def _disarm(self, rec: _Robot, timeout: float, cause: str) -> DisarmReport:
        report = self._fire(rec, Event.DISARM, cause, timeout=timeout)
        if report is None:  # a spec where disarm runs no callback: nothing to report on
            report = DisarmReport(rec.name, timeout, (), 0.0)
        if not report.ok:
            raise DisarmFailed(report.failures, robot=rec.name)
        if rec.state in FAULT_STATES:
            # Every callback succeeded, but an escalation meanwhile decided.
            raise SafetyError(RejectCode.IN_ERROR, f"robot {rec.name!r}: entered error while disarming "
                              f"(cause {rec.causes['state']})", robot=rec.name)
        return report

    def _fire(self, rec: _Robot, event: Event, cause: str, *, timeout: float | None = None,
              operator: str | None = None, reason: object = None) -> DisarmReport | None:
        """Apply ``event``: its actions under the write lock, a transient run after it.

        Returns:
            The callbacks' report when the cell ran them, else None.
        """
        with rec.lock:
            rec.owner = threading.get_ident()
            try:
                applied = self._apply(rec, event, cause, timeout=timeout, operator=operator, reason=reason)
            finally:
                rec.owner = None
        if applied.run is None:
            return applied.report
        return self._drive(rec, applied.run)

    def _apply(self, rec: _Robot, event: Event, cause: str, *, timeout: float | None = None,
               operator: str | None = None, reason: object = None) -> _Applied:
        """One step of the machine; caller holds ``rec.lock``.

        The cell's actions run in the order it lists them. A ``run_callbacks`` toward a
        transient target commits the target and stops there: the callbacks (and any
        action listed after them) run once the lock is released (:meth:`_drive`).
        """
        src = rec.state
        st = step(src, event)
        if st.reject is not None:
            raise SafetyError(st.reject, f"robot {rec.name!r}: cannot {event.value} while {src.value} "
                              f"({st.reject.value})", robot=rec.name, reason=reason)
        target = st.target
        assert target is not None
        moving = target is not src
        if moving:
            rec.leaving = target  # admission follows the target from the first action on
        report: DisarmReport | None = None
        t = timeout if timeout is not None else rec.timeout
        try:
            actions = list(st.actions)
            while actions:
                action = actions.pop(0)
                if action is Action.RUN_CALLBACKS and moving and target in TRANSIENT_STATES:
                    return _Applied(None, self._begin_run(rec, src, target, event, cause, t, tuple(actions),
                                                          operator, reason))
                report = self._act(rec, action, src, event, cause, t, operator, reason) or report
        finally:
            # Whatever an action did (a callback raising included), the cell's target is
            # committed: "callbacks, then error" must end in error.
            if moving and rec.state is src:
                self._commit(rec, src, target, event, cause, reason)
            rec.leaving = None
        return _Applied(report, None)

    def _begin_run(self, rec: _Robot, src: SafetyState, target: SafetyState, event: Event, cause: str,
                   timeout: float, after: tuple[Action, ...], operator: str | None, reason: object) -> _Run:
        """Commit the transient ``target`` and start its callbacks; caller holds ``rec.lock``.

        With a :class:`Launching` runner the request leaves first (docs/design.md "The
        flow of a disarm request"): the run's id and done-event are set, the state is
        assigned (the point every reader sees), the callbacks are launched, and only
        then are the guardian's view, the journal, the log and the subscribers told.
        Nothing before the launch blocks, logs or releases the GIL on purpose, so four
        CPU-bound threads cannot insert a switch interval between the request and its
        leaving. Every reader still sees ``disarming`` before any callback runs: the
        assignment precedes the launch, and an arm needs this lock.
        """
        entries = rec.registry.snapshot()
        rec.run_id += 1
        done = rec.run_done = threading.Event()
        launched: Launched | None = None
        if rec.launch is None:
            self._commit(rec, src, target, event, cause, reason)
        else:
            self._assign(rec, src, target, cause)
            try:
                launched = rec.launch(rec.name, entries, timeout)
            except Exception:
                launched = None  # _drive runs them with run() instead; logged after the bookkeeping
            try:
                self._announce(rec, src, target, event, cause, reason)
            except Exception:
                # The callbacks are under way: the run must still be driven to its outcome.
                _log.error("robot %r: announcing %s -> %s failed", rec.name, src, target, exc_info=True)
            if launched is None:
                _log.error("robot %r: launching the disarm callbacks failed; running them in turn",
                           rec.name, exc_info=True)
        return _Run(rec.run_id, target, entries, timeout, after, done, event, cause, operator, reason,
                    launched)

    def _act(self, rec: _Robot, action: Action, src: SafetyState, event: Event, cause: str, timeout: float,
             operator: str | None, reason: object) -> DisarmReport | None:
        """Perform one action (caller holds ``rec.lock``)."""
        if action is Action.CANCEL_COMMANDS:
            self._cancel_commands(rec)
        elif action is Action.ACKNOWLEDGE:
            self._acknowledge(rec, operator, reason)
        elif action is Action.RUN_CALLBACKS:
            rec.causes["disarm"] = cause
            return self._run(rec, rec.registry.snapshot(), timeout)
        else:  # pragma: no cover -- the loader admits only the actions above
            raise AssertionError(f"action {action!r} has no runtime meaning")
        return None

    def _drive(self, rec: _Robot, run: _Run) -> DisarmReport:
        """The transient run: callbacks without the lock, then the outcome event."""
        rec.driver = threading.get_ident()
        report: DisarmReport | None = None
        try:
            rec.causes["disarm"] = run.cause
            if run.launched is not None:
                report = self._ran(rec, run.launched.wait(), run.timeout)
            else:
                report = self._run(rec, run.entries, run.timeout)
            if run.after:
                with rec.lock:
                    for action in run.after:
                        self._act(rec, action, run.target, run.event, run.cause, run.timeout, run.operator,
                                  run.reason)
        finally:
            rec.driver = None
            if report is None:
                _log.critical("robot %r: disarm interrupted before its callbacks were confirmed; "
                              "treating as failed", rec.name)
            self._finish_run(rec, run.run_id, run.target, report)
            run.done.set()
        return report

    def _finish_run(self, rec: _Robot, run_id: int, transient: SafetyState,
                    report: DisarmReport | None) -> None:
        """Fire the outcome event of disarm run ``run_id`` (failed if no report)."""
        outcome = Event.CALLBACKS_OK if report is not None and report.ok else Event.CALLBACKS_FAILED
        with rec.lock:
            rec.owner = threading.get_ident()
            try:
                # Only this run's outcome may leave this transient period; an escalation
                # or topology_down meanwhile already decided.
                if rec.run_id == run_id and rec.state is transient:
                    self._apply(rec, outcome, "callbacks")
            finally:
                rec.owner = None

    def _run(self, rec: _Robot, entries: tuple[Entry, ...], timeout: float) -> DisarmReport:
        return self._ran(rec, rec.runner.run(rec.name, entries, timeout), timeout)

    def _ran(self, rec: _Robot, report: DisarmReport, timeout: float) -> DisarmReport:
        """A run's bookkeeping once its callbacks ended: report, journal, log, publish."""
        rec.last_report = report
        self._abandoned.extend((rec.name, p) for p in report.abandoned)
        self._tell(rec, "disarm_run", ok=report.ok, seconds=report.seconds, timeout=timeout,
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
        # Caller holds rec.lock.
        if target in OPERATIONAL_STATES:
            # The guardian must know the robot is live before anything can move it.
            self._sync(rec, "transition", from_state=src.value, to_state=target.value, event=event.value,
                       cause=cause)
            self._assign(rec, src, target, cause)
            self._announce(rec, src, target, event, cause, reason, synced=True)
        else:
            self._assign(rec, src, target, cause)
            self._announce(rec, src, target, event, cause, reason)

    @staticmethod
    def _assign(rec: _Robot, src: SafetyState, target: SafetyState, cause: str) -> None:
        """The commit itself (caller holds rec.lock): plain assignments, nothing that can
        block or release the GIL. ``rec.state = target`` is the linearisation point."""
        rec.state = target
        rec.leaving = None
        rec.causes["state"] = cause
        if target in OPERATIONAL_STATES:
            rec.causes["arm"] = cause
        elif src in OPERATIONAL_STATES:
            rec.causes["disarm"] = cause

    def _announce(self, rec: _Robot, src: SafetyState, target: SafetyState, event: Event, cause: str,
                  reason: object, *, synced: bool = False) -> None:
        """Tell everyone of a committed transition (caller holds rec.lock, so two
        transitions are announced in the order they were committed)."""
        fields = {"from_state": src.value, "to_state": target.value, "event": event.value, "cause": cause}
        if not synced:
            self._sync(rec, "transition", **fields)
        self._record(rec, "transition", **fields)  # queued: never waits for a disk
        if target in FAULT_STATES:
            _log.critical("robot %r: %s -> %s (%s, cause %s%s); hardware may not be safe "
                          "until an operator force-disarms", rec.name, src, target, event.value, cause,
                          f", {reason}" if reason is not None else "")
        else:
            _log.info("robot %r: %s -> %s (%s, cause %s)", rec.name, src, target, event.value, cause)
        rec.pubsub.publish(("state_machine",), Transition(src, target, cause))

    def _acknowledge(self, rec: _Robot, operator: str | None, reason: object) -> None:
        rec.acknowledged = {"operator": operator, "reason": reason, "wall": time.time()}
        _log.warning("robot %r: error acknowledged by %s: %s", rec.name,
                     operator or "an unnamed operator", reason or "no reason given")
        self._tell(rec, "force_disarm", operator=operator, reason=reason)

    def _cancel_commands(self, rec: _Robot) -> None:
        if rec.hooks is None:
            return
        try:
            rec.hooks.cancel_commands()
        except Exception:
            # The disarm must go on whatever the command layer does.
            _log.error("robot %r: cancelling running commands failed", rec.name, exc_info=True)

    def _prearm_blockers(self, rec: _Robot) -> list[str]:
        if rec.hooks is None:
            return []
        try:
            return [str(b) for b in rec.hooks.prearm_blockers()]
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

    def _record(self, rec: _Robot, kind: str, **fields: Any) -> None:
        """To the journal only (queued); a journal fault never stops the caller."""
        if rec.recorder is None:
            return
        try:
            rec.recorder.record(kind, rec.name, **fields)
        except Exception:
            _log.error("robot %r: journal failed to record %s", rec.name, kind, exc_info=True)

    def _sync(self, rec: _Robot, kind: str, **fields: Any) -> None:
        """To the guardian's view, synchronously; its fault never stops the caller."""
        if rec.sync is None:
            return
        try:
            rec.sync.record(kind, rec.name, **fields)
        except Exception:
            _log.error("robot %r: guardian state sync failed for %s", rec.name, kind, exc_info=True)

    def _tell(self, rec: _Robot, kind: str, **fields: Any) -> None:
        self._sync(rec, kind, **fields)
        self._record(rec, kind, **fields)

    def _timeout(self, rec: _Robot, timeout: float | None) -> float:
        return rec.timeout if timeout is None else _check_timeout(timeout)

    @staticmethod
    def _name(robot: Any) -> str:
        if isinstance(robot, str):
            return robot
        if isinstance(robot, _Named) and isinstance(robot.name, str):
            return robot.name
        raise TypeError(f"robot must be a robot name (str) or an object with a str .name, got {robot!r}")

    def _rec(self, robot: Any) -> _Robot:
        name = self._name(robot)
        try:
            return self._records[name]
        except KeyError:
            raise self._not_registered(name) from None

    def _not_registered(self, name: str) -> SafetyError:
        return SafetyError(RejectCode.NOT_REGISTERED,
                           f"robot {name!r} is not registered with this safety controller",
                           robot=name)


@runtime_checkable
class _Named(Protocol):
    """Anything passed as a robot that is not its name: the running Robot, say."""

    name: str


class _Run(NamedTuple):
    """A transient disarm run, handed from :meth:`SafetyController._apply` to ``_drive``."""

    run_id: int
    target: SafetyState
    entries: tuple[Entry, ...]
    timeout: float
    after: tuple[Action, ...]  # actions the cell lists after run_callbacks
    done: threading.Event
    event: Event
    cause: str
    operator: str | None
    reason: object
    launched: Launched | None  # the callbacks already under way (a Launching runner), else None


class _Applied(NamedTuple):
    report: DisarmReport | None
    run: _Run | None
