"""One robot's record inside the safety controller, and how callers name a robot.

The record is shared by the controller (lifecycle, reads, gates, registration, stop),
the step engine (:mod:`._engine`) and the announcer (:mod:`._announce`); it holds
data only. ``state`` is a plain attribute, read without a lock; every write happens
under ``lock``.
"""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING, Any, Protocol, TypeAlias, runtime_checkable

from beambots._generated import SafetyState
from beambots.pubsub import PubSub

from ._announce import Announcer, FanOut
from ._executor import DisarmReport, Runner
from ._gates import ArmGate
from ._registry import Registry, Validator
from ._seams import CommandLauncher, Launching, Recorder, RobotHooks, StateSync

if TYPE_CHECKING:
    from ._controller import SafetyController

__all__ = ["Named", "RobotRecord", "RobotRef"]


@runtime_checkable
class Named(Protocol):
    """Anything passed as a robot that is not its name: the running Robot, say."""

    name: str


#: What every controller method takes as ``robot``: its name or an object with a str ``.name``.
RobotRef: TypeAlias = "str | Named"


class RobotRecord:
    """Per-robot record. ``state`` is read without a lock (a plain attribute)."""

    __slots__ = ("name", "state", "lock", "owner", "driver", "registry", "pubsub", "timeout", "launcher",
                 "hooks", "runner", "recorder", "sync", "causes", "acknowledged", "run_id", "run_done",
                 "last_report", "leaving", "gates", "stopping", "stop_done", "stop_report", "arming",
                 "handle", "controller", "launch", "announcer")

    def __init__(self, name: str, state: SafetyState, pubsub: PubSub, timeout: float,
                 launcher: CommandLauncher | None, hooks: RobotHooks | None, runner: Runner,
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
        self.launcher = launcher
        self.hooks = hooks
        self.runner = runner
        # Decided once: an isinstance against a runtime-checkable protocol costs
        # microseconds, too much on every disarm.
        self.launch = runner.launch if isinstance(runner, Launching) else None
        self.recorder = recorder
        self.sync = sync
        # The one seam every announcement goes through (guardian, journal, log, pubsub);
        # its sinks are fixed when the robot is added, like `recorder` and `sync`.
        self.announcer: Announcer = FanOut(name, pubsub, recorder, sync)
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
