"""Arm/disarm routed through a robot's flagged commands: the routing policy, in front of the engine.

``safety.arm(robot)`` on a robot with an arm-flagged command runs that command, and its
handler flips the state with ``ctx.safety.arm()`` (:class:`DirectSafety`); likewise for
disarm. Everything that decides is here (docs/design.md "The flow of a disarm request"):

* whether a request is routed (:func:`routes`), and a routed disarm that meets a stop
  under way joining that stop's disarm;
* the machine answers first (a request it rejects never runs a command), and pre-arm
  checks refuse before the arm command runs and again at the flip;
* the fast path: a disarm handler that ``flips_first`` is flipped on the caller's
  thread (docs/safety-runtime.md "The routed disarm's fast path");
* waiting for the command (:func:`wait_for`), and classifying its failure as before
  or after its flip, under the handle's ``flip_lock``; a flip that another request
  superseded (:data:`ARM_SUPERSEDED`, :data:`DISARM_SUPERSEDED`) or that was refused;
* firing the spec's routing events (``arm_command_failed``, ``disarm_command_failed``,
  ``command_failed_after_flip``) straight into the step engine.

The robot runtime contributes only what is its own, through
:class:`~._seams.CommandLauncher`: which command is flagged, its pre-arm checks, and
launching a command on its thread. Flips go to :mod:`._arming` and the controller's
direct disarm, never back out through the robot.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, NoReturn

from beambots._generated import COMMAND_REJECT, OPERATIONAL_STATES, Event, RejectCode, SafetyState, step
from beambots.errors import CommandRejected, DisarmFailed, SafetyError

from . import _arming
from ._engine import Engine
from ._executor import DisarmReport
from ._record import RobotRecord
from ._seams import CommandLauncher, FlaggedCommand, RoutedHandle

if TYPE_CHECKING:
    from ._controller import SafetyController

__all__ = ["ARM_SUPERSEDED", "DISARM_SUPERSEDED", "DirectSafety", "Routing", "routes", "wait_for"]

# Rejections that mean another request already did (or is doing) what a routed
# arm/disarm asked for: not a failure of this command, so no routing event. For arm:
# the spec's rejection of arm in an operational state; for disarm: every rejection of
# disarm (already safe, already being made safe, already in error).
ARM_SUPERSEDED = frozenset(step(s, Event.ARM).reject for s in OPERATIONAL_STATES) - {None}
DISARM_SUPERSEDED = frozenset(step(s, Event.DISARM).reject for s in SafetyState) - {None}


def wait_for(timeout: float | None) -> float | None:
    """How long a routed caller waits for its command: the disarm timeout plus a
    margin, or forever for no (or an infinite) timeout."""
    if timeout is None or not math.isfinite(timeout):
        return None
    return timeout + 1.0


def _join_wait(timeout: float) -> float | None:
    """How long a routed disarm waits for a stop's disarm: the disarm timeout plus a
    margin, or forever for an infinite timeout."""
    return timeout + 1.0 if math.isfinite(timeout) else None


def _flagged(rec: RobotRecord, event: Event) -> tuple[CommandLauncher, FlaggedCommand] | None:
    launcher = rec.launcher
    if launcher is None:
        return None
    cmd = launcher.routed_arm_command if event is Event.ARM else launcher.routed_disarm_command
    return None if cmd is None else (launcher, cmd)


def routes(rec: RobotRecord, event: Event) -> bool:
    """The routing decision: the robot has a flagged command for ``event`` (arm or
    disarm), so the request runs it instead of flipping."""
    return _flagged(rec, event) is not None


class Routing:
    """A controller's routing: the policy of routed requests and of the flips their
    commands make. One per :class:`~._controller.SafetyController`, which hands it the
    step engine, its own record lookup and direct disarm, and its rule for a cause."""

    def __init__(self, controller: SafetyController, engine: Engine, check_cause: Callable[[object], str]) -> None:
        self._ctl = controller
        self._engine = engine
        self._check_cause = check_cause
        self._lock = threading.Lock()  # guards `_arming` only
        self._arming: set[RobotRecord] = set()  # robots with a routed arm in flight

    # ------------------------------------------------------------ requests
    def arm(self, rec: RobotRecord, timeout: float | None, cause: str) -> None:
        """Run the robot's flagged arm command and wait for it; its flip records ``cause``.

        Runs on the caller's thread, never under a controller lock.

        Raises:
            SafetyError: with a code from the spec (``arm_command_failed``, ``busy``,
                the flip's own refusal, ...).
        """
        flagged = _flagged(rec, Event.ARM)
        assert flagged is not None
        # The checks that need no command refuse at once, before one runs.
        _arming.check_arm(rec, reserve=False)
        with self._lock:
            # Two routed arms at once: the second is not a failure of the arm command
            # (it would find the robot "executing"); it is told an arm is in flight.
            if rec in self._arming:
                raise SafetyError(RejectCode.BUSY, f"robot {rec.name!r}: an arm command is already running",
                                  robot=rec.name)
            self._arming.add(rec)
        try:
            self._route(rec, *flagged, Event.ARM, timeout, cause)
        finally:
            with self._lock:
                self._arming.discard(rec)

    def disarm(self, rec: RobotRecord, timeout: float, cause: str) -> DisarmReport:
        """Run the robot's flagged disarm command and return the report of the disarm
        it performed (docs/safety-runtime.md "The routed disarm's fast path").

        A stop under way disarms the robot itself and command supervision is going
        down: the request joins that disarm instead of failing for want of a command
        (N3 of docs/concurrency.md). ``rec`` is held from here, so a stop that forgets
        the robot meanwhile still answers with its outcome.

        Raises:
            DisarmFailed: a callback failed; SafetyError: a code from the spec.
        """
        flagged = _flagged(rec, Event.DISARM)
        assert flagged is not None
        if rec.stopping:
            return self._ctl._join_stop(rec, _join_wait(timeout))
        handle = self._route(rec, *flagged, Event.DISARM, timeout, cause)
        if handle is None:
            return self._ctl._join_stop(rec, _join_wait(timeout))
        report = handle.report
        if report is None:  # the handler flipped, then something else ran the callbacks
            report = self._ctl.last_report(rec.name)
        assert report is not None
        return report

    # ------------------------------------------------------- the flips
    def flip_arm(self, robot: str, cause: str, still_wanted: Callable[[], bool]) -> None:
        """The arm command's flip (``ctx.safety.arm()``): the direct arm."""
        rec = self._ctl._rec(robot)
        _arming.arm(rec, self._engine, self._check_cause(cause), still_wanted)

    def flip_disarm(self, robot: str, timeout: float | None, cause: str) -> DisarmReport:
        """The disarm command's flip (``ctx.safety.disarm()``): the direct disarm."""
        rec = self._ctl._rec(robot)
        return self._ctl._disarm(rec, self._ctl._timeout(rec, timeout), self._check_cause(cause))

    # -------------------------------------------------------- internals
    def _stop_begun(self, name: str) -> bool:
        """The controller's stop of the robot has begun (a robot the stop already
        forgot counts: its disarm is what the disarm request joins)."""
        try:
            return self._ctl.is_stopping(name)
        except SafetyError:
            return True

    def _route(self, rec: RobotRecord, launcher: CommandLauncher, cmd: FlaggedCommand, event: Event,
               timeout: float | None, cause: str) -> RoutedHandle | None:
        """Run flagged command ``cmd`` for ``event``; its handler flips the state.

        Returns:
            The finished handle, or None when a disarm met the robot stopping.
        """
        ctl, name = self._ctl, rec.name
        before_flip = Event.ARM_COMMAND_FAILED if event is Event.ARM else Event.DISARM_COMMAND_FAILED
        # The machine answers first: a request it rejects never runs a command
        # (``safety.arm`` on an armed robot is ``already_armed``, not a routing failure).
        state = ctl.state(name)
        reject = step(state, event).reject
        if reject is not None:
            # Worded as the controller words the same refusal of a direct request.
            raise SafetyError(reject, f"robot {name!r}: cannot {event.value} while {state.value} "
                              f"({reject.value})", robot=name)
        if event is Event.ARM:
            # Pre-arm checks refuse before the arm command runs, with every reason at once.
            # They run again at the flip: conditions can change while the arm command
            # works (homing takes seconds; a battery sags), and the flip is what makes
            # hardware live.
            blockers = list(launcher.prearm_blockers())
            if blockers:
                raise SafetyError(RejectCode.PREARM_FAILED, f"robot {name!r}: cannot arm: {'; '.join(blockers)}",
                                  robot=name, reason=blockers)
        goal = {"timeout": timeout} if event is Event.DISARM and timeout is not None else {}
        try:
            # The fast path: a handler that flips first is flipped by the launch, on
            # the caller's thread, before its command thread exists (docs/safety-runtime.md).
            handle = launcher.launch_routed(cmd.name, goal, cause=cause,
                                            timeout=timeout if event is Event.DISARM else None,
                                            first=event is Event.DISARM and cmd.flips_first)
        except CommandRejected as exc:
            if exc.code == RejectCode.STOPPING:
                if event is Event.DISARM:
                    return None  # the stop's own disarm answers (disarm)
                raise SafetyError(RejectCode.STOPPING, f"robot {name!r}: arm refused: {exc}", robot=name,
                                  reason=exc) from exc
            if exc.code == RejectCode.BUSY:
                # Only an arm is refused busy at admission (a command in flight; the
                # flagged commands have no category limit): nothing failed.
                raise SafetyError(RejectCode.BUSY, f"robot {name!r}: {event.value} refused: {exc}",
                                  robot=name, reason=exc) from exc
            if exc.code in COMMAND_REJECT.values():
                # Another request put the robot where it admits no command since the
                # check above: its outcome stands; answer with the machine's code.
                now = ctl.admission_state(name)
                code = step(now, event).reject or exc.code
                raise SafetyError(code, f"robot {name!r}: {event.value} refused: {exc}", robot=name,
                                  reason=exc) from exc
            self._failed(name, before_flip, cmd, exc, "refused before the flip", cause)
        wait = cmd.timeout if cmd.timeout is not None else wait_for(timeout)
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
                if event is Event.DISARM and self._stop_begun(name):
                    return None  # superseded by the stop's own disarm: it answers
                raise handle.superseded from exc
            if handle.refused is not None and not handle.flipped:
                raise handle.refused from exc
            if not handle.flipped:
                if event is Event.DISARM and self._stop_begun(name):
                    # The stop's own disarm overtook the command (a late flip finds the
                    # robot forgotten): that disarm answers, as for a superseded flip.
                    return None
                self._failed(name, before_flip, cmd, exc, "failed before the flip", cause)
            self._fire(name, Event.COMMAND_FAILED_AFTER_FLIP, cause, exc)
            raise
        if not handle.flipped:
            if event is Event.DISARM and self._stop_begun(name):
                return None
            self._failed(name, before_flip, cmd, "returned without flipping the safety state", "did not flip", cause)
        return handle

    def _fire(self, name: str, event: Event, cause: str, reason: object) -> None:
        """Fire routing event ``event`` into the step engine, as
        :meth:`~._controller.SafetyController.fire_routing` would."""
        rec = self._ctl._rec(name)
        self._engine.fire(rec, event, cause, timeout=rec.timeout, reason=reason)

    def _failed(self, name: str, event: Event, cmd: FlaggedCommand, reason: object, what: str,
                cause: str) -> NoReturn:
        """A flagged command failed before its flip: fire ``event`` (with the request's
        ``cause``, so the front end that asked is what the journal names) and raise its code."""
        message = f"robot {name!r}: {cmd.name!r} command {what}: {reason!r}"
        code = RejectCode(event.value)
        try:
            self._fire(name, event, cause, reason)
        except SafetyError as exc:
            # arm_command_failed is always a rejection (state unchanged); say it plainly.
            raise SafetyError(code, message, robot=name, reason=reason) from exc
        raise SafetyError(code, message, robot=name, reason=reason) from (
            reason if isinstance(reason, BaseException) else None)


class DirectSafety:
    """``ctx.safety`` inside a command handler: flips the state directly (no routing).

    A routed request's cause and the report of the disarm it ran travel on the
    command's handle, so the caller of ``safety.disarm(robot)`` gets that report and
    the transition records the caller's cause. Made by
    :meth:`~._controller.SafetyController.command_safety` for each command the robot
    runtime runs (routed or not).
    """

    def __init__(self, routing: Routing, controller: SafetyController, robot: str, handle: RoutedHandle) -> None:
        self._routing = routing
        self._ctl = controller
        self._robot = robot
        self._handle = handle

    @property
    def state(self) -> SafetyState:
        return self._ctl.state(self._robot)

    def arm(self) -> None:
        h = self._handle
        with h.flip_lock:
            if h.abandoned or h.cancelled.is_set():
                # The routed caller already reported this arm as failed (timeout) or the
                # command was cancelled: arming now would contradict what it was told.
                raise SafetyError(RejectCode.COMMAND_CANCELLED, f"robot {self._robot!r}: arm command "
                                  f"{h.name!r} was cancelled or given up on; not arming", robot=self._robot)
            try:
                self._routing.flip_arm(
                    self._robot, h.cause,
                    # Checked again under the write lock: cancel_commands sets `cancelled`
                    # under that lock, not under flip_lock.
                    lambda: not (h.abandoned or h.cancelled.is_set()))
            except SafetyError as exc:
                if exc.code in ARM_SUPERSEDED:
                    h.superseded = exc  # another arm got there first: not this command's failure
                else:
                    h.refused = exc  # a gate, a pre-arm check or the machine said no: the caller gets that code
                raise
            h.flipped = True

    def disarm(self, timeout: float | None = None) -> None:
        h = self._handle
        pre = h.preflip
        if pre is not None:
            # The routed disarm already made this flip on the caller's thread, with the
            # routed timeout (a ``flips_first`` handler): its outcome, once.
            h.preflip = None
            if pre[0] is not None:
                raise pre[0]
            return
        with h.flip_lock:
            try:
                h.report = self._routing.flip_disarm(self._robot, timeout if timeout is not None else h.timeout,
                                                     h.cause)
            except DisarmFailed:
                h.flipped = True  # it did flip: to disarming, then to error
                raise
            except SafetyError as exc:
                if exc.code == RejectCode.IN_ERROR:
                    h.flipped = True  # it flipped; an escalation meanwhile decided error
                elif exc.code in DISARM_SUPERSEDED:
                    h.superseded = exc  # another request is already making the robot safe
                raise
            h.flipped = True

    def flip_first(self) -> None:
        """The routed disarm's fast path: flip now, on the caller's thread, and keep the
        outcome for the handler's first :meth:`disarm` (its exception included)."""
        try:
            self.disarm()
        except Exception as exc:  # the handler raises it on its own thread
            self._handle.preflip = (exc,)
        else:
            self._handle.preflip = (None,)
        # KeyboardInterrupt / SystemExit on the caller's thread propagate to the caller
        # (the robot's launch finishes the command first), as they would from a direct disarm.
