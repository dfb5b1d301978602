"""The safety controller: owns every robot, its lifecycle, reads, gates and stop.

The module map (docs/design.md "Layers"):

* here — :class:`SafetyController`: adding and forgetting robots, lock-free reads, arm
  gates, the registry, the requests, stop and shutdown. Every state change is
  delegated to the step engine;
* :mod:`._routing` — the routing decision and policy of a robot with flagged
  arm/disarm commands, in front of the engine, and ``ctx.safety`` (the flips those
  commands make);
* :mod:`._arming` — an arm's admission (stopping, the machine, busy, gates, pre-arm
  checks) and its durable journal record, committed through the engine;
* :mod:`._engine` — :class:`~._engine.Engine`: decide with the generated ``step``, run
  the cell's actions in listed order, commit, announce;
* :mod:`._announce` — the one announcer seam (:class:`~._announce.Announcer`) whose
  implementation fans out to the guardian's view, the journal, the log and pub/sub;
* :mod:`._record` — :class:`~._record.RobotRecord`, the per-robot record they share.

How requests reach the engine (docs/design.md "The flow of a disarm request"):
:meth:`SafetyController.arm` / :meth:`~SafetyController.disarm` ask :mod:`._routing`
whether the robot routes the request, before the machine is stepped. A routed request
stays in this package: :mod:`._routing` has the robot runtime launch the flagged
command (:class:`~._seams.CommandLauncher`), and the handler's ``ctx.safety``
(:class:`~._routing.DirectSafety`) flips through :mod:`._routing` into
:mod:`._arming` and the direct disarm. Nothing below those entry points calls back up
into the robot except through the declared seams (:mod:`._seams`).

Concurrency: a robot's state is a plain attribute of its record, so reads take no
lock and never wait behind a disarm; writes are serialised by a per-robot lock, so two
robots never block each other. Transitions toward safety are committed before
anything is recorded, and the journal only queues them (its disk I/O is on its own
thread); an arm is written durably *before* it takes effect, outside the write lock
(docs/safety-runtime.md "Journal ordering").
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

from beambots._generated import (
    FAULT_STATES,
    INITIAL,
    OPERATIONAL_STATES,
    OUTCOME_EVENTS,
    ROUTING_EVENTS,
    SAFE_STATES,
    START_STATES,
    TRANSIENT_STATES,
    Event,
    RejectCode,
    SafetyState,
    step,
)
from beambots._wire import NAME
from beambots.errors import DisarmFailed, SafetyError
from beambots.pubsub import PubSub

from . import _arming, _routing, _shutdown
from ._engine import Engine
from ._executor import DisarmReport, Entry, Runner, ThreadExecutor
from ._gates import ArmGate
from ._record import Named, RobotRecord, RobotRef
from ._registry import Validator
from ._seams import CommandLauncher, Pooled, Recorder, RobotHooks, RoutedHandle, StateSync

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
STATE_INDEX: dict[object, RobotRecord] = {}

_SETTLED = SAFE_STATES | FAULT_STATES  # a robot may be forgotten only in one of these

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
        self._records: dict[str, RobotRecord] = {}
        self._lock = threading.Lock()  # guards add/remove only, never a state change
        self._abandoned: list[tuple[str, tuple[str, ...]]] = []
        self._engine = Engine(self._abandoned)  # every state change goes through it
        self._routing = _routing.Routing(self, self._engine, _check_cause)  # in front of the engine

    # -- robots -------------------------------------------------------------
    def add_robot(self, name: str, *, pubsub: PubSub | None = None, disarm_timeout: float = 5.0,
                  launcher: CommandLauncher | None = None, hooks: RobotHooks | None = None,
                  runner: Runner | None = None, recorder: Recorder | None = None,
                  state_sync: StateSync | None = None, initial_state: SafetyState | str | None = None,
                  initial_cause: str | None = None, registration_validator: Validator | None = None,
                  handle: object = None) -> None:
        """Start owning robot ``name``.

        Args:
            pubsub: where transitions are published (a fresh :class:`PubSub` if None).
            disarm_timeout: default per-callback timeout (``Settings.disarm_timeout``).
            launcher: the robot's flagged arm/disarm commands (:class:`CommandLauncher`).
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
            ValueError: ``initial_state`` is not a start state of the spec, or the name
                is not one the operator tools can address (``beambots._wire.NAME``).
            TypeError: bad name or arguments.
        """
        if not isinstance(name, str) or not name:
            raise TypeError(f"robot name must be a non-empty str, got {name!r}")
        if not NAME.fullmatch(name):
            # The operator tools address a robot by name (CLI, console, MCP, the socket's
            # protocol): a name they cannot send would leave the robot reachable only by a
            # process-wide disarm.
            raise ValueError(f"robot name {name!r} must match {NAME.pattern} (letters, digits, _ . : -; "
                             "at most 128): the operator tools address a robot by it")
        timeout = _check_timeout(disarm_timeout)
        state = self._start_state(name, initial_state)
        if registration_validator is not None and not callable(registration_validator):
            raise TypeError(f"registration_validator must be callable, got {registration_validator!r}")
        for what, value, proto in (("launcher", launcher, CommandLauncher), ("hooks", hooks, RobotHooks),
                                   ("recorder", recorder, Recorder), ("state_sync", state_sync, StateSync)):
            if value is not None and not isinstance(value, proto):
                raise TypeError(f"{what} must implement {proto.__name__}, got {value!r}")
        if initial_cause is not None:
            _check_cause(initial_cause)
        rec = RobotRecord(name, state, pubsub if pubsub is not None else PubSub(clock=self.clock),
                     timeout, launcher, hooks, runner if runner is not None else self.executor, recorder,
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

    def remove_robot(self, robot: RobotRef) -> None:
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

    def _drop(self, rec: RobotRecord) -> None:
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

    def pubsub(self, robot: RobotRef) -> PubSub:
        return self._rec(robot).pubsub

    def launcher_of(self, robot: RobotRef) -> CommandLauncher | None:
        """The launcher a robot was added with, or None if no robot of that name is here."""
        rec = self._records.get(self._name(robot))
        return None if rec is None else rec.launcher

    def owns(self, robot: RobotRef, handle: object) -> bool:
        """Whether the robot of that name is here and was added with ``handle``."""
        rec = self._records.get(self._name(robot))
        return rec is not None and rec.handle is handle

    def set_launcher(self, robot: RobotRef, launcher: CommandLauncher | None,
                     hooks: RobotHooks | None = None) -> None:
        """Install (or clear with None) the robot runtime's flagged commands and action hooks."""
        rec = self._rec(robot)
        if launcher is not None and not isinstance(launcher, CommandLauncher):
            raise TypeError(f"launcher must implement CommandLauncher, got {launcher!r}")
        if hooks is not None and not isinstance(hooks, RobotHooks):
            raise TypeError(f"hooks must implement RobotHooks, got {hooks!r}")
        rec.launcher, rec.hooks = launcher, hooks

    def command_safety(self, robot: RobotRef, handle: RoutedHandle) -> _routing.DirectSafety:
        """``ctx.safety`` for a command of the robot runtime that runs with ``handle``:
        its flips go through the routing policy (:mod:`._routing`) on this controller.

        The robot is named, not looked up: a flip after the robot was forgotten is
        refused by the flip itself (``not_registered``), as the handler's failure.
        """
        return _routing.DirectSafety(self._routing, self, self._name(robot), handle)

    def set_registration_validator(self, robot: RobotRef, validator: Validator | None) -> None:
        """Install (or clear with None) the robot's registration validator."""
        self._rec(robot).registry.validator = validator

    # -- reads (no lock) ----------------------------------------------------
    def state(self, robot: RobotRef) -> SafetyState:
        """The robot's safety state: a dict lookup and an attribute read, no lock.

        Raises:
            SafetyError: ``not_registered``.
        """
        try:
            # A name hits here; a robot object (or an unhashable) misses and is resolved by _rec.
            return self._records[robot].state  # type: ignore[index]
        except (KeyError, TypeError):
            return self._rec(robot).state

    def is_armed(self, robot: RobotRef) -> bool:
        return self.state(robot) in OPERATIONAL_STATES

    def in_error(self, robot: RobotRef) -> bool:
        return self.state(robot) in FAULT_STATES

    def is_disarming(self, robot: RobotRef) -> bool:
        return self.state(robot) in TRANSIENT_STATES

    def admission_state(self, robot: RobotRef) -> SafetyState:
        """The state command admission follows: the target of a transition under way
        (a topology failure runs every callback before committing ``error``, so the
        state still reads ``armed`` that long), else the state."""
        rec = self._rec(robot)
        leaving = rec.leaving  # read before the state: set before the first action runs
        return leaving if leaving is not None else rec.state

    def leaving_armed(self, robot: RobotRef) -> bool:
        """True while a transition out of an operational state is under way and not yet
        committed (the state still reads ``armed``; admission already follows the
        target, see :meth:`admission_state`)."""
        rec = self._rec(robot)
        leaving = rec.leaving
        return leaving is not None and leaving not in OPERATIONAL_STATES and rec.state in OPERATIONAL_STATES

    def is_stopping(self, robot: RobotRef) -> bool:
        """Whether a stop of the robot has begun (every arm is then refused)."""
        return self._rec(robot).stopping

    def last_causes(self, robot: RobotRef) -> dict[str, Any]:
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

    def last_report(self, robot: RobotRef) -> DisarmReport | None:
        """The robot's most recent :class:`DisarmReport` (None before the first disarm)."""
        return self._rec(robot).last_report

    def abandoned_callbacks(self) -> list[tuple[str, tuple[str, ...]]]:
        """``(robot, path)`` of every callback of THIS controller's robots whose thread
        the executor abandoned (a hung callback), oldest first."""
        return list(self._abandoned)

    def arm_blockers(self, robot: RobotRef) -> list[str]:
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
        out.extend(b.reason for b in _arming.gate_blockers(rec))
        out.extend(_arming.prearm_blockers(rec))
        return out

    def add_arm_gate(self, robot: RobotRef, gate: ArmGate) -> None:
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

    def remove_arm_gate(self, robot: RobotRef, gate: ArmGate) -> None:
        """Stop asking ``gate`` (no error if it was not added)."""
        rec = self._rec(robot)
        with rec.lock:
            rec.gates = tuple(g for g in rec.gates if g is not gate)

    # -- registry -----------------------------------------------------------
    def register(self, robot: RobotRef, path: tuple[str, ...], disarm: Callable[[Mapping[str, Any]], object],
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
        rec.announcer.tell("registration", path=entry.path, replaced=replaced, disarm=_callback_name(disarm))
        _log.debug("robot %r: %s disarm callback for %s", rec.name,
                   "replaced" if replaced else "registered", "/".join(entry.path))

    def unregister(self, robot: RobotRef, path: tuple[str, ...]) -> bool:
        """Drop the entry of ``path``; returns whether there was one."""
        rec = self._rec(robot)
        removed = rec.registry.remove(tuple(path))
        if removed:
            rec.announcer.tell("deregistration", path=tuple(path))
        return removed

    def registrations(self, robot: RobotRef) -> list[Entry]:
        """The robot's entries, in registration order."""
        return list(self._rec(robot).registry.snapshot())

    def report_error(self, robot: RobotRef, path: tuple[str, ...], error: object) -> None:
        """Publish ``HardwareError(path, error)`` on ``("safety", "error")``; no state change.

        Escalation is the supervisor's job (docs/concepts.md "Hardware errors").
        """
        rec = self._rec(robot)
        if not isinstance(path, tuple) or not all(isinstance(p, str) for p in path):
            raise TypeError(f"robot {rec.name!r}: report_error path must be a tuple of str, "
                            f"got {path!r}")
        rec.announcer.hardware_error(path, error)

    def record(self, robot: RobotRef, kind: str, **fields: Any) -> None:
        """Journal (and tell the guardian) a record of the robot runtime's own
        (``motion_refused``, ...); never blocks, never raises for a journal fault."""
        self._rec(robot).announcer.tell(kind, **fields)

    # -- requests -----------------------------------------------------------
    def arm(self, robot: RobotRef, *, cause: str = "api", direct: bool = False,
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
        if not direct and _routing.routes(rec, Event.ARM):
            self._routing.arm(rec, timeout, cause)
            return
        _arming.arm(rec, self._engine, cause)

    def flip_arm(self, robot: RobotRef, *, cause: str = "command",
                 still_wanted: Callable[[], bool] | None = None) -> None:
        """Flip to armed directly, bypassing routing (the same flip as an arm command's
        ``ctx.safety.arm()``, for callers outside a command).

        Args:
            still_wanted: asked under the robot's write lock just before the commit;
                False refuses with ``command_cancelled`` (the command was cancelled by a
                disarm, or its caller gave up on it, while it ran).

        Raises:
            SafetyError: as :meth:`arm` (direct).
        """
        rec = self._rec(robot)
        _arming.arm(rec, self._engine, _check_cause(cause), still_wanted)

    def disarm(self, robot: RobotRef, timeout: float | None = None, *, cause: str = "api",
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
        if not direct and _routing.routes(rec, Event.DISARM):
            # The routing decision, in front of the machine (a stop under way: the
            # request joins the stop's disarm, see _routing.Routing.disarm).
            return self._routing.disarm(rec, t, cause)
        return self._disarm(rec, t, cause)

    def flip_disarm(self, robot: RobotRef, timeout: float | None = None, *,
                    cause: str = "command") -> DisarmReport:
        """Run the disarm directly, bypassing routing (the same flip as a disarm
        command's ``ctx.safety.disarm()``).

        Blocks until every callback returned or its timeout passed. Another request
        for the robot meanwhile is answered at once (``already_disarming``).
        """
        rec = self._rec(robot)
        return self._disarm(rec, self._timeout(rec, timeout), _check_cause(cause))

    def disarm_if_live(self, robot: RobotRef, timeout: float | None = None, *,
                       cause: str) -> DisarmReport | None:
        """Disarm directly unless the robot is safe and no arm is under way: the
        e-stop's and the watchdog's disarm (``Robot.emergency_disarm``).

        An arm in flight counts as live. Its commit re-checks the gates and assigns
        ``armed`` under the robot's write lock, so an e-stop that read ``disarmed``
        just before that assignment, and returned, would leave the robot armed under
        its own hold. The caller's refusal (a hold, a gate) is in place before this
        call, so an arm that reserves after the read of ``arming`` is refused at its
        commit; one already reserved is waited for here (its commit holds the lock
        the disarm decides under) and then disarmed. ``arming`` is read before the
        state for the same reason: an arm that ends between the two reads has
        already assigned ``armed``, which the state read then sees.

        Returns:
            The report of the disarm this call ran, or None when there was nothing to
            do (safe, or another request was already making the robot safe).

        Raises:
            DisarmFailed: a callback failed, raised or timed out; robot is in error.
        """
        rec = self._rec(robot)
        cause = _check_cause(cause)
        in_flight = rec.arming
        if not in_flight and rec.state not in OPERATIONAL_STATES:
            return None
        try:
            return self._disarm(rec, self._timeout(rec, timeout), cause)
        except SafetyError as exc:
            # Already safe (the arm was refused), already being made safe, or an
            # escalation decided error meanwhile: the robot is leaving armed, which is
            # all an emergency disarm asks for.
            if exc.code in _routing.DISARM_SUPERSEDED or exc.code is RejectCode.IN_ERROR:
                return None
            raise

    def force_disarm(self, robot: RobotRef, *, operator: str | None = None, reason: str | None = None,
                     cause: str = "api") -> None:
        """Acknowledge an error: ``error`` → ``disarmed``, recording who and why.

        Raises:
            SafetyError: ``not_in_error`` unless the robot is in error.
        """
        rec = self._rec(robot)
        self._engine.fire(rec, Event.FORCE_DISARM, _check_cause(cause), operator=operator, reason=reason)

    def escalate(self, robot: RobotRef, *, cause: str = "command", reason: object = None) -> SafetyState:
        """Routing: put the robot in error (idempotent in error).

        Raises:
            SafetyError: ``already_disarmed`` from disarmed.
        """
        return self.fire(robot, Event.ESCALATE, cause=cause, reason=reason)

    def fire_routing(self, robot: RobotRef, event: str, *, cause: str = "command",
                     reason: object = None) -> SafetyState:
        """Fire a routing event (``arm_command_failed``, ``disarm_command_failed``,
        ``command_failed_after_flip``, ``escalate``) from outside the routing policy
        (:mod:`._routing` fires them for a routed request itself).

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

    def fire(self, robot: RobotRef, event: Event | str, *, cause: str, reason: object = None,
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
            _arming.arm(rec, self._engine, cause)
            return rec.state
        if ev in OUTCOME_EVENTS and rec.state in TRANSIENT_STATES:
            raise ValueError(f"robot {rec.name!r}: {ev.value} comes from the disarm run under way, "
                             "not from a caller")
        t = self._timeout(rec, timeout)
        self._engine.fire(rec, ev, cause, timeout=t, operator=operator, reason=reason)
        return rec.state

    def topology_down(self, robot: RobotRef, reason: object = None) -> DisarmReport | None:
        """Supervision: the topology supervisor stopped (not because the robot is stopping).

        Applies the spec's ``topology_down`` row. Callback failures are in the returned
        report, not raised.
        """
        rec = self._rec(robot)
        _log.critical("robot %r: topology supervisor stopped (%s); spec event topology_down",
                      rec.name, reason)
        return self._engine.fire(rec, Event.TOPOLOGY_DOWN, "topology_failure", reason=reason)

    def robot_down(self, robot: RobotRef, reason: object = None) -> DisarmReport | None:
        """Supervision: the robot's root supervisor failed; the spec's ``robot_down`` row,
        then the robot is forgotten once it is safe or in a fault state."""
        rec = self._rec(robot)
        _log.critical("robot %r: root supervisor failed (%s); spec event robot_down", rec.name, reason)
        try:
            return self._engine.fire(rec, Event.ROBOT_DOWN, "robot_down", reason=reason)
        finally:
            self._forget_if_settled(rec, "robot_down")

    def stop_robot(self, robot: RobotRef, *, cause: str = "shutdown", forget: bool = True) -> DisarmReport | None:
        """The robot is stopping: refuse every arm from now, apply the spec's
        ``controller_shutdown`` row, then forget the robot if that left it safe or in a
        fault state (otherwise it stays registered, and that is logged and journaled).

        Args:
            forget: False keeps the stopped robot registered until
                :meth:`forget_stopped`, so its components can still read its state
                while they stop (``Robot.stop`` stops its tree in between).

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
            if forget:
                self._forget_if_settled(rec, "stop")

    def forget_stopped(self, robot: RobotRef) -> None:
        """The second half of ``stop_robot(robot, forget=False)``: forget the robot if
        its stop left it safe or in a fault state (otherwise it stays registered, and
        that is logged and journaled, as :meth:`stop_robot` does).

        Raises:
            SafetyError: ``not_registered``.
            ValueError: the robot was not stopped with :meth:`stop_robot`.
        """
        rec = self._rec(robot)
        if not rec.stop_done.is_set():
            raise ValueError(f"robot {rec.name!r}: forget_stopped() follows stop_robot(forget=False); "
                             "this robot was not stopped")
        self._forget_if_settled(rec, "stop")

    def await_stop(self, robot: RobotRef, timeout: float | None = None) -> DisarmReport:
        """Wait for the stop under way and return the report of its disarm.

        A routed disarm that meets a stopping robot joins the stop's own disarm rather
        than fail for want of command supervision.

        Raises:
            SafetyError: ``stopping`` when the stop ran no disarm (there was nothing to
                disarm) or did not finish within ``timeout``; ``not_registered``.
            DisarmFailed: the stop's disarm failed.
        """
        return self._join_stop(self._rec(robot), timeout)

    def _join_stop(self, rec: RobotRecord, timeout: float | None) -> DisarmReport:
        """:meth:`await_stop` on a record already looked up (forgotten since or not)."""
        if not rec.stopping and self._records.get(rec.name) is not rec:
            raise self._not_registered(rec.name)  # forgotten by robot_down, not by a stop: nothing to join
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
        """Apply ``controller_shutdown`` to every robot, best effort (errors are logged; a
        ``KeyboardInterrupt`` or ``SystemExit`` is raised once every robot was handled)."""
        _check_cause(cause)
        interrupted: BaseException | None = None
        for rec in list(self._records.values()):
            try:
                self._shutdown_one(rec, cause)
            except Exception:
                _log.critical("robot %r: shutdown disarm failed; hardware may not be safe",
                              rec.name, exc_info=True)
            except BaseException as exc:
                # Ctrl-C or an exit during one robot's disarm: every other robot is still
                # disarmed before it goes on (its own run was driven to its outcome).
                interrupted = interrupted or exc
        if interrupted is not None:
            raise interrupted

    # -- internals: shutdown --------------------------------------------------
    def _shutdown_one(self, rec: RobotRecord, cause: str) -> DisarmReport | None:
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
            report = self._engine.run(rec, rec.registry.snapshot(), rec.timeout)
            if rec.owner != me and rec.state in TRANSIENT_STATES:
                self._engine.finish_run(rec, run_id, rec.state, report)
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
            return self._engine.fire(rec, Event.CONTROLLER_SHUTDOWN, cause, timeout=rec.timeout)
        except SafetyError as exc:
            # Raced with another request; whatever it was, it is handling the robot.
            _log.info("robot %r: shutdown disarm not needed: %s", rec.name, exc.code)
            if rec.state in TRANSIENT_STATES:
                rec.run_done.wait(rec.timeout + 1.0)
                return rec.last_report
            return None

    def _forget_if_settled(self, rec: RobotRecord, what: str) -> None:
        # A robot is forgotten only in a safe or fault state: forgetting a live one
        # would leave nothing that remembers its hardware may move.
        if rec.state in TRANSIENT_STATES:
            rec.run_done.wait(rec.timeout + 1.0)
        if rec.state in _SETTLED:
            self._drop(rec)
            return
        _log.critical("robot %r: %s left it %s; it stays registered (hardware may be live)", rec.name, what,
                      rec.state.value)
        rec.announcer.tell("stop_failed", state=rec.state.value, stage=what)

    # -- internals: the disarm request (the arm's checks are in _arming) --------
    def _disarm(self, rec: RobotRecord, timeout: float, cause: str) -> DisarmReport:
        report = self._engine.fire(rec, Event.DISARM, cause, timeout=timeout)
        if report is None:  # a spec where disarm runs no callback: nothing to report on
            report = DisarmReport(rec.name, timeout, (), 0.0)
        if not report.ok:
            raise DisarmFailed(report.failures, robot=rec.name)
        if rec.state in FAULT_STATES:
            # Every callback succeeded, but an escalation meanwhile decided.
            raise SafetyError(RejectCode.IN_ERROR, f"robot {rec.name!r}: entered error while disarming "
                              f"(cause {rec.causes['state']})", robot=rec.name)
        return report

    def _timeout(self, rec: RobotRecord, timeout: float | None) -> float:
        return rec.timeout if timeout is None else _check_timeout(timeout)

    @staticmethod
    def _name(robot: RobotRef) -> str:
        if isinstance(robot, str):
            return robot
        if isinstance(robot, Named) and isinstance(robot.name, str):
            return robot.name
        raise TypeError(f"robot must be a robot name (str) or an object with a str .name, got {robot!r}")

    def _rec(self, robot: RobotRef) -> RobotRecord:
        name = self._name(robot)
        try:
            return self._records[name]
        except KeyError:
            raise self._not_registered(name) from None

    def _not_registered(self, name: str) -> SafetyError:
        return SafetyError(RejectCode.NOT_REGISTERED,
                           f"robot {name!r} is not registered with this safety controller",
                           robot=name)

