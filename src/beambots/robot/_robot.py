"""The ``Robot`` class: definition checked at class creation, runtime at ``start()``.

A running robot is a supervision tree that mirrors its definition::

    robot:<name>                    root (restarts the topology within its budget)
    └── topology                    Settings.topology_max_restarts / _seconds, rest_for_one,
        │                           also charged for every restart below it
        ├── controllers             robot-level bus owners (start first: actuators use them)
        ├── sensors                 robot-level sensors
        └── link:<root>             one supervisor per link and joint, one_for_one,
            └── joint:<j1> ...      so an elbow fault never restarts the shoulder
                                    (Settings.supervisor_max_restarts / _seconds)

The safety controller is told when the topology supervisor stops for any reason but
the robot stopping (``topology_down``: every callback runs, the robot goes to
``error``), and when the root fails (``robot_down``: the same, then the robot is
forgotten). Commands run on their own threads, owned and joined by the robot.
"""

from __future__ import annotations

import inspect
import logging
import math
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, NoReturn

from .. import operator as _operator
from .. import safety as _safety
from ..fleet import _hook as _fleet
from .._generated import (
    ADMITS_COMMANDS,
    COMMAND_REJECT,
    FAULT_STATES,
    OPERATIONAL_STATES,
    SAFE_STATES,
    Event,
    RejectCode,
    SafetyState,
    step,
)
from ..errors import CommandRejected, DefinitionError, DisarmFailed, RegistrationError, SafetyError
from ..pubsub import PubSub, Transition
from ..supervision import ChildSpec, RestartBudget, Supervisor
from ._commands import EXECUTING, IDLE, Command, CommandContext, Result
from ._components import ComponentContext
from ._definition import ComponentEntry, RobotDefinition
from ._handles import CommandHandle
from ._topology import JointDef, Link

log = logging.getLogger("beambots.robot")

#: Topic of operational-state transitions (beside the safety ones on ``("state_machine",)``).
OPERATIONAL_TOPIC = ("state_machine", "operational")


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

AUDIT_SECONDS = 1.0  # a component with a disarm must register within this


class RegistrationAudit:
    """Payload on ``("safety", "audit")``: a component with ``disarm`` did not register."""

    def __init__(self, path: tuple[str, ...], component: str, seconds: float) -> None:
        self.path = path
        self.component = component
        self.seconds = seconds

    def __repr__(self) -> str:
        return f"RegistrationAudit(path={self.path!r}, component={self.component!r})"


class _ComponentWorker:
    """Adapts a component to the supervision layer's worker protocol."""

    def __init__(self, robot: Robot, entry: ComponentEntry) -> None:
        self.robot = robot
        self.entry = entry
        self.instance: Any = None
        self.cctx: ComponentContext | None = None

    def start(self, wctx: Any) -> None:
        """Runs on the supervisor's start path; a raise is a crash."""
        d = self.entry.definition
        self.instance = d.impl()
        self.cctx = ComponentContext(options=d.options, path=self.entry.path, robot=self.robot,
                                     stopping=wctx.stopping, component=self.instance, joint=self.entry.joint)
        self.robot._component_starting(self.entry, self.instance)
        self.instance.start(self.cctx)
        # Reachable through controller()/component() only once start() returned: a
        # component still starting (or whose start raised) drives no hardware.
        self.robot._component_started(self.entry, self.instance)

    def run(self, wctx: Any) -> None:
        """Runs on the component's own thread until it returns, raises or is stopped."""
        run = getattr(self.instance, "run", None)
        if run is None:
            wctx.stopping.wait()
            return
        run(self.cctx)
        if not wctx.stopping.is_set():
            # A component whose run() returned has finished its job; it stays
            # "up" (its disarm registration is kept) until the robot stops.
            wctx.stopping.wait()

    def stop(self, wctx: Any) -> None:
        try:
            stop = getattr(self.instance, "stop", None)
            if stop is not None and self.cctx is not None:
                stop(self.cctx)
        finally:
            self.robot._component_stopped(self.entry, self.instance)


class _DirectSafety:
    """``ctx.safety`` inside a command handler: flips the state directly (no routing).

    A routed request's cause and the report of the disarm it ran travel on the
    command's handle, so the caller of ``safety.disarm(robot)`` gets that report and
    the transition records the caller's cause.
    """

    def __init__(self, robot: Robot, handle: CommandHandle) -> None:
        self._robot = robot
        self._handle = handle

    @property
    def state(self) -> _safety.SafetyState:
        return self._robot.safety_controller.state(self._robot.name)

    def arm(self) -> None:
        h = self._handle
        with h.flip_lock:
            if h.abandoned or h.cancelled.is_set():
                # The routed caller already reported this arm as failed (timeout) or the
                # command was cancelled: arming now would contradict what it was told.
                raise SafetyError(RejectCode.COMMAND_CANCELLED, f"robot {self._robot.name}: arm command "
                                  f"{h.name!r} was cancelled or given up on; not arming", robot=self._robot.name)
            try:
                self._robot.safety_controller.flip_arm(self._robot.name, cause=h.cause)
            except SafetyError as exc:
                if exc.code in _ARM_SUPERSEDED:
                    h.superseded = exc  # another arm got there first: not this command's failure
                else:
                    h.refused = exc  # a gate, a pre-arm check or the machine said no: the caller gets that code
                raise
            h.flipped = True

    def disarm(self, timeout: float | None = None) -> None:
        h = self._handle
        with h.flip_lock:
            try:
                h.report = self._robot.safety_controller.flip_disarm(
                    self._robot.name, timeout=timeout if timeout is not None else h.timeout, cause=h.cause)
            except DisarmFailed:
                h.flipped = True  # it did flip: to disarming, then to error
                raise
            except SafetyError as exc:
                if exc.code == RejectCode.IN_ERROR:
                    h.flipped = True  # it flipped; an escalation meanwhile decided error
                elif exc.code in _DISARM_SUPERSEDED:
                    h.superseded = exc  # another request is already making the robot safe
                raise
            h.flipped = True


# Rejections that mean another request already did (or is doing) what a routed
# arm/disarm asked for: not a failure of this command, so no routing event. For arm:
# the spec's rejection of arm in an operational state; for disarm: every rejection of
# disarm (already safe, already being made safe, already in error).
_ARM_SUPERSEDED = frozenset(step(s, Event.ARM).reject for s in OPERATIONAL_STATES) - {None}
_DISARM_SUPERSEDED = frozenset(step(s, Event.DISARM).reject for s in SafetyState) - {None}


class RobotSafety:
    """``robot.safety``: read the robot's safety state; arm/disarm through routing."""

    def __init__(self, robot: Robot) -> None:
        self._robot = robot

    @property
    def state(self) -> _safety.SafetyState:
        return self._robot.safety_controller.state(self._robot.name)

    @property
    def is_armed(self) -> bool:
        return self._robot.safety_controller.is_armed(self._robot.name)

    def arm(self) -> None:
        _safety.arm(self._robot)

    def disarm(self, timeout: float | None = None) -> _safety.DisarmReport:
        return _safety.disarm(self._robot, timeout=timeout)

    def motion_refused(self, path: tuple[str, ...], code: str, message: str) -> None:
        """An actuator refused a motion (``not_armed``, ``out_of_limits``...): logged at
        WARNING naming the actuator and the reason, and journaled when a journal is on.
        Called by the drivers before they raise ``MotionRefused``; never raises."""
        r = self._robot
        log.warning("robot %s: actuator %s refused a motion (%s): %s", r.name, "/".join(path), code, message)
        try:
            r.safety_controller.record(r.name, "motion_refused", path=path, code=code, message=message)
        except SafetyError:
            pass  # the robot is already forgotten: the log line above is all there is


def _command_method(command: Command):
    def method(self: Robot, **goal: Any) -> CommandHandle:
        return self.execute(command.name, **goal)

    method.__name__ = command.name
    method.__doc__ = f"Run command {command.name!r} (``robot.execute({command.name!r}, **goal)``)."
    return method


class Robot:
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
              name: str | None = None) -> Robot:
        """Start the robot: register it with the safety controller and start its tree.

        Args:
            safety_controller: the controller to register with (default: the process-wide one).
            name: the robot's name (default: the definition's, e.g. ``my_robot``).

        Raises:
            DefinitionError: called on ``Robot`` itself.
            SafetyError: a robot of that name is already running on the controller.
            Exception: a component failed to start beyond its supervisor's budget.
        """
        if cls is Robot:
            raise DefinitionError("Robot.start(): subclass Robot to define a robot")
        robot = object.__new__(cls)
        ctl = safety_controller or _safety.default_controller()
        name = name or cls.definition.name
        if name in ctl.robots():
            raise SafetyError(RejectCode.ALREADY_REGISTERED, f"robot {name!r} is already running on this safety "
                              "controller; stop it first or start this one with name=...", robot=name)
        robot._setup(ctl, name)
        try:
            robot._boot()
            # Offer the robot on the operator socket (beambots status / force-disarm);
            # an unsafe runtime folder refuses the start rather than run unreachable.
            _operator.enroll(robot)
            # The fleet link (when Settings.fleet or BEAMBOTS_FLEET_URL names one) runs on
            # its own threads and connects in the background: the start never waits on it.
            robot.fleet_link = _fleet.attach(robot)
        except BaseException:
            robot._teardown(disarm=True)
            raise
        return robot

    def _setup(self, controller: _safety.SafetyController, name: str) -> None:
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
        self._arm_in_flight = False
        self._audit_cond = threading.Condition()
        self._audit_due: dict[tuple[str, ...], tuple[float, str]] = {}
        self._root: Supervisor | None = None
        self._topology: tuple[Supervisor, threading.Event] | None = None
        self._guardian: Any = None
        self.fleet_link: Any = None
        runner = None
        validator = None
        journal = None
        recorder = None
        state_sync = None
        initial_state = None
        initial_cause = None
        added = False
        self._journal_watch: threading.Thread | None = None
        try:
            if d.settings.journal:
                from ..journal import Journal, JournalRecorder

                journal = Journal(d.settings.journal, busy_timeout=d.settings.journal_timeout)
                initial_state, initial_cause = journal.startup_state(name)
                # Without a guardian this process writes the journal; with one, the
                # guardian journals what the state sync tells it, and this process
                # writes only the arm's record, durably, before the arm takes effect.
                recorder = JournalRecorder(journal, durable_only=bool(d.settings.guardian),
                                           timeout=d.settings.journal_timeout)
                journal.add_failure_listener(self._journal_failed)
            if d.settings.guardian:
                from ..guardian import GuardianClient

                self._guardian = GuardianClient.spawn(robot=name, journal_path=d.settings.journal,
                                                      window=d.settings.guardian_window,
                                                      disarm_timeout=d.settings.disarm_timeout)
                runner = self._guardian.runner
                validator = self._guardian.validate_registration
                # Transitions and (de)registrations reach the guardian synchronously,
                # before they are published, so a robot killed right after arm() is
                # already known to the guardian as armed.
                state_sync = self._guardian.journal_proxy
            self._journal = journal
            controller.add_robot(
                name, pubsub=self.pubsub, disarm_timeout=d.settings.disarm_timeout, router=self, hooks=self,
                runner=runner, recorder=recorder, state_sync=state_sync, registration_validator=validator,
                initial_state=initial_state, initial_cause=initial_cause, handle=self)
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
            if journal is not None:
                journal.close()
            self.pubsub.close()
            raise
        self._op_lock = threading.Lock()
        self._op_seen = self.operational_state
        self._op_sub = self.pubsub.subscribe_callback(("state_machine",), self._on_safety_transition)
        self._audit_thread = threading.Thread(target=self._audit_loop, name=f"beambots-audit:{name}", daemon=True)
        self._audit_thread.start()

    def _boot(self) -> None:
        s = self.settings
        self._root = Supervisor(
            f"robot:{self.name}",
            [_subtree("topology", self._make_topology)],
            strategy="one_for_one", max_restarts=s.root_max_restarts, max_seconds=s.root_max_seconds,
            on_event=self._on_supervisor_event)
        self._root.monitor(self._on_root_stopped)
        self._root.start()

    def _make_topology(self) -> Supervisor:
        """Root's factory for the topology supervisor (runs on the root's thread).

        A topology that failed is restarted only after the controller has run every
        disarm callback and parked the robot in error: the monitor runs after the
        root is told, so the factory waits for it rather than let restarted
        components race the disarm.
        """
        prev = self._topology
        if prev is not None and not prev[1].wait(self.settings.disarm_timeout * 2 + 5.0):
            log.critical("robot %s: topology_down handling still running after %.1f s; restarting the "
                         "topology anyway", self.name, self.settings.disarm_timeout * 2 + 5.0)
        d = type(self).definition
        s = self.settings
        # One budget for the whole topology incarnation: every restart below it counts,
        # so escalation needs a bounded number of crashes at any depth.
        budget = RestartBudget("topology", s.topology_max_restarts, s.topology_max_seconds)
        children: list[ChildSpec] = []
        ctrls = [e for e in d.components if e.path[0] == "controller"]
        sens = [e for e in d.components if e.path[0] == "sensor"]
        # Bus owners first: rest_for_one restarts the actuators that use a restarted bus.
        if ctrls:
            children.append(_subtree("controllers", lambda: self._group("controllers", ctrls, budget)))
        if sens:
            children.append(_subtree("sensors", lambda: self._group("sensors", sens, budget)))
        if d.topology is not None:
            children.append(_subtree(f"link:{d.topology.name}",
                                     lambda: self._node_supervisor(d.topology, (), budget)))
        sup = Supervisor("topology", children, strategy="rest_for_one", max_restarts=s.topology_max_restarts,
                         max_seconds=s.topology_max_seconds, shared_budget=budget,
                         on_event=self._on_supervisor_event)
        handled = threading.Event()
        self._topology = (sup, handled)
        sup.monitor(lambda info: self._on_topology_stopped(info, handled))
        return sup

    def _supervisor(self, name: str, children: list[ChildSpec], budget: RestartBudget) -> Supervisor:
        """A supervisor below the topology: its own budget, and the topology's shared one."""
        s = self.settings
        return Supervisor(name, children, max_restarts=s.supervisor_max_restarts,
                          max_seconds=s.supervisor_max_seconds, shared_budget=budget,
                          on_event=self._on_supervisor_event)

    def _worker_spec(self, entry: ComponentEntry) -> ChildSpec:
        return ChildSpec(entry.path[-1], lambda: _ComponentWorker(self, entry), restart="permanent",
                         shutdown_timeout=self.settings.component_shutdown_timeout)

    def _group(self, name: str, entries: list[ComponentEntry], budget: RestartBudget) -> Supervisor:
        return self._supervisor(name, [self._worker_spec(e) for e in entries], budget)

    def _node_supervisor(self, node: Link | JointDef, prefix: tuple[str, ...], budget: RestartBudget) -> Supervisor:
        """One supervisor per link and joint, mirroring the topology."""
        path = prefix + (node.name,)
        by_path = {e.path: e for e in type(self).definition.components}
        children: list[ChildSpec] = []
        for child in node.children:
            if isinstance(child, (Link, JointDef)):
                children.append(_subtree(f"{_node_kind(child)}:{child.name}",
                                         lambda c=child: self._node_supervisor(c, path, budget)))
            else:
                children.append(self._worker_spec(by_path[path + (child.name,)]))
        return self._supervisor(f"{_node_kind(node)}:{'/'.join(path)}", children, budget)

    # ------------------------------------------------------------ supervision hooks
    def _on_topology_stopped(self, info: Any, handled: threading.Event) -> None:
        """Monitor callback (runs on the stopping topology supervisor's thread)."""
        try:
            if self._stopping.is_set() or info.normal:
                return  # the robot itself is stopping: not a failure
            log.critical("robot %s: topology supervisor stopped (%s); running every disarm callback",
                         self.name, info.reason)
            try:
                self.safety_controller.topology_down(self.name, info.reason)
            except SafetyError as exc:  # robot already forgotten
                log.error("robot %s: topology_down not applied: %s", self.name, exc)
        finally:
            handled.set()

    def _on_root_stopped(self, info: Any) -> None:
        if self._stopping.is_set() or info.normal:
            return
        log.critical("robot %s: root supervisor failed (%s); spec event robot_down, then the robot is "
                     "forgotten", self.name, info.reason)
        self._stopping.set()
        ctl = self.safety_controller
        try:
            state = ctl.state(self.name)
            self._gone = step(state, Event.ROBOT_DOWN).target or state
            ctl.robot_down(self.name, info.reason)
        except SafetyError as exc:
            log.error("robot %s: robot_down not applied: %s", self.name, exc)

    def _on_supervisor_event(self, event: Any) -> None:
        self.pubsub.publish(("supervisor", type(event).__name__), event)

    # -------------------------------------------------------------- components
    def _component_started(self, entry: ComponentEntry, instance: Any) -> None:
        with self._running_cond:
            self._instances[entry.path] = instance
            self._running_cond.notify_all()

    def _component_starting(self, entry: ComponentEntry, instance: Any) -> None:
        """The audit clock starts when start() begins (within AUDIT_SECONDS of starting)."""
        if _static_disarm(type(instance)) is not None:
            with self._audit_cond:
                self._audit_due[entry.path] = (time.monotonic() + AUDIT_SECONDS, type(instance).__qualname__)
                self._audit_cond.notify()

    def _component_stopped(self, entry: ComponentEntry, instance: Any) -> None:
        # A stopped component is no longer reachable through controller()/component():
        # nothing may drive hardware through an instance whose thread has ended.
        with self._running_cond:
            if self._instances.get(entry.path) is instance:
                del self._instances[entry.path]
            self._running_cond.notify_all()

    def wait_running(self, timeout: float | None = None) -> bool:
        """Wait until every component of the definition is running (e.g. after a restart).

        Returns:
            True when all are up, False if ``timeout`` passed first.
        """
        want = {e.path for e in type(self).definition.components}
        with self._running_cond:
            return self._running_cond.wait_for(lambda: want <= self._instances.keys(), timeout)

    def _register_component_disarm(self, cctx: ComponentContext, opts: Mapping[str, Any] | None) -> None:
        cls = type(cctx.component)
        disarm = _static_disarm(cls)
        if disarm is None:
            raise RegistrationError(f"component {'/'.join(cctx.path)} ({cls.__qualname__}) has no "
                                    "@staticmethod disarm(opts) to register", robot=self.name)
        self.safety_controller.register(self.name, cctx.path, disarm, opts)
        with self._audit_cond:
            self._audit_due.pop(cctx.path, None)

    def _audit_loop(self) -> None:
        """The registration audit (its own thread, joined on stop)."""
        with self._audit_cond:
            while not self._stopped:
                now = time.monotonic()
                for path, (due, comp) in list(self._audit_due.items()):
                    if due <= now:
                        del self._audit_due[path]
                        log.warning("robot %s: component %s (%s) implements disarm but did not register it "
                                    "within %.1f s of starting: the controller cannot make its hardware safe",
                                    self.name, "/".join(path), comp, AUDIT_SECONDS)
                        self.pubsub.publish(("safety", "audit"), RegistrationAudit(path, comp, AUDIT_SECONDS))
                wait = min((due for due, _ in self._audit_due.values()), default=now + 3600) - now
                self._audit_cond.wait(max(wait, 0.001))

    def _report_error(self, path: tuple[str, ...], error: object) -> None:
        self.safety_controller.report_error(self.name, path, error)

    def controller(self, name: str) -> Any:
        """The running robot-level controller component called ``name``.

        Raises:
            LookupError: no such controller, or it is not running right now.
        """
        inst = self._instances.get(("controller", name))
        if inst is None:
            raise LookupError(f"robot {self.name}: no running controller {name!r} "
                              f"(defined: {[c.name for c in type(self).definition.controllers]})")
        return inst

    def component(self, path: tuple[str, ...]) -> Any:
        """The running component instance at ``path`` (LookupError if none)."""
        inst = self._instances.get(tuple(path))
        if inst is None:
            raise LookupError(f"robot {self.name}: no running component at {'/'.join(path)}")
        return inst

    def emergency_disarm(self, *, cause: str = "estop", reason: object = None,
                         timeout: float | None = None) -> None:
        """Disarm now, directly (no command routing): for e-stops and watchdogs.

        Does nothing when the robot is not armed. Runs on the caller's thread.
        """
        if self.safety_controller.state(self.name) not in OPERATIONAL_STATES:
            return
        log.warning("robot %s: emergency disarm (%s) %s", self.name, cause, reason or "")
        try:
            self.safety_controller.flip_disarm(self.name, timeout=timeout, cause=cause)
        except SafetyError as exc:
            # Another request got there first (or escalated meanwhile): the robot is
            # already leaving armed, which is all an emergency disarm asks for.
            if exc.code not in _DISARM_SUPERSEDED | {RejectCode.IN_ERROR}:
                raise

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

    def _execute(self, name: str, goal: dict[str, Any], *, cause: str = "command",
                 timeout: float | None = None) -> CommandHandle:
        d = type(self).definition
        try:
            cmd = d.command(name)
        except KeyError:
            raise CommandRejected(RejectCode.UNKNOWN_COMMAND, f"robot {self.name}: unknown command {name!r} "
                                  f"(commands: {', '.join(d.command_names) or 'none'})", command=name) from None
        with self._lock:
            if self._stopping.is_set():
                raise CommandRejected(RejectCode.STOPPING, f"robot {self.name}: stopping; command {name!r} "
                                      "refused", command=name)
            # Admission is the spec's: the state a transition under way leads to (set
            # before its first action) or the state, and its refusal code
            # (invariant no_command_while_disarming).
            s = self.safety_controller.admission_state(self.name)
            if s not in ADMITS_COMMANDS:
                raise CommandRejected(COMMAND_REJECT[s], f"robot {self.name} is {s.value}; command {name!r} "
                                      f"refused ({COMMAND_REJECT[s].value})", command=name)
            op = self._op_for(s)
            # "executing" is shown over the state a command started in. The disarm
            # command is the safety path: it is admitted by that underlying state too,
            # so a motion in progress never turns a disarm into an escalation.
            underlying = s.value if s in SAFE_STATES else self._op
            admitted = op in cmd.allowed_states or (
                cmd.is_disarm and op == EXECUTING and underlying in cmd.allowed_states)
            if not admitted:
                raise CommandRejected(RejectCode.NOT_ALLOWED, f"robot {self.name}: command {name!r} is not "
                                      f"allowed in state {op!r} (allowed: {', '.join(cmd.allowed_states)})",
                                      command=name)
            limit = d.category_limits.get(cmd.category, 1)
            busy = sum(1 for _, c in self._running.values() if c.category == cmd.category)
            # The flagged arm/disarm commands are the safety path: a concurrency limit
            # must never stand between a running motion and its disarm.
            if busy >= limit and not (cmd.is_arm or cmd.is_disarm):
                raise CommandRejected(RejectCode.BUSY, f"robot {self.name}: command {name!r} refused: category "
                                      f"{cmd.category!r} already runs {busy} of {limit}", command=name)
            handle = CommandHandle(name, cause=cause, timeout=timeout)
            started_from = underlying if op == EXECUTING else op
            self._running[id(handle)] = (handle, cmd)
            t = threading.Thread(target=self._run_command, args=(cmd, handle, goal, started_from),
                                 name=f"beambots-cmd:{self.name}:{name}", daemon=True)
            self._cmd_threads.add(t)
            self._publish_op(op)  # catch up with a safety transition not yet followed
            self._publish_op(EXECUTING)
        t.start()
        return handle

    def _run_command(self, cmd: Command, handle: CommandHandle, goal: dict[str, Any], started_from: str) -> None:
        """Body of a command thread."""
        value: Any = None
        exc: BaseException | None = None
        try:
            handler = cmd.make_handler()
            value = handler.run(goal, CommandContext(self, cmd, handle.cancelled, _DirectSafety(self, handle)))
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
            log.info("robot %s: command %s failed: %r", self.name, cmd.name, exc)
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

    # ----------------------------------------------------------------- router
    # The Router and RobotHooks seams of the safety controller: arm/disarm routed
    # through the flagged commands (docs/design.md "The flow of a disarm request").
    @property
    def routes_arm(self) -> bool:
        return type(self).definition.arm_command is not None

    @property
    def routes_disarm(self) -> bool:
        return type(self).definition.disarm_command is not None

    def prearm_blockers(self) -> list[str]:
        """Every failing pre-arm check's reason (all of them, not the first)."""
        reasons: list[str] = []
        for check in type(self).definition.prearm_checks:
            label = getattr(check, "__name__", repr(check))
            try:
                r = check(self)
            except Exception as exc:  # a broken check blocks arming; never passes silently
                reasons.append(f"{label}: raised {type(exc).__name__}: {exc}")
                continue
            if r is None or r is True:
                continue
            reasons.append(f"{label}: {'failed' if r is False else r}")
        return reasons

    def route_arm(self, timeout: float | None, cause: str) -> None:
        cmd = type(self).definition.arm_command
        assert cmd is not None
        with self._lock:
            # Two routed arms at once: the second is not a failure of the arm command
            # (it would find the robot "executing"); it is told an arm is in flight.
            if self._arm_in_flight:
                raise SafetyError(RejectCode.BUSY, f"robot {self.name}: an arm command is already running",
                                  robot=self.name)
            self._arm_in_flight = True
        try:
            self._route(cmd, Event.ARM, timeout, cause)
        finally:
            with self._lock:
                self._arm_in_flight = False

    def route_disarm(self, timeout: float, cause: str) -> _safety.DisarmReport:
        cmd = type(self).definition.disarm_command
        assert cmd is not None
        ctl = self.safety_controller
        if ctl.is_stopping(self.name):
            # The stop disarms the robot itself and command supervision is going down:
            # join that disarm instead of failing for want of a command.
            return ctl.await_stop(self.name, _wait_for(timeout))
        handle = self._route(cmd, Event.DISARM, timeout, cause)
        if handle is None:
            return ctl.await_stop(self.name, _wait_for(timeout))
        report = handle.report
        if report is None:  # the handler flipped, then something else ran the callbacks
            report = ctl.last_report(self.name)
        assert report is not None
        return report

    def _route(self, cmd: Command, event: Event, timeout: float | None, cause: str) -> CommandHandle | None:
        """Run flagged command ``cmd`` for ``event``; its handler flips the state.

        Returns:
            The finished handle, or None when a disarm met the robot stopping.
        """
        ctl = self.safety_controller
        before_flip = Event.ARM_COMMAND_FAILED if event is Event.ARM else Event.DISARM_COMMAND_FAILED
        # The machine answers first: a request it rejects never runs a command
        # (``safety.arm`` on an armed robot is ``already_armed``, not a routing failure).
        state = ctl.state(self.name)
        reject = step(state, event).reject
        if reject is not None:
            raise SafetyError(reject, f"robot {self.name}: {event.value} refused in state {state}: "
                              f"{reject.value}", robot=self.name)
        if event is Event.ARM:
            # Pre-arm checks refuse before the arm command runs, with every reason at once.
            # They run again at the flip: conditions can change while the arm command
            # works (homing takes seconds; a battery sags), and the flip is what makes
            # hardware live.
            blockers = self.prearm_blockers()
            if blockers:
                raise SafetyError(RejectCode.PREARM_FAILED, f"robot {self.name}: cannot arm: {'; '.join(blockers)}",
                                  robot=self.name, reason=blockers)
        goal = {"timeout": timeout} if event is Event.DISARM and timeout is not None else {}
        try:
            handle = self._execute(cmd.name, goal, cause=cause, timeout=timeout if event is Event.DISARM else None)
        except CommandRejected as exc:
            if exc.code == RejectCode.STOPPING:
                if event is Event.DISARM:
                    return None  # the stop's own disarm answers (route_disarm)
                raise SafetyError(RejectCode.STOPPING, f"robot {self.name}: arm refused: {exc}", robot=self.name,
                                  reason=exc) from exc
            if exc.code in COMMAND_REJECT.values():
                # Another request put the robot where it admits no command since the
                # check above: its outcome stands; answer with the machine's code.
                now = ctl.admission_state(self.name)
                code = step(now, event).reject or exc.code
                raise SafetyError(code, f"robot {self.name}: {event.value} refused: {exc}", robot=self.name,
                                  reason=exc) from exc
            self._routing_failed(before_flip, cmd, exc, "refused before the flip")
        wait = cmd.timeout if cmd.timeout is not None else _wait_for(timeout)
        if wait is not None and not math.isfinite(wait):
            wait = None  # Command(timeout=inf): threading accepts only a finite wait
        try:
            handle.result(wait)
        except BaseException as exc:
            with handle.flip_lock:  # waits for a flip in progress, so it is classified right
                if not handle.flipped:
                    handle.abandoned = True
            if isinstance(exc, TimeoutError):
                handle.cancel()
            if handle.superseded is not None:
                if event is Event.DISARM and ctl.is_stopping(self.name):
                    return None  # superseded by the stop's own disarm: it answers
                raise handle.superseded from exc
            if handle.refused is not None and not handle.flipped:
                raise handle.refused from exc
            if not handle.flipped:
                self._routing_failed(before_flip, cmd, exc, "failed before the flip")
            ctl.fire_routing(self.name, Event.COMMAND_FAILED_AFTER_FLIP, cause=cause, reason=exc)
            raise
        if not handle.flipped:
            if event is Event.DISARM and ctl.is_stopping(self.name):
                return None
            self._routing_failed(before_flip, cmd, "returned without flipping the safety state", "did not flip")
        return handle

    def _routing_failed(self, event: Event, cmd: Command, reason: object, what: str) -> NoReturn:
        """A flagged command failed before its flip: fire ``event`` and raise its code."""
        message = f"robot {self.name}: {cmd.name!r} command {what}: {reason!r}"
        code = RejectCode(event.value)
        try:
            self.safety_controller.fire_routing(self.name, event, cause="command", reason=reason)
        except SafetyError as exc:
            # arm_command_failed is always a rejection (state unchanged); say it plainly.
            raise SafetyError(code, message, robot=self.name, reason=reason) from exc
        raise SafetyError(code, message, robot=self.name, reason=reason) from (
            reason if isinstance(reason, BaseException) else None)

    def cancel_commands(self) -> None:
        """Action ``cancel_commands``: a transition is leaving the operational state.

        Runs under the controller's write lock for this robot; only sets events.
        """
        with self._lock:
            self._op = type(self).definition.initial_state
            for handle, cmd in list(self._running.values()):
                if cmd.handler_cls.cancel_on_disarm:
                    handle.cancel()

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
        _operator.withdraw(self)
        self._stopping.set()
        ctl = self.safety_controller
        # Only our own record: after robot_down forgot us, a newer robot may own the name.
        # stop_robot refuses every arm from now, disarms per the spec's
        # controller_shutdown row and forgets the robot once it is safe.
        if disarm and ctl.owns(self.name, self):
            try:
                ctl.stop_robot(self.name, cause="shutdown")
            except SafetyError as exc:
                log.error("robot %s: disarm on stop: %s", self.name, exc)
        # After the disarm, so the fleet sees the final state, then OFFLINE.
        _fleet.detach(self.fleet_link)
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
                log.error("robot %s: command thread %s did not return on stop; abandoned", self.name, t.name)
        if self._root is not None:
            self._root.stop(timeout if timeout is not None else self.settings.component_shutdown_timeout * 4)
        with self._audit_cond:
            self._stopped = True
            self._audit_cond.notify_all()
        if self._audit_thread is not threading.current_thread():
            self._audit_thread.join(5.0)
        watch = self._journal_watch
        if watch is not None and watch is not threading.current_thread():
            watch.join(self.settings.disarm_timeout * 2 + 5.0)
        if self._guardian is not None:
            self._guardian.clean_stop(self.name)
        if ctl.owns(self.name, self):
            log.critical("robot %s: stopped while %s; it stays registered with the safety controller",
                         self.name, ctl.state(self.name).value)
        if self._guardian is not None:
            self._guardian.close()
        if self._journal is not None:
            self._journal.close()
        self._op_sub.close()
        self.pubsub.close()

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
            log.critical("robot %s: the journal failed while armed (%s); disarming", self.name, error)
            self._journal_watch = threading.Thread(target=self._disarm_for_journal, name=f"beambots-journal-lost:"
                                                   f"{self.name}", daemon=True)
            self._journal_watch.start()

    def _disarm_for_journal(self) -> None:
        try:
            self.safety_controller.disarm(self.name, cause="journal_lost", direct=True)
        except SafetyError as exc:
            log.error("robot %s: disarm after the journal failed: %s", self.name, exc)

    def __enter__(self) -> Robot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {getattr(self, 'name', '?')}>"


def _wait_for(timeout: float | None) -> float | None:
    """How long a routed caller waits for its command: the disarm timeout plus a
    margin, or forever for no (or an infinite) timeout."""
    if timeout is None or not math.isfinite(timeout):
        return None
    return timeout + 1.0


def _subtree(child_id: str, factory: Any) -> ChildSpec:
    # Supervisor children get no shutdown timeout: their own children's bound them (OTP).
    return ChildSpec(child_id, factory, restart="permanent", shutdown_timeout=None)


def _node_kind(node: Link | JointDef) -> str:
    return "link" if isinstance(node, Link) else "joint"


def _static_disarm(cls: type) -> Any:
    try:
        attr = inspect.getattr_static(cls, "disarm")
    except AttributeError:
        return None
    if isinstance(attr, staticmethod):
        return getattr(cls, "disarm")
    return None


_RESERVED = frozenset(n for n in dir(Robot) if not n.startswith("__")) | frozenset(
    {"name", "settings", "pubsub", "safety", "safety_controller", "definition", "topology", "commands",
     "states", "controllers", "sensors", "prearm_checks", "initial_state", "category_limits"})
