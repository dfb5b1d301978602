"""Commands through a running robot: admission codes, operational state, cancellation."""

from __future__ import annotations

import threading

import pytest

from beambots import Command, CommandHandler, Result, Robot, State, safety
from beambots.commands import Arm, Disarm
from beambots.errors import CommandRejected, DisarmFailed

GATE = threading.Event()
ENTERED = threading.Event()


class Wait(CommandHandler):
    """Blocks until GATE opens or the command is cancelled."""

    def run(self, goal, ctx):
        ENTERED.set()
        while not GATE.wait(0.01):
            if ctx.cancelled.is_set():
                return "cancelled"
        return "opened"


class StayOn(CommandHandler):
    cancel_on_disarm = False

    def run(self, goal, ctx):
        ENTERED.set()
        GATE.wait(30)
        return "finished"


class Echo(CommandHandler):
    def run(self, goal, ctx):
        return dict(goal)


class StartHoming(CommandHandler):
    def run(self, goal, ctx):
        return Result("homing started", next_state="homing")


class Done(CommandHandler):
    def run(self, goal, ctx):
        return Result(None, next_state="idle")


class Boom(CommandHandler):
    def run(self, goal, ctx):
        raise ValueError("no path to goal")


class R(Robot):
    states = [State("homing", doc="moving to the home pose")]
    commands = [Command("arm", handler=Arm, allowed_states=["disarmed"]),
                Command("disarm", handler=Disarm, allowed_states=["idle", "homing", "executing"]),
                Command("wait", handler=Wait),
                Command("stay_on", handler=StayOn),
                Command("echo", handler=Echo, allowed_states=["idle", "homing"]),
                Command("home", handler=StartHoming),
                Command("done", handler=Done, allowed_states=["homing"]),
                Command("boom", handler=Boom)]


@pytest.fixture(autouse=True)
def _gates():
    GATE.clear()
    ENTERED.clear()
    yield
    GATE.set()


def test_generated_method_returns_a_handle_with_the_result(start):
    r = start(R)
    r.arm().result(timeout=5)
    h = r.echo(x=1)
    assert h.result(timeout=5) == {"x": 1} and h.done()
    assert r.operational_state == "idle"


def test_unknown_command(start):
    r = start(R)
    with pytest.raises(CommandRejected) as ei:
        r.execute("fly")
    assert ei.value.code == "unknown_command" and "'fly'" in str(ei.value)


def test_not_allowed_in_wrong_operational_state(start):
    r = start(R)
    with pytest.raises(CommandRejected) as ei:
        r.execute("echo")
    assert ei.value.code == "not_allowed" and "'disarmed'" in str(ei.value)


def test_one_command_at_a_time(start):
    r = start(R)
    safety.arm(r)
    h = r.wait()
    assert ENTERED.wait(5)
    assert r.operational_state == "executing"
    with pytest.raises(CommandRejected) as ei:
        r.echo()
    assert ei.value.code == "not_allowed" and "'executing'" in str(ei.value)
    GATE.set()
    assert h.result(timeout=5) == "opened"
    assert r.operational_state == "idle"


def test_disarming_and_error_codes(start):
    release = threading.Event()
    entered = threading.Event()

    def slow(opts):
        entered.set()
        release.wait(30)

    r = start(R)
    safety.register(r, ("base", "slow"), slow)
    safety.arm(r)
    t = threading.Thread(target=safety.disarm, args=(r,))
    t.start()
    assert entered.wait(5)
    assert r.operational_state == "disarming"
    with pytest.raises(CommandRejected) as ei:
        r.echo()
    assert ei.value.code == "disarming"
    release.set()
    t.join(10)
    safety.register(r, ("base", "slow"), lambda opts: (_ for _ in ()).throw(OSError("bus gone")))
    safety.arm(r)
    with pytest.raises(DisarmFailed) as failed:
        safety.disarm(r)
    assert failed.value.code == "disarm_failed"
    assert [(p, k) for p, k, _ in failed.value.failures] == [(("base", "slow"), "exception")]
    assert safety.state(r) == "error" and r.operational_state == "error"
    with pytest.raises(CommandRejected) as ei:
        r.echo()
    assert ei.value.code == "safety_error"


def test_result_moves_operational_state_to_custom_state_and_back(start):
    r = start(R)
    safety.arm(r)
    assert r.home().result(timeout=5) == "homing started"
    assert r.operational_state == "homing"
    assert r.echo(a=2).result(timeout=5) == {"a": 2}
    assert r.operational_state == "homing"  # a command returns to the state it started in
    r.done().result(timeout=5)
    assert r.operational_state == "idle"


def test_running_command_cancelled_when_safety_leaves_armed(start):
    r = start(R)
    safety.arm(r)
    h = r.wait()
    assert ENTERED.wait(5)
    safety.disarm(r)
    assert h.result(timeout=5) == "cancelled"
    assert h.cancelled.is_set()


def test_handler_may_opt_out_of_cancellation(start):
    r = start(R)
    safety.arm(r)
    h = r.stay_on()
    assert ENTERED.wait(5)
    safety.disarm(r)
    assert not h.cancelled.is_set()
    GATE.set()
    assert h.result(timeout=5) == "finished"


def test_handle_cancel_and_failure(start):
    r = start(R)
    safety.arm(r)
    h = r.wait()
    assert ENTERED.wait(5)
    assert h.cancel() is True
    assert h.result(timeout=5) == "cancelled"
    assert h.cancel() is False  # already finished
    with pytest.raises(ValueError, match="no path to goal"):
        r.boom().result(timeout=5)
    assert r.operational_state == "idle"
    with pytest.raises(TimeoutError):
        r.wait().result(timeout=0.01)


def test_after_rearm_operational_state_is_initial(start):
    r = start(R)
    safety.arm(r)
    r.home().result(timeout=5)
    safety.disarm(r)
    assert r.operational_state == "disarmed"
    safety.arm(r)
    assert r.operational_state == "idle"


def test_category_limit(start):
    class Par(Robot):
        category_limits = {"telemetry": 2}
        commands = [Command("arm", handler=Arm, allowed_states=["disarmed"]),
                    Command("sample", handler=Wait, allowed_states=["idle", "executing"], category="telemetry")]

    r = start(Par)
    safety.arm(r)
    h1, h2 = r.sample(), r.sample()
    with pytest.raises(CommandRejected) as ei:
        r.sample()
    assert ei.value.code == "busy" and "telemetry" in str(ei.value)
    GATE.set()
    assert h1.result(timeout=5) == h2.result(timeout=5) == "opened"
