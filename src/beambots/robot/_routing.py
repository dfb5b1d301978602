"""The robot's side of arm/disarm routed through its flagged commands.

``safety.arm(robot)`` / ``safety.disarm(robot)`` on a robot with a flagged command are
routed by the safety layer (``beambots.safety._routing``: the decision, the fast path,
the classification of a failure before or after the flip, the routing events). What
it asks of the robot is what is the robot's own, through the
:class:`~beambots.safety.CommandLauncher` seam that :class:`CommandRouting` implements:
which command is flagged (and whether its handler ``flips_first``), the pre-arm
checks, and launching a command on its thread (:meth:`Robot._execute
<beambots.robot.Robot._execute>`: admission, ``CommandRejected`` codes). Beside it,
the :class:`~beambots.safety.RobotHooks` action ``cancel_commands``.
:class:`CommandRouting` is a part of :class:`~beambots.robot.Robot`.
"""

from __future__ import annotations

import logging
import threading
from typing import TYPE_CHECKING, Any, ClassVar, cast

from .. import safety as _safety
from ..errors import SafetyError
from ._commands import Command, CommandHandler
from ._handles import CommandHandle

if TYPE_CHECKING:
    from ._definition import RobotDefinition
    from ._robot import Robot

log = logging.getLogger("beambots.robot")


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
        log.warning("robot %r: actuator %s refused a motion (%s): %s", r.name, "/".join(path), code, message)
        try:
            r.safety_controller.record(r.name, "motion_refused", path=path, code=code, message=message)
        except SafetyError:
            pass  # the robot is already forgotten: the log line above is all there is


class CommandRouting:
    """The CommandLauncher and RobotHooks seams of the safety controller, for a robot."""

    # What this part uses of the robot it belongs to (set by ``Robot._setup``), declared
    # so the type checker sees one contract instead of attributes appearing from nowhere.
    definition: ClassVar[RobotDefinition]
    name: str
    safety_controller: _safety.SafetyController
    _lock: threading.RLock
    _op: str
    _running: dict[int, tuple[CommandHandle, Command]]

    def _robot(self) -> Robot:
        """This part as the robot it is part of (``Robot`` is its only subclass)."""
        return cast("Robot", self)

    # --------------------------------------------------------- launcher
    # The CommandLauncher seam: what routing asks of the robot (docs/design.md "The
    # flow of a disarm request"); the policy is the safety layer's.
    @property
    def routed_arm_command(self) -> Command | None:
        return type(self).definition.arm_command

    @property
    def routed_disarm_command(self) -> Command | None:
        return type(self).definition.disarm_command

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

    def launch_routed(self, name: str, goal: dict[str, Any], *, cause: str, timeout: float | None,
                      first: bool) -> CommandHandle:
        """Admit flagged command ``name`` and start it (``first``: the fast path, its
        handler made and flipped on this thread before its command thread exists)."""
        return self._robot()._execute(name, goal, cause=cause, timeout=timeout,
                                      first=self._flip_first if first else None)

    def _flip_first(self, cmd: Command, handle: CommandHandle) -> CommandHandler:
        """The fast path (a ``flips_first`` disarm handler), on the caller's thread,
        after admission: make the handler (a failure here fails the command before
        its flip, as it would on its thread), then flip through its ``ctx.safety``."""
        handler = cmd.make_handler()
        self.safety_controller.command_safety(self.name, handle).flip_first()
        return handler

    def cancel_commands(self) -> None:
        """Action ``cancel_commands``: a transition is leaving the operational state.

        Runs under the controller's write lock for this robot; only sets events.
        """
        with self._lock:
            self._op = type(self).definition.initial_state
            for handle, cmd in list(self._running.values()):
                if cmd.handler_cls.cancel_on_disarm:
                    handle.cancel()
