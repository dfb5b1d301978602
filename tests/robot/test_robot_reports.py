"""What the robot runtime says is exact: handles and robots name themselves, a timeout
given to ``robot.safety.disarm`` is the one used, components can publish, and a
definition or handler that cannot work fails with a message naming it.

Each of these is read by a person deciding what to do next (a log line, a REPL, an
exception in a traceback), so they are checked whole rather than by a fragment.
"""

from __future__ import annotations

import threading
from typing import Any

import pytest

from beambots import Actuator, Command, CommandHandler, Controller, Joint, Link, Robot, State
from beambots.errors import DefinitionError

ENTERED = threading.Event()
GATE = threading.Event()
TALK = threading.Event()


class Held(CommandHandler):
    def run(self, goal: Any, ctx: Any) -> None:
        ENTERED.set()
        GATE.wait(30)


class NoRun(CommandHandler):
    """A handler that forgot to implement ``run``."""


class Servo(Actuator):
    def start(self, ctx: Any) -> None:
        ctx.register_disarm({})

    @staticmethod
    def disarm(opts: Any) -> None:
        return None


class Talker(Controller):
    """Publishes one reading from its own context when the test says so."""

    def run(self, ctx: Any) -> None:
        if TALK.wait(30):
            ctx.publish(("sensor", "reading"), {"value": 42})
        ctx.stopping.wait()


def test_a_handle_names_its_command_and_whether_it_runs_is_cancelling_or_is_done(start):
    class R(Robot):
        commands = [Command("held", handler=Held, allowed_states=["disarmed"])]

    ENTERED.clear()
    GATE.clear()
    r = start(R)
    h = r.held()
    assert ENTERED.wait(30)
    assert repr(h) == "<CommandHandle held running>"
    assert h.wait(0) is False  # the timeout is honoured: it does not wait for the command
    h.cancel()
    assert repr(h) == "<CommandHandle held cancelling>"
    GATE.set()
    assert h.wait(30) is True
    assert repr(h) == "<CommandHandle held done>"


def test_a_robot_names_its_class_and_name_and_one_never_started_says_so():
    class Named(Robot):
        pass

    half = object.__new__(Named)  # as a debugger may show one that __init__ refused
    assert repr(half) == "<Named ?>"
    with pytest.raises(TypeError) as err:
        Named()
    assert str(err.value) == "Named is started with Named.start(), not instantiated"


def test_the_timeout_given_to_robot_safety_disarm_is_the_one_the_disarm_uses(start):
    class R(Robot):
        topology = Link("base", Joint("j", Actuator("servo", Servo)))

    r = start(R)
    r.safety.arm()
    report = r.safety.disarm(timeout=2.5)
    assert report.timeout == 2.5
    r.safety.arm()
    assert r.safety.disarm().timeout == 5.0  # without one: the robot's disarm_timeout, 5 s by default


def test_a_component_publishes_on_the_robots_pub_sub(start):
    class R(Robot):
        controllers = [Controller("talker", Talker)]

    TALK.clear()
    r = start(R)
    sub = r.subscribe(("sensor", "reading"))
    TALK.set()
    got = sub.get(timeout=30)
    assert got is not None and got.path == ("sensor", "reading") and got.payload == {"value": 42}


def test_a_handler_without_run_fails_the_command_naming_the_class(start):
    class R(Robot):
        commands = [Command("noop", handler=NoRun, allowed_states=["disarmed"])]

    r = start(R)
    exc = r.noop().exception(timeout=30)
    assert isinstance(exc, NotImplementedError)
    assert str(exc) == "NoRun.run(goal, ctx) is not implemented"


def test_a_state_with_a_bad_name_is_refused_naming_it_a_state():
    with pytest.raises(DefinitionError) as err:
        State("Parked")
    assert str(err.value) == "state name 'Parked' must match [a-z][a-z0-9_]*"


def test_a_classmethod_disarm_without_a_readable_signature_is_still_named():
    with pytest.raises(DefinitionError) as err:
        type("Odd", (Robot,), {"topology": Link("base", Joint("j", Actuator(
            "servo", type("Builtin", (Actuator,), {"disarm": classmethod(iter)}))))})
    assert "@classmethod def disarm(?)" in str(err.value)


def test_a_command_run_for_a_front_end_records_that_front_end_as_the_flips_cause(start):
    """``execute_from(cause, ...)``: the operator server runs a console's or an MCP
    client's command this way, and the journal must name who asked, not ``command``."""
    from beambots.commands import Arm, Disarm

    class R(Robot):
        commands = [Command("arm", handler=Arm, allowed_states=["disarmed"]),
                    Command("disarm", handler=Disarm, allowed_states=["idle", "executing"])]

    r = start(R)
    r.execute_from("console", "arm").result(timeout=30)
    assert r.safety_controller.last_causes(r.name)["arm"] == "console"
    r.execute_from("mcp", "disarm").result(timeout=30)
    assert r.safety_controller.last_causes(r.name)["disarm"] == "mcp"
