"""The ``Robot`` class: definition checked at class creation, runtime at ``start()``.

The runtime is assembled from one part per concern: the component tree and its
supervisors (``_tree.py``), the robot's side of arm/disarm routed through flagged
commands (``_routing.py``; the routing policy itself is the safety layer's) and the
registration audit (``_audit.py``). This module holds the lifecycle (start, stop,
journal), command admission and execution, and the operational state. Commands run on
their own threads, owned and joined by the robot.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from .. import safety as _safety
from .._generated import (
    ADMITS_COMMANDS,
    COMMAND_REJECT,
    OPERATIONAL_STATES,
    SAFE_STATES,
    RejectCode,
    SafetyState,
)
from ..errors import CommandRejected, DefinitionError, DisarmFailed, SafetyError
from ..pubsub import PubSub, Transition
from ..supervision import Supervisor
from . import _services
from ._audit import RegistrationAuditor
from ._commands import EXECUTING, IDLE, Command, CommandContext, CommandHandler, Result
from ._definition import RobotDefinition
from ._handles import CommandHandle
from ._routing import CommandRouting, RobotSafety
from ._tree import ComponentTree

log = logging.getLogger("beambots.robot")

#: Topic of operational-state transitions (beside the safety ones on ``("state_machine",)``).
OPERATIONAL_TOPIC = ("state_machine", "operational")
_CAUSE_WORD = re.compile(r"[a-z][a-z_]{0,63}")  # the controller's rule for a cause


@dataclass(frozen=True, slots=True)
class OperationalTransition:
    """Payload on ``("state_machine", "operational")``: the robot's operational state
    changed (``idle`` → ``executing``, ``executing`` → ``disarmed``, ...).

    Attributes:
        from_state: the operational state before (``robot.operational_state``).
        to_state: the operational state after.
    """

    from_state: str
    to_state: str


def _command_method(command: Command) -> Callable[..., CommandHandle]:
    def method(self: Robot, **goal: Any) -> CommandHandle:
        return self.execute(command.name, **goal)

    method.__name__ = command.name
    method.__doc__ = f"Run command {command.name!r} (``robot.execute({command.name!r}, **goal)``)."
    return method


class Robot(ComponentTree, CommandRouting):
    """Base class of robot definitions.

    Subclass it with class attributes ``topology`` (a :class:`Link`), ``controllers``
    and ``sensors`` (robot-level components), ``commands``, ``states``, ``settings``,
    ``prearm_checks`` (callables ``check(robot)`` returning None/True when fine or a
    reason string), ``initial_state`` and ``category_limits``. The definition is
    checked when the class is created (:class:`~beambots.errors.DefinitionError`).
    ``MyRobot.start()`` runs it.
    """

    definition: ClassVar[RobotDefinition]

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.definition = RobotDefinition.from_class(cls, reserved=_RESERVED)
        for c in cls.definition.commands:
            setattr(cls, c.name, _command_method(c))

    def __init__(self) -> None:
        raise TypeError(f"{type(self).__name__} is started with {type(self).__name__}.start(), not instantiated")

    # ----------------------------------------------------------------- lifecycle
    @classmethod
    def start(cls, safety_controller: _safety.SafetyController | None = None, *,
              name: str | None = None, clock: Callable[[], float] | None = None) -> Robot:
        """Start the robot: register it with the safety controller and start its tree.

        Args:
            safety_controller: the controller to register with (default: the process-wide one).
            name: the robot's name (default: the definition's, e.g. ``my_robot``).
            clock: the monotonic clock of the robot's own timers (the registration
                audit; default ``time.monotonic``). Tests pass a
                :class:`beambots.testing.ManualClock` and advance it.

        Raises:
            DefinitionError: called on ``Robot`` itself.
            SafetyError: a robot of that name is already running on the controller.
            StartFailed: a component's ``start()`` raised (``.path`` names it, the
                exception is its ``__cause__``); nothing of the robot is left running.
        """
        if cls is Robot:
            raise DefinitionError("Robot.start(): subclass Robot to define a robot")
        robot = object.__new__(cls)
        ctl = safety_controller or _safety.default_controller()
        name = name or cls.definition.name
        if name in ctl.robots():
            raise SafetyError(RejectCode.ALREADY_REGISTERED, f"robot {name!r} is already running on this safety "
                              "controller; stop it first or start this one with name=...", robot=name)
        robot._setup(ctl, name, clock)
        try:
            robot._boot()
            # Offered on the operator socket (beambots status / force-disarm), then on
            # the fleet (connecting in the background: the start never waits on it).
            robot._operator.start(robot)
            robot._fleet.start(robot)
            robot.fleet_link = robot._fleet.link
            # Found by `beambots journal --robot NAME` even after this process is gone.
            robot._assembly.note_journal(name, cls.definition.settings.journal)
        except BaseException:
            robot._teardown(disarm=True)
            raise
        return robot

    def _setup(self, controller: _safety.SafetyController, name: str,
               clock: Callable[[], float] | None = None) -> None:
        d = type(self).definition
        self.name = name
        self.safety_controller = controller
        self.settings = d.settings
        self.pubsub = PubSub()
        self.safety = RobotSafety(self)
        self._lock = threading.RLock()
        self._op = d.initial_state
        self._running: dict[int, tuple[CommandHandle, Command]] = {}
        self._cmd_threads: set[threading.Thread] = set()
        self._instances: dict[tuple[str, ...], Any] = {}
        self._running_cond = threading.Condition()
        self._stopping = threading.Event()
        self._stopped = False
        self._gone: SafetyState | None = None  # the state robot_down left the robot in (forgotten)
        self._root: Supervisor | None = None
        self._topology: tuple[Supervisor, threading.Event] | None = None
        self._booting: list[Supervisor] | None = None  # every supervisor of the tree, while it starts
        self._boot_failure: tuple[tuple[str, ...], BaseException] | None = None
        # The services, built by the installed assembly (beambots._services): the robot
        # layer knows them by the seams of robot/_services.py only.
        self._assembly = services = _services.assembly()
        self._operator = services.operator()
        self._fleet = services.fleet()
        self._guardian: _services.GuardianService | None = None
        self._journal: _services.JournalService | None = None
        self.fleet_link: Any = None
        added = False
        self._journal_watch: threading.Thread | None = None
        try:
            made = services.safety_services(name, d.settings, self._journal_failed)
            self._journal, self._guardian = made.journal, made.guardian
            g = made.guardian
            # With a guardian, transitions and (de)registrations reach it synchronously
            # (state_sync), before they are published, so a robot killed right after
            # arm() is already known to the guardian as armed.
            controller.add_robot(
                name, pubsub=self.pubsub, disarm_timeout=d.settings.disarm_timeout, launcher=self, hooks=self,
                runner=None if g is None else g.runner, recorder=made.recorder,
                state_sync=None if g is None else g.journal_proxy,
                registration_validator=None if g is None else g.validate_registration,
                initial_state=made.initial_state, initial_cause=made.initial_cause, handle=self)
            added = True
            if self._guardian is not None:
                self._guardian.attach(controller, name)
        except BaseException:
            # Nothing of a half-made robot may outlive the failed start: its record,
            # its guardian process, its journal handle.
            if added:
                controller.stop_robot(name)
            if self._guardian is not None:
                self._guardian.close()
            if self._journal is not None:
                self._journal.close()
            self.pubsub.close()
            raise
        self._op_lock = threading.Lock()
        self._op_seen = self.operational_state
        self._op_sub = self.pubsub.subscribe_callback(("state_machine",), self._on_safety_transition)
        self._audit = RegistrationAuditor(
            name, lambda report: self.pubsub.publish(("safety", "audit"), report), clock=clock)

    def emergency_disarm(self, *, cause: str = "estop", reason: object = None,
                         timeout: float | None = None) -> None:
        """Disarm now, directly (no command routing): for e-stops and watchdogs.

        Does nothing when the robot is safe and no arm is under way; an arm in flight
        is waited for and then disarmed (``SafetyController.disarm_if_live``). Runs on
        the caller's thread; logged once the disarm has run, so the log line does not
        stand between the e-stop and the first callback.

        Raises:
            DisarmFailed: a callback failed, raised or timed out; the robot is in error.
        """
        try:
            report = self.safety_controller.disarm_if_live(self.name, timeout=timeout, cause=cause)
        except DisarmFailed:
            log.warning("robot %r: emergency disarm (%s) %s: a callback failed, the robot is in error",
                        self.name, cause, reason or "")
            raise
        if report is not None:
            log.warning("robot %r: emergency disarm (%s) %s", self.name, cause, reason or "")

    # ---------------------------------------------------------------- commands
    @property
    def operational_state(self) -> str:
        """``disarmed`` | ``idle`` | ``executing`` | custom | ``disarming`` | ``error``."""
        if self._gone is not None:
            return self._gone.value
        return self._op_for(self.safety_controller.admission_state(self.name))

    def _op_for(self, state: SafetyState) -> str:
        """The operational state shown over safety state ``state`` (table lookups only:
        a state that admits no command shows itself, a safe one shows itself unless a
        command runs, an operational one shows the robot's own operational state)."""
        if state not in ADMITS_COMMANDS:
            return state.value
        if self._running:
            return EXECUTING
        if state in SAFE_STATES:
            return state.value
        return self._op

    def _publish_op(self, new: str) -> None:
        """Publish ``OperationalTransition`` when the operational state changed."""
        with self._op_lock:
            old = self._op_seen
            if new == old:
                return
            self._op_seen = new
            self.pubsub.publish(OPERATIONAL_TOPIC, OperationalTransition(old, new))

    def _on_safety_transition(self, msg: Any) -> None:
        """Pub/sub dispatcher thread: after each safety transition, the operational
        state it led to (published after the transition, so subscribers see them in
        order). The state now is published, not the one in the message: a message
        read late must not move the operational state back."""
        if not isinstance(msg.payload, Transition):
            return
        with self._lock:
            try:
                self._publish_op(self.operational_state)
            except SafetyError:
                pass  # forgotten meanwhile (robot_down)

    def execute(self, name: str, **goal: Any) -> CommandHandle:
        """Run command ``name`` with ``goal`` on its own thread.

        Returns:
            A :class:`CommandHandle` (``result(timeout)``, ``done()``, ``cancel()``).

        Raises:
            CommandRejected: at once, with code ``unknown_command``, the spec's refusal
                code of the safety state when it admits no command (``disarming``,
                ``safety_error``), ``stopping`` (the robot is stopping), ``not_allowed``
                (wrong operational state) or ``busy`` (the command's category is at
                its concurrency limit).
        """
        return self._execute(name, goal)

    def execute_from(self, cause: str, name: str, goal: Mapping[str, Any] | None = None) -> CommandHandle:
        """:meth:`execute` on behalf of a front end: ``cause`` (``mcp``, ``console``...)
        travels on the handle, so a safety flip the command makes is recorded with it.

        Raises:
            ValueError: ``cause`` is not a cause word (``[a-z][a-z_]*``).
            CommandRejected: as :meth:`execute`.
        """
        if not _CAUSE_WORD.fullmatch(cause):
            raise ValueError(f"cause must be a short [a-z_]+ word (mcp, console, ...), got {cause!r}")
        return self._execute(name, dict(goal or {}), cause=cause)

    def _execute(self, name: str, goal: dict[str, Any], *, cause: str = "command",
                 timeout: float | None = None,
                 first: Callable[[Command, CommandHandle], CommandHandler] | None = None) -> CommandHandle:
        """Admit command ``name`` and start its thread.

        ``first`` (the routed disarm's fast path) runs on the caller's thread once the
        command is admitted and before its thread is created: it makes the handler
        and flips; the thread then runs that handler. What ``first`` raises is the
        command's failure, as if its thread had raised it.
        """
        d = type(self).definition
        try:
            cmd = d.command(name)
        except KeyError:
            raise CommandRejected(RejectCode.UNKNOWN_COMMAND, f"robot {self.name!r}: unknown command {name!r} "
                                  f"(commands: {', '.join(d.command_names) or 'none'})", command=name) from None
        with self._lock:
            if self._stopping.is_set():
                raise CommandRejected(RejectCode.STOPPING, f"robot {self.name!r}: stopping; command {name!r} "
                                      "refused", command=name)
            # Admission is the spec's: the state a transition under way leads to (set
            # before its first action) or the state, and its refusal code
            # (invariant no_command_while_disarming).
            s = self.safety_controller.admission_state(self.name)
            if s not in ADMITS_COMMANDS:
                raise CommandRejected(COMMAND_REJECT[s], f"robot {self.name!r} is {s.value}; command {name!r} "
                                      f"refused ({COMMAND_REJECT[s].value})", command=name)
            op = self._op_for(s)
            # "executing" is shown over the state a command started in. The disarm
            # command is the safety path: it is admitted by that underlying state too,
            # so a motion in progress never turns a disarm into an escalation.
            underlying = s.value if s in SAFE_STATES else self._op
            admitted = op in cmd.allowed_states or (
                cmd.is_disarm and op == EXECUTING and underlying in cmd.allowed_states)
            if not admitted and cmd.is_arm and op == EXECUTING:
                # A command in flight (another arm, or a disarm command finishing after
                # its flip): the arm is told so, not failed (docs/concurrency.md N4).
                raise CommandRejected(RejectCode.BUSY, f"robot {self.name!r}: command {name!r} refused: a command "
                                      "is running", command=name)
            if not admitted:
                raise CommandRejected(RejectCode.NOT_ALLOWED, f"robot {self.name!r}: command {name!r} is not "
                                      f"allowed in state {op!r} (allowed: {', '.join(cmd.allowed_states)})",
                                      command=name)
            limit = d.category_limits.get(cmd.category, 1)
            busy = sum(1 for _, c in self._running.values() if c.category == cmd.category)
            # The flagged arm/disarm commands are the safety path: a concurrency limit
            # must never stand between a running motion and its disarm.
            if busy >= limit and not (cmd.is_arm or cmd.is_disarm):
                raise CommandRejected(RejectCode.BUSY, f"robot {self.name!r}: command {name!r} refused: category "
                                      f"{cmd.category!r} already runs {busy} of {limit}", command=name)
            handle = CommandHandle(name, cause=cause, timeout=timeout)
            started_from = underlying if op == EXECUTING else op
            self._running[id(handle)] = (handle, cmd)
            if first is None:
                t = threading.Thread(target=self._run_command, args=(cmd, handle, goal, started_from),
                                     name=f"beambots-cmd:{self.name}:{name}", daemon=True)
                self._cmd_threads.add(t)
            self._publish_op(op)  # catch up with a safety transition not yet followed
            self._publish_op(EXECUTING)
        if first is not None:
            made: CommandHandler | BaseException
            try:
                made = first(cmd, handle)
            except BaseException as exc:  # the command's failure (before its flip): its handle carries it
                made = exc
            with self._lock:
                if self._stopping.is_set():
                    # The stop may already have listed the threads it joins: a thread
                    # started now would have no owner. What is left of the command
                    # runs here, on the caller's thread, which waits for it anyway.
                    inline = True
                else:
                    inline = False
                    t = threading.Thread(target=self._run_command, args=(cmd, handle, goal, started_from, made),
                                         name=f"beambots-cmd:{self.name}:{name}", daemon=True)
                    self._cmd_threads.add(t)
                    try:
                        t.start()
                    except RuntimeError as exc:  # no thread to be had: the flip is done, finish here
                        self._cmd_threads.discard(t)
                        log.error("robot %r: command %s: no thread for what follows its flip (%s); running it "
                                  "on the caller's thread", self.name, name, exc)
                        inline = True
            if inline:
                self._run_command(cmd, handle, goal, started_from, made)
            if isinstance(made, BaseException) and not isinstance(made, Exception):
                raise made  # Ctrl-C or exit on the caller's thread: the caller gets it, not a routing failure
            return handle
        t.start()
        return handle

    def _run_command(self, cmd: Command, handle: CommandHandle, goal: dict[str, Any], started_from: str,
                     made: CommandHandler | BaseException | None = None) -> None:
        """Body of a command thread (``made``: the handler, or why it could not be made,
        when the routed disarm's fast path made it on the caller's thread)."""
        value: Any = None
        exc: BaseException | None = None
        try:
            if isinstance(made, BaseException):
                raise made
            handler = made if made is not None else cmd.make_handler()
            safety = self.safety_controller.command_safety(self.name, handle)
            value = handler.run(goal, CommandContext(self, cmd, handle.cancelled, safety))
        except BaseException as e:  # the handle carries it to the caller
            exc = e
        d = type(self).definition
        with self._lock:
            self._running.pop(id(handle), None)
            self._cmd_threads.discard(threading.current_thread())
            nxt = None
            if exc is None and isinstance(value, Result):
                nxt, value = value.next_state, value.value
                if nxt is not None and nxt != IDLE and nxt not in d.custom_state_names:
                    if self._safety_state_shown(nxt):
                        nxt = None  # e.g. a disarm handler's Result(next_state="disarmed"): it is so
                    else:
                        exc = DefinitionError(f"command {cmd.name!r} returned Result(next_state={nxt!r}), "
                                              "which is not idle, a custom state or the safety state it left "
                                              "the robot in")
                        nxt = None
            if self._armed_and_staying():
                if exc is None and nxt is None:
                    nxt = cmd.next_state
                if nxt is not None:
                    self._op = nxt
                elif started_from in {s.value for s in SAFE_STATES}:
                    self._op = d.initial_state  # after a routed arm: the robot's initial state
            try:
                self._publish_op(self.operational_state)
            except SafetyError:
                pass  # forgotten (robot_down): nothing more to publish
        if exc is not None:
            log.info("robot %r: command %s failed: %r", self.name, cmd.name, exc)
        handle._finish(value, exc)

    def _safety_state_shown(self, name: str) -> bool:
        """Whether ``name`` is the robot's current safety state and that state shows
        itself as the operational state (disarmed, disarming, error)."""
        try:
            s = self.safety_controller.admission_state(self.name)
        except SafetyError:
            return False
        return name == s.value and self._op_for(s) == s.value

    def _armed_and_staying(self) -> bool:
        """In an operational safety state and not on the way out (under self._lock)."""
        try:
            return self.safety_controller.admission_state(self.name) in OPERATIONAL_STATES
        except SafetyError:
            return False  # forgotten (robot_down)


    # ----------------------------------------------------------------- pub/sub
    def subscribe(self, prefix: tuple[str, ...] = (), maxsize: int = 1024) -> Any:
        """Subscribe to this robot's messages under ``prefix`` (``("state_machine",)``...)."""
        return self.pubsub.subscribe(tuple(prefix), maxsize=maxsize)

    # -------------------------------------------------------------------- stop
    def stop(self, timeout: float | None = None) -> None:
        """Stop the robot: disarm it if armed (best effort), stop its tree, forget it.

        Idempotent. Commands still running are cancelled and joined.
        """
        if self._stopped:
            return
        self._stopping.set()
        self._teardown(disarm=self._gone is None, timeout=timeout)

    def _teardown(self, *, disarm: bool, timeout: float | None = None) -> None:
        self._operator.stop()  # first: no operator request reaches a robot being taken down
        self._stopping.set()
        ctl = self.safety_controller
        # Only our own record: after robot_down forgot us, a newer robot may own the name.
        # stop_robot refuses every arm from now and disarms per the spec's
        # controller_shutdown row. The robot stays registered until its tree has
        # stopped: a component's thread may read the state on its way out (a
        # heartbeat dropping its enable line), and must read the state the stop left.
        stopped = disarm and ctl.owns(self.name, self)
        if stopped:
            try:
                ctl.stop_robot(self.name, cause="shutdown", forget=False)
            except SafetyError as exc:
                log.error("robot %r: disarm on stop: %s", self.name, exc)
        try:
            self._stop_parts(timeout)
        finally:
            if stopped and ctl.owns(self.name, self):
                ctl.forget_stopped(self.name)  # every component has stopped: now it may go
        self._stopped = True
        self._audit.close()
        watch = self._journal_watch
        if watch is not None and watch is not threading.current_thread():
            watch.join(self.settings.disarm_timeout * 2 + 5.0)
        if self._guardian is not None:
            self._guardian.clean_stop(self.name)
        if ctl.owns(self.name, self):
            log.critical("robot %r: stopped while %s; it stays registered with the safety controller",
                         self.name, ctl.state(self.name).value)
        if self._guardian is not None:
            self._guardian.close()
        if self._journal is not None:
            self._journal.close()
        self._op_sub.close()
        self.pubsub.close()

    def _stop_parts(self, timeout: float | None) -> None:
        """The fleet link, the command threads, then the component tree (the stopping thread)."""
        # After the disarm, so the fleet sees the final state, then OFFLINE.
        self._fleet.stop()
        self.fleet_link = None
        with self._lock:
            for handle, _ in self._running.values():
                handle.cancel()
            threads = list(self._cmd_threads)
        deadline = time.monotonic() + (timeout if timeout is not None else self.settings.component_shutdown_timeout)
        me = threading.current_thread()
        for t in threads:
            if t is me:
                continue  # stop() called from a command handler: that thread finishes after us
            t.join(max(0.0, deadline - time.monotonic()))
            if t.is_alive():
                log.error("robot %r: command thread %s did not return on stop; abandoned", self.name, t.name)
        if self._root is not None:
            self._root.stop(timeout if timeout is not None else self.settings.component_shutdown_timeout * 4)

    def _journal_failed(self, error: BaseException) -> None:
        """Journal failure listener (the journal's writer thread): an armed robot whose
        records can no longer be written is disarmed (cause ``journal_lost``); every
        later arm needs a durable record, so none succeeds until the journal does."""
        ctl = self.safety_controller
        try:
            live = ctl.state(self.name) in OPERATIONAL_STATES
        except SafetyError:
            return
        if not live or self._stopping.is_set():
            return
        with self._lock:
            running = self._journal_watch
            if running is not None and running.is_alive():
                return
            log.critical("robot %r: the journal failed while armed (%s); disarming", self.name, error)
            self._journal_watch = threading.Thread(target=self._disarm_for_journal, name=f"beambots-journal-lost:"
                                                   f"{self.name}", daemon=True)
            self._journal_watch.start()

    def _disarm_for_journal(self) -> None:
        try:
            self.safety_controller.disarm(self.name, cause="journal_lost", direct=True)
        except SafetyError as exc:
            log.error("robot %r: disarm after the journal failed: %s", self.name, exc)

    def __enter__(self) -> Robot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {getattr(self, 'name', '?')}>"



_RESERVED = frozenset(n for n in dir(Robot) if not n.startswith("__")) | frozenset(
    {"name", "settings", "pubsub", "safety", "safety_controller", "definition", "topology", "commands",
     "states", "controllers", "sensors", "prearm_checks", "initial_state", "category_limits"})
