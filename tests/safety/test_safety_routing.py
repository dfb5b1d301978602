"""Routing: flagged arm/disarm commands are launched through the CommandLauncher seam and
flip through ``ctx.safety``; direct requests bypass it; failures follow the spec."""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

import pytest
from safety_helpers import expect_code

from beambots.safety import SafetyController, SafetyState


@dataclass(frozen=True)
class Flagged:
    name: str
    timeout: float | None = None
    flips_first: bool = False


class Handle:
    """A RoutedHandle that runs its 'command' to the end before launch returns."""

    def __init__(self, name: str, cause: str, timeout: float | None) -> None:
        self.name, self.cause, self.timeout = name, cause, timeout
        self.cancelled = threading.Event()
        self.flip_lock = threading.Lock()
        self.flipped = self.abandoned = False
        self.superseded = self.refused = self.report = self.preflip = None
        self.exc: BaseException | None = None

    def result(self, timeout: float | None = None) -> Any:
        if self.exc is not None:
            raise self.exc
        return None

    def cancel(self) -> bool:
        self.cancelled.set()
        return True


class Launcher:
    """A CommandLauncher and RobotHooks shaped like the robot runtime's: its 'command'
    flips through the ``ctx.safety`` the controller makes for it."""

    def __init__(self, ctl: SafetyController, robot: str, *, fail_before_flip: bool = False):
        self.ctl = ctl
        self.robot = robot
        self.routed_arm_command: Flagged | None = Flagged("arm")
        self.routed_disarm_command: Flagged | None = Flagged("disarm")
        self.fail_before_flip = fail_before_flip
        self.calls: list[tuple[str, object]] = []
        self.blockers: list[str] = []

    def launch_routed(self, name, goal, *, cause, timeout, first) -> Handle:
        self.calls.append((name, goal.get("timeout")))
        handle = Handle(name, cause, timeout)
        safety = self.ctl.command_safety(self.robot, handle)
        try:
            if self.fail_before_flip:
                raise RuntimeError("home pose unreachable" if name == "arm" else "joint stuck")
            if name == "arm":
                safety.arm()
            else:
                safety.disarm(goal.get("timeout"))
        except Exception as exc:  # the command's failure: its handle carries it
            handle.exc = exc
        return handle

    def cancel_commands(self) -> None:
        self.calls.append(("cancel_commands", None))

    def prearm_blockers(self) -> list[str]:
        return list(self.blockers)


def test_arm_and_disarm_route_through_flagged_commands(ctl: SafetyController) -> None:
    launcher = Launcher(ctl, "r")
    ctl.set_launcher("r", launcher, launcher)
    ctl.arm("r", cause="operator")
    # Routing keeps the caller's cause, and a routed disarm returns its report.
    assert ctl.state("r") is SafetyState.ARMED and ctl.last_causes("r")["arm"] == "operator"
    report = ctl.disarm("r", timeout=2.0, cause="fleet_estop")
    assert report is not None and report.ok and report.timeout == 2.0
    assert ctl.last_causes("r")["disarm"] == "fleet_estop"
    assert launcher.calls == [("arm", None), ("disarm", 2.0), ("cancel_commands", None)]
    assert ctl.state("r") is SafetyState.DISARMED


def test_direct_bypasses_routing(ctl: SafetyController) -> None:
    launcher = Launcher(ctl, "r")
    ctl.set_launcher("r", launcher, launcher)
    ctl.arm("r", direct=True)
    ctl.disarm("r", direct=True)
    assert launcher.calls == [("cancel_commands", None)]


def test_routing_failures_follow_the_spec(ctl: SafetyController) -> None:
    launcher = Launcher(ctl, "r", fail_before_flip=True)
    ctl.set_launcher("r", launcher, launcher)
    sub = ctl.pubsub("r").subscribe(("state_machine",))
    err = expect_code("arm_command_failed", ctl.arm, "r")
    assert str(err.reason) == "home pose unreachable" and ctl.state("r") is SafetyState.DISARMED
    assert sub.drain() == []  # arm_command_failed is a rejection: no transition
    ctl.flip_arm("r")
    err = expect_code("disarm_command_failed", ctl.disarm, "r")  # failed before the flip: escalated
    assert str(err.reason) == "joint stuck" and ctl.state("r") is SafetyState.ERROR


def test_a_disarm_command_that_flips_first_is_flipped_by_the_launch_on_the_callers_thread(
        ctl: SafetyController) -> None:
    seen: list[tuple[bool, bool]] = []  # (first, flipped when the handler ran)

    class FastPath(Launcher):
        def launch_routed(self, name, goal, *, cause, timeout, first) -> Handle:
            if name == "arm":
                return super().launch_routed(name, goal, cause=cause, timeout=timeout, first=first)
            handle = Handle(name, cause, timeout)
            safety = self.ctl.command_safety(self.robot, handle)
            if first:
                safety.flip_first()  # what the robot does after admission, before the thread
            seen.append((first, handle.flipped))
            safety.disarm()  # the handler's own flip: the outcome of the one already made
            return handle

    launcher = FastPath(ctl, "r")
    launcher.routed_disarm_command = Flagged("disarm", flips_first=True)
    ctl.set_launcher("r", launcher, launcher)
    ctl.arm("r")
    report = ctl.disarm("r", timeout=2.0, cause="fleet_estop")
    assert seen == [(True, True)] and report.ok and report.timeout == 2.0
    assert ctl.state("r") is SafetyState.DISARMED and ctl.last_causes("r")["disarm"] == "fleet_estop"
    # Without flips_first the launch is asked for no early flip.
    launcher.routed_disarm_command = Flagged("disarm")
    ctl.arm("r")
    ctl.disarm("r")
    assert seen[1] == (False, False) and ctl.state("r") is SafetyState.DISARMED


def test_a_flagged_command_that_returns_without_flipping_failed_before_its_flip(ctl: SafetyController) -> None:
    class Idle(Launcher):
        def launch_routed(self, name, goal, *, cause, timeout, first) -> Handle:
            return Handle(name, cause, timeout)  # ran, returned, never touched ctx.safety

    launcher = Idle(ctl, "r")
    ctl.set_launcher("r", launcher, launcher)
    err = expect_code("arm_command_failed", ctl.arm, "r")
    assert "did not flip" in str(err) and ctl.state("r") is SafetyState.DISARMED


def test_command_failed_after_flip_preserves_state(ctl: SafetyController) -> None:
    ctl.arm("r")
    sub = ctl.pubsub("r").subscribe(("state_machine",))
    assert ctl.fire_routing("r", "command_failed_after_flip") is SafetyState.ARMED
    assert sub.drain() == []
    with pytest.raises(ValueError, match="unknown routing event"):
        ctl.fire_routing("r", "topology_down")
    assert ctl.fire_routing("r", "escalate") is SafetyState.ERROR


def test_prearm_blockers(ctl: SafetyController) -> None:
    launcher = Launcher(ctl, "r")
    launcher.routed_arm_command = None
    ctl.set_launcher("r", launcher, launcher)
    launcher.blockers = ["battery low", "e-stop latched"]
    assert ctl.arm_blockers("r") == ["battery low", "e-stop latched"]
    err = expect_code("prearm_failed", ctl.arm, "r")
    assert err.reason == ["battery low", "e-stop latched"] and "battery low" in str(err)
    launcher.blockers = []
    ctl.arm("r")
    assert ctl.arm_blockers("r") == ["already_armed"]
    ctl.escalate("r")
    assert ctl.arm_blockers("r") == ["in_error"]


def test_seams_are_typed(ctl: SafetyController) -> None:
    class HalfLauncher:
        routed_arm_command = None

    with pytest.raises(TypeError, match="launcher must implement CommandLauncher"):
        ctl.set_launcher("r", HalfLauncher())  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="recorder must implement Recorder"):
        SafetyController(install_shutdown_hooks=False).add_robot("x", recorder=object())  # type: ignore[arg-type]
