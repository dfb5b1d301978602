"""The module-level public surface, on the default controller and others."""

from __future__ import annotations

import pytest
from safety_helpers import Disarming, expect_code

import beambots.safety as safety
from beambots._generated import safety_machine
from beambots.errors import DisarmFailed, Failed, SafetyError
from beambots.safety import SafetyController, SafetyState

PUBLIC = ["arm", "disarm", "force_disarm", "state", "is_armed", "in_error", "is_disarming",
          "register", "report_error", "arm_blockers", "SafetyState", "SafetyController",
          "default_controller"]


def test_public_names_exist_and_are_exported() -> None:
    for name in PUBLIC:
        assert hasattr(safety, name) and name in safety.__all__, name
    assert len(safety.__all__) == len(set(safety.__all__))
    assert safety.SafetyState is safety_machine.SafetyState


def test_safety_state_is_a_str_enum() -> None:
    assert SafetyState.ARMED == "armed" and str(SafetyState.ERROR) == "error"


@pytest.fixture
def default_robot():
    dc = safety.default_controller()
    dc.add_robot("api-robot")
    yield "api-robot"
    dc.remove_robot("api-robot")


def test_full_cycle_on_the_default_controller(default_robot: str) -> None:
    r = default_robot
    calls = []
    safety.register(r, ("base", "servo"), lambda opts: calls.append(opts), {"pin": 18})
    assert safety.state(r) == "disarmed" and safety.arm_blockers(r) == []
    safety.arm(r)
    assert safety.is_armed(r)
    report = safety.disarm(r, timeout=1.0)
    assert report.ok and calls == [{"pin": 18}] and safety.state(r) == "disarmed"
    safety.register(r, ("base", "servo"), lambda opts: Failed("no ack"))
    safety.arm(r)
    with pytest.raises(DisarmFailed):
        safety.disarm(r)
    assert safety.in_error(r)
    expect_code("in_error", safety.arm, r)
    safety.force_disarm(r, operator="op", reason="ok now")
    assert safety.state(r) is SafetyState.DISARMED


class RobotObject:
    def __init__(self, name: str, ctl: SafetyController | None = None) -> None:
        self.name = name
        if ctl is not None:
            self.safety_controller = ctl


def test_robot_objects_use_their_own_controller() -> None:
    mine = SafetyController(install_shutdown_hooks=False)
    mine.add_robot("obj")
    robot = RobotObject("obj", mine)
    safety.arm(robot)
    assert safety.is_armed(robot) and mine.state("obj") is SafetyState.ARMED
    expect_code("not_registered", safety.state, "obj")  # not on the default controller


def test_robot_object_without_controller_uses_the_default(default_robot: str) -> None:
    robot = RobotObject(default_robot)
    safety.arm(robot)
    assert safety.state(default_robot) is SafetyState.ARMED
    safety.disarm(robot)


def test_unknown_robot_and_bad_robot_argument() -> None:
    err = expect_code("not_registered", safety.state, "nobody")
    assert "nobody" in str(err)
    with pytest.raises(TypeError, match="robot name"):
        safety.state(42)
    with pytest.raises(SafetyError):
        safety.register("nobody", ("a",), lambda o: None)


def test_fire_applies_the_table_and_refuses_outcomes_during_a_run(ctl, disarmings) -> None:
    assert ctl.fire("r", "process_lost", cause="guardian") is SafetyState.DISARMED  # a no-op in disarmed
    with pytest.raises(SafetyError) as ei:
        ctl.fire("r", "callbacks_ok", cause="api")
    assert ei.value.code == "no_disarm_in_progress"
    d = Disarming(ctl, "r")
    disarmings.append(d)
    with pytest.raises(ValueError, match="comes from the disarm run"):
        ctl.fire("r", "callbacks_ok", cause="api")
    assert ctl.state("r") is SafetyState.DISARMING
    with pytest.raises(ValueError, match="cause must be"):
        ctl.fire("r", "escalate", cause="Not A Cause")
