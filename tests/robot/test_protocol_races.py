"""The three protocol races of stop, routing and arm, each replayed deterministically.

Each test holds one party at a chosen point with an event (a pre-arm check, a disarm
callback, an arm command's handler) and lets the other run through: the interleaving
is fixed, no sleep decides it. Each failed on the protocol before the fix.
"""

from __future__ import annotations

import threading

import pytest

from beambots import Command, CommandHandler, Robot, SafetyController, safety
from beambots.commands import Arm, Disarm
from beambots.errors import SafetyError


class Hold:
    """Blocks its first caller until released; records that it was entered."""

    def __init__(self) -> None:
        self.entered = threading.Event()
        self.release = threading.Event()
        self.calls = 0

    def wait(self) -> None:
        self.calls += 1
        if self.calls == 1:
            self.entered.set()
            assert self.release.wait(30), "test never released the hold"


def _in_thread(fn, *args):
    out: dict[str, object] = {}

    def run():
        try:
            out["value"] = fn(*args)
        except BaseException as exc:  # the test inspects it
            out["error"] = exc

    t = threading.Thread(target=run)
    t.start()
    return t, out


# -- N1: once a stop has begun, nothing arms -------------------------------------------

def test_a_direct_arm_racing_stop_never_arms_after_the_stop(controller):
    hold = Hold()

    def check(robot):  # the arm waits here, between its first checks and its commit
        hold.wait()
        return None

    class R(Robot):
        prearm_checks = [check]

    r = R.start(safety_controller=controller)
    transitions = []
    r.pubsub.subscribe_callback(("state_machine",), lambda m: transitions.append(m.payload))
    t, out = _in_thread(safety.arm, r)
    assert hold.entered.wait(30)
    r.stop()  # the whole stop runs while the arm is in flight
    hold.release.set()
    t.join(30)
    assert isinstance(out.get("error"), SafetyError), out
    assert out["error"].code == "stopping"
    # Nothing was ever armed, and nothing remains registered to forget it.
    assert all(getattr(p, "to_state", None) != "armed" for p in transitions)
    assert r.name not in controller.robots()


# -- N2: a robot is never forgotten while live -------------------------------------------

def test_an_armed_robot_cannot_be_forgotten():
    ctl = SafetyController(install_shutdown_hooks=False)
    ctl.add_robot("live")
    ctl.arm("live")
    with pytest.raises(SafetyError) as ei:
        ctl.remove_robot("live")
    assert ei.value.code == "robot_live"
    assert ctl.state("live") == "armed" and "live" in ctl.robots()
    ctl.stop_robot("live")  # disarms first, then forgets
    assert "live" not in ctl.robots()


# -- N3: a routed disarm during a stop joins the stop's disarm ---------------------------

def test_a_routed_disarm_during_stop_returns_the_stops_report_and_never_escalates(controller):
    hold = Hold()

    class R(Robot):
        commands = [Command("arm", handler=Arm, allowed_states=["disarmed"]),
                    Command("disarm", handler=Disarm, allowed_states=["idle"])]

    r = R.start(safety_controller=controller)
    safety.register(r, ("base", "brake"), lambda opts: hold.wait())
    safety.arm(r)
    transitions = []
    r.pubsub.subscribe_callback(("state_machine",), lambda m: transitions.append(m.payload))
    stop, _ = _in_thread(r.stop)
    assert hold.entered.wait(30)  # the stop's own disarm is running its callbacks
    routed, out = _in_thread(safety.disarm, r)
    hold.release.set()
    stop.join(30)
    routed.join(30)
    report = out.get("value")
    assert report is not None and report.ok, out
    assert [(p.from_state, p.to_state) for p in transitions if hasattr(p, "cause")] == [
        ("armed", "disarming"), ("disarming", "disarmed")]


# -- N4: two routed arms at once ----------------------------------------------------------

def test_the_second_of_two_routed_arms_is_told_busy_then_already_armed(start):
    hold = Hold()

    class SlowArm(CommandHandler):
        def run(self, goal, ctx):
            hold.wait()
            ctx.safety.arm()

    class R(Robot):
        commands = [Command("arm", handler=SlowArm, arm=True, allowed_states=["disarmed"])]

    r = start(R)
    first, out = _in_thread(safety.arm, r)
    assert hold.entered.wait(30)
    with pytest.raises(SafetyError) as ei:
        safety.arm(r)
    assert ei.value.code == "busy"
    hold.release.set()
    first.join(30)
    assert "error" not in out, out
    with pytest.raises(SafetyError) as ei:
        safety.arm(r)
    assert ei.value.code == "already_armed"
