"""Faults in the caller's input: each reaches a clear answer, never a wrong one."""

from __future__ import annotations

import math
import threading

import pytest

from beambots import Actuator, Command, Joint, Link, Robot, SafetyController, Settings, safety
from beambots.commands import Disarm
from beambots.errors import DefinitionError, DisarmFailed, RegistrationError

SEEN: list[dict] = []


def record_opts(opts):
    SEEN.append(opts)


class Unprintable(Exception):
    def __str__(self):
        raise RuntimeError("__str__ is broken too")


def raise_unprintable(opts):
    raise Unprintable()


class BadRepr:
    def __repr__(self):
        raise RuntimeError("__repr__ is broken")


@pytest.fixture
def ctl():
    c = SafetyController(install_shutdown_hooks=False)
    c.add_robot("r", disarm_timeout=30.0)
    yield c
    c.shutdown()


def test_opts_are_snapshotted_deeply_at_registration(ctl):
    SEEN.clear()
    opts = {"ids": [1, 2, 3], "bus": {"port": "/dev/ttyUSB0"}}
    ctl.register("r", ("base", "servo"), record_opts, opts)
    opts["ids"].clear()  # a component that keeps mutating what it registered
    opts["bus"]["port"] = "elsewhere"
    ctl.arm("r")
    ctl.disarm("r")
    assert SEEN == [{"ids": [1, 2, 3], "bus": {"port": "/dev/ttyUSB0"}}]


def test_opts_that_cannot_be_snapshotted_are_refused_by_name(ctl):
    with pytest.raises(RegistrationError, match=r"opts for base/servo cannot be snapshotted"):
        ctl.register("r", ("base", "servo"), record_opts, {"lock": threading.Lock()})


def test_exception_whose_str_raises_is_an_exception_at_once(ctl):
    ctl.register("r", ("base", "bad"), raise_unprintable)
    ctl.arm("r")
    with pytest.raises(DisarmFailed) as info:
        ctl.disarm("r")
    [(path, kind, detail)] = info.value.failures
    assert (path, kind) == (("base", "bad"), "exception")
    assert "Unprintable" in detail and "str() raised RuntimeError" in detail
    # The worker survived: the next run classifies the same way, again at once.
    ctl.force_disarm("r", operator="tester", reason="checked")
    ctl.arm("r")
    with pytest.raises(DisarmFailed) as again:
        ctl.disarm("r")
    assert again.value.failures[0][1] == "exception"


def test_report_error_with_a_raising_repr_does_not_raise(ctl):
    sub = ctl.pubsub("r").subscribe(("safety", "error"))
    ctl.report_error("r", ("base", "servo"), BadRepr())
    msg = sub.get(timeout=10.0)
    assert msg is not None and msg.payload.path == ("base", "servo")


def test_command_timeout_true_is_a_definition_error():
    with pytest.raises(DefinitionError, match="timeout must be a positive number"):
        class R(Robot):
            commands = [Command("disarm", handler=Disarm, allowed_states=["idle"], timeout=True)]
            topology = Link("base")


class Quiet(Actuator):
    def start(self, ctx):
        ctx.register_disarm({})

    @staticmethod
    def disarm(opts):
        return None


def test_routed_disarm_with_an_infinite_timeout(start):
    class R(Robot):
        commands = [Command("arm", handler=__import__("beambots.commands").commands.Arm,
                            allowed_states=["disarmed"]),
                    Command("disarm", handler=Disarm, allowed_states=["idle"])]
        topology = Link("base", Joint("j", Actuator("servo", Quiet)))

    robot = start(R)
    safety.arm(robot)
    safety.disarm(robot, timeout=math.inf)
    assert safety.state(robot) == "disarmed"


def test_guardian_with_a_timeout_beyond_the_wire_cap_is_refused_at_class_creation():
    with pytest.raises(DefinitionError, match="disarm_timeout.*guardian"):
        Settings(guardian=True, disarm_timeout=7200)
    Settings(guardian=False, disarm_timeout=7200)  # in-process: no cap
