"""Behaviour the original system's own tests expect, through a running robot."""

from __future__ import annotations

import logging
import threading

import pytest

from beambots import Actuator, Command, CommandHandler, Joint, Link, Robot, Settings, safety
from beambots.commands import Arm
from beambots.hardware import MotionRefused
from beambots.hardware._motion import guard_target
from beambots.journal import Journal
from beambots.pubsub import Transition
from beambots.robot import OperationalTransition
from beambots.robot._commands import Result


class DisarmAndSayDisarmed(CommandHandler):
    """A flagged disarm handler written like the original's built-in Disarm."""

    disarm = True

    def run(self, goal, ctx):
        ctx.safety.disarm()
        return Result(next_state="disarmed")


def test_a_disarm_handler_returning_next_state_disarmed_succeeds(start):
    class R(Robot):
        commands = [Command("arm", handler=Arm, allowed_states=["disarmed"]),
                    Command("disarm", handler=DisarmAndSayDisarmed, allowed_states=["idle"])]

    r = start(R)
    safety.arm(r)
    report = safety.disarm(r)
    assert report.ok and safety.state(r) == "disarmed" and r.operational_state == "disarmed"


def test_operational_transitions_are_published_with_their_own_payload_in_order(start):
    go = threading.Event()

    class Wave(CommandHandler):
        def run(self, goal, ctx):
            go.wait(30)
            return "waved"

    class R(Robot):
        commands = [Command("wave", handler=Wave)]

    r = start(R)
    sub = r.subscribe(("state_machine",))
    safety.arm(r)
    handle = r.execute("wave")
    go.set()
    assert handle.result(30) == "waved"
    handle = r.execute("wave")  # now disarm while a command runs: executing -> disarmed
    go.clear()
    safety.disarm(r)
    go.set()
    handle.wait(30)
    seen: list[tuple[str, str, str]] = []

    def ended() -> bool:  # the operational state followed the robot back to disarmed
        return bool(seen) and seen[-1][0] == "op" and seen[-1][2] == "disarmed"

    while not ended():
        m = sub.get(timeout=30)
        assert m is not None, f"only saw {seen}"
        if isinstance(m.payload, OperationalTransition):
            assert m.path == ("state_machine", "operational")
            seen.append(("op", m.payload.from_state, m.payload.to_state))
        else:
            assert isinstance(m.payload, Transition) and m.path == ("state_machine",)
            seen.append(("safety", m.payload.from_state.value, m.payload.to_state.value))
    safety_moves = [s[1:] for s in seen if s[0] == "safety"]
    op_moves = [s[1:] for s in seen if s[0] == "op"]
    assert safety_moves == [("disarmed", "armed"), ("armed", "disarming"), ("disarming", "disarmed")]
    # The operational transitions form one chain (each starts where the last ended)...
    assert all(a[1] == b[0] for a, b in zip(op_moves, op_moves[1:], strict=False)), op_moves
    assert op_moves[:4] == [("disarmed", "idle"), ("idle", "executing"), ("executing", "idle"),
                            ("idle", "executing")]
    assert op_moves[-1][1] == "disarmed"
    # ...and each follows the safety transition it depends on, in one ordered stream.
    assert seen.index(("safety", "disarmed", "armed")) < seen.index(("op", "disarmed", "idle"))
    assert seen.index(("safety", "disarming", "disarmed")) < len(seen) - 1


class Servo(Actuator):
    def start(self, ctx):
        self.ctx = ctx

    def move_to(self, value):
        return guard_target(self.ctx, value)


def test_a_refused_motion_is_logged_at_warning_naming_the_actuator_and_journaled(start, tmp_path, caplog):
    path = tmp_path / "journal.db"

    class R(Robot):
        settings = Settings(journal=str(path))
        topology = Link("base", Joint("j1", Actuator("servo", Servo)))

    r = start(R)
    assert r.wait_running(30)
    caplog.set_level(logging.WARNING, logger="beambots.robot")
    with pytest.raises(MotionRefused) as ei:
        r.component(("base", "j1", "servo")).move_to(0.1)
    assert ei.value.code == "not_armed"
    warnings = [rec for rec in caplog.records
                if rec.levelno == logging.WARNING and "refused a motion" in rec.getMessage()]
    message = str(ei.value)
    assert [w.getMessage() for w in warnings] == [
        f"robot {r.name!r}: actuator base/j1/servo refused a motion (not_armed): {message}"]
    r.stop()
    with Journal(path) as j:
        (rec,) = j.records(robot=r.name, kinds=["motion_refused"])
    assert rec.fields["path"] == ["base", "j1", "servo"] and rec.fields["code"] == "not_armed"
    assert rec.fields["message"] == message
