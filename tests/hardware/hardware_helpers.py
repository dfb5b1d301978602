"""A tiny running-robot stand-in: the boundary the hardware layer talks to.

Drivers see ``ctx.robot.name``, ``.safety`` (``.state``, ``.is_armed``),
``.controller(name)``, ``.emergency_disarm(cause=, reason=)``, ``.pubsub`` and the
registration/report hooks ComponentContext calls. Registration checks what the
guardian needs (opts JSON, disarm importable by path) so a driver that would break
the guardian fails here.
"""

from __future__ import annotations

import importlib
import json
import threading
from typing import Any

from beambots.pubsub import PubSub
from beambots.robot._components import ComponentContext


class FakeSafety:
    def __init__(self) -> None:
        self.state = "disarmed"

    @property
    def is_armed(self) -> bool:
        return self.state == "armed"


class FakeSettings:
    # Generous: the simulators share two loaded cores, so tests use long reply
    # timeouts, and the bus refuses ids x reply_timeout beyond 80% of this.
    disarm_timeout = 30.0


class FakeSafetyController:
    """The arm-gate seam of the safety controller (records the gates)."""

    def __init__(self) -> None:
        self.gates: list[Any] = []

    def add_arm_gate(self, robot: str, gate: Any) -> None:
        if gate not in self.gates:
            self.gates.append(gate)

    def remove_arm_gate(self, robot: str, gate: Any) -> None:
        self.gates = [g for g in self.gates if g is not gate]

    def arm_blockers(self) -> list[Any]:
        return [b for g in self.gates for b in g.arm_blockers()]


class FakeRobot:
    def __init__(self, name: str = "bot") -> None:
        self.name = name
        self.settings = FakeSettings()
        self.safety_controller = FakeSafetyController()
        self.safety = FakeSafety()
        self.pubsub = PubSub()
        self.controllers: dict[str, Any] = {}
        self.components: dict[tuple[str, ...], Any] = {}
        self.registrations: dict[tuple[str, ...], tuple[Any, Any]] = {}
        self.registration_history: list[tuple[tuple[str, ...], Any]] = []   # every registration, in order
        self.errors: list[tuple[tuple[str, ...], object]] = []
        self.emergencies: list[tuple[str, object]] = []
        self.emergency = threading.Event()

    def controller(self, name: str) -> Any:
        return self.controllers[name]

    def component(self, path: tuple[str, ...]) -> Any:
        return self.components[path]

    def emergency_disarm(self, *, cause: str = "estop", reason: object = None) -> None:
        self.emergencies.append((cause, reason))
        self.safety.state = "disarmed"
        self.emergency.set()

    def _register_component_disarm(self, cctx: ComponentContext, opts: Any) -> None:
        disarm = type(cctx.component).disarm
        # What the guardian needs: JSON opts, and the callback importable by path.
        assert json.loads(json.dumps(opts)) == opts
        owner = importlib.import_module(disarm.__module__)
        cls_name, meth = disarm.__qualname__.split(".")
        assert getattr(getattr(owner, cls_name), meth) is disarm
        self.registrations[cctx.path] = (disarm, opts)
        self.registration_history.append((cctx.path, json.loads(json.dumps(opts))))

    def _report_error(self, path: tuple[str, ...], error: object) -> None:
        self.errors.append((path, error))


def start_component(robot: FakeRobot, component: Any, path: tuple[str, ...], joint: Any = None,
                    **options: Any) -> ComponentContext:
    ctx = ComponentContext(options=options, path=path, robot=robot, stopping=threading.Event(),
                           component=component, joint=joint)
    component.start(ctx)
    robot.components[path] = component
    if path[0] == "controller":
        robot.controllers[path[1]] = component
    return ctx


