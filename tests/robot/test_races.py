"""Regression tests for races between routing, commands, supervision and stop()."""

from __future__ import annotations

import threading

import pytest

from beambots import Command, CommandHandler, Robot, safety
from beambots.commands import Arm
from beambots.errors import CommandRejected, SafetyError


def test_a_routed_arm_that_timed_out_never_arms_later(start):
    go, finished = threading.Event(), threading.Event()
    seen = []

    class SlowArm(CommandHandler):
        def run(self, goal, ctx):
            try:
                go.wait(30)
                ctx.safety.arm()
            except SafetyError as exc:
                seen.append(exc.code)
                raise
            finally:
                finished.set()

    class R(Robot):
        commands = [Command("arm", handler=SlowArm, arm=True, allowed_states=["disarmed"], timeout=0.05)]

    r = start(R)
    with pytest.raises(SafetyError) as ei:
        safety.arm(r)
    assert ei.value.code == "arm_command_failed"
    go.set()
    assert finished.wait(10)
    assert seen == ["command_cancelled"]
    assert safety.state(r) == "disarmed"  # what the caller was told stays true


def test_no_command_is_admitted_while_the_robot_is_leaving_armed(start):
    entered, release = threading.Event(), threading.Event()

    class Noop(CommandHandler):
        def run(self, goal, ctx):
            return "ran"

    class R(Robot):
        commands = [Command("wave", handler=Noop)]

    r = start(R)

    def slow(opts):
        entered.set()
        release.wait(30)

    safety.register(r, ("base", "slow"), slow)
    safety.arm(r)
    t = threading.Thread(target=r.safety_controller.topology_down, args=(r.name, "test"))
    t.start()
    assert entered.wait(10)
    # topology_down runs every callback before committing error: the state still
    # reads armed, but the robot is on its way out and refuses new motion with the
    # refusal code of the state it is heading for (the spec's COMMAND_REJECT[error]).
    assert safety.state(r) == "armed"
    with pytest.raises(CommandRejected) as ei:
        r.wave()
    assert ei.value.code == "safety_error"
    release.set()
    t.join(10)
    assert safety.state(r) == "error"


def test_a_disarm_overtaken_by_another_is_not_escalated(start):
    go, finished = threading.Event(), threading.Event()

    class HomeThenDisarm(CommandHandler):
        def run(self, goal, ctx):
            try:
                go.wait(30)
                ctx.safety.disarm()
            finally:
                finished.set()

    class R(Robot):
        commands = [Command("arm", handler=Arm, allowed_states=["disarmed"]),
                    Command("disarm", handler=HomeThenDisarm, disarm=True, allowed_states=["idle"])]

    r = start(R)
    safety.arm(r)
    out = {}

    def routed():
        try:
            safety.disarm(r)
        except SafetyError as exc:
            out["code"] = exc.code

    t = threading.Thread(target=routed)
    t.start()
    r.emergency_disarm(cause="estop")  # gets there first, directly
    assert safety.state(r) == "disarmed"
    go.set()
    t.join(10)
    assert finished.is_set()
    assert out == {"code": "already_disarmed"}
    assert safety.state(r) == "disarmed"  # not escalated to error


def test_stop_of_a_forgotten_robot_leaves_a_newer_one_alone(controller):
    class R(Robot):
        pass

    old = R.start(safety_controller=controller, name="twin")
    controller.robot_down("twin", "test")  # the controller forgets it
    new = R.start(safety_controller=controller, name="twin")
    try:
        safety.arm(new)
        old.stop()
        assert safety.state(new) == "armed" and "twin" in controller.robots()
    finally:
        new.stop()
    assert "twin" not in controller.robots()


def test_stop_from_inside_a_command_handler(start):
    done = threading.Event()
    errors = []

    class Quit(CommandHandler):
        def run(self, goal, ctx):
            try:
                ctx.robot.stop()
            except BaseException as exc:  # pragma: no cover - the bug this guards
                errors.append(exc)
            done.set()

    class R(Robot):
        commands = [Command("arm", handler=Arm, allowed_states=["disarmed"]), Command("quit", handler=Quit)]

    r = start(R)
    safety.arm(r)
    r.quit()
    assert done.wait(10)
    assert errors == []
    assert r.name not in r.safety_controller.robots()


def test_second_start_of_a_running_name_is_refused_before_anything_starts(start):
    class R(Robot):
        pass

    start(R, name="solo")
    before = set(threading.enumerate())
    with pytest.raises(SafetyError) as ei:
        start(R, name="solo")
    assert ei.value.code == "already_registered"
    assert set(threading.enumerate()) - before == set()


def test_leaving_armed_is_true_only_while_a_transition_out_of_armed_runs(start):
    entered, release = threading.Event(), threading.Event()

    class R(Robot):
        pass

    r = start(R)
    ctl = r.safety_controller

    def slow(opts):
        entered.set()
        release.wait(30)

    safety.register(r, ("base", "slow"), slow)
    safety.arm(r)
    assert not ctl.leaving_armed(r.name)
    t = threading.Thread(target=ctl.topology_down, args=(r.name, "test"))
    t.start()
    assert entered.wait(10)
    assert ctl.leaving_armed(r.name) and ctl.admission_state(r.name) == "error"
    release.set()
    t.join(10)
    assert not ctl.leaving_armed(r.name) and safety.state(r) == "error"


def test_a_command_cancelled_by_a_disarm_after_its_check_never_arms(start):
    """A command admitted while armed calls ``ctx.safety.arm()``; its cancelled check
    passes, then a disarm runs to completion (cancelling it) before the flip reaches the
    controller. The flip must see the cancellation under the robot's write lock, where
    ``cancel_commands`` set it: arming now would re-arm a robot just disarmed."""
    seen = []

    class Recover(CommandHandler):
        def run(self, goal, ctx):
            try:
                ctx.safety.arm()
            except SafetyError as exc:
                seen.append(exc.code)
                raise

    class R(Robot):
        commands = [Command("recover", handler=Recover, allowed_states=["idle"])]

    r = start(R)
    safety.arm(r)
    routing = r.safety_controller._routing  # where ctx.safety.arm() flips (safety/_routing.py)
    real_flip_arm = routing.flip_arm

    def disarm_then_flip(robot, cause, still_wanted):
        # The race made deterministic: the disarm lands between the command's own check
        # (already passed) and the controller's commit.
        t = threading.Thread(target=safety.disarm, args=(r,))
        t.start()
        t.join(30)
        assert safety.state(r) == "disarmed"
        return real_flip_arm(robot, cause, still_wanted)

    routing.flip_arm = disarm_then_flip
    try:
        handle = r.execute("recover")
        with pytest.raises(SafetyError):
            handle.result(timeout=30)
    finally:
        del routing.flip_arm
    assert seen == ["command_cancelled"]
    assert safety.state(r) == "disarmed"
