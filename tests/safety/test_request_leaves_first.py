"""The disarm request leaves first, and the spec's semantics still hold.

A transient disarm on a launching runner (the in-process executor, the guardian's
runner) assigns ``disarming``, starts the callbacks, and only then tells the guardian's
view, the journal, the log and the subscribers. These tests hold a callback on an
event (in-process) or a FIFO (in the guardian) and check, through the public API,
what every reader can see meanwhile: the transient state (never the source), no arm,
one run whose outcome alone leaves it, transitions published in commit order, the
running commands cancelled first.
"""

from __future__ import annotations

import os
import select
import tempfile
import threading
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import gated
import pytest

from beambots import Command, CommandHandler, Link, Robot, Settings, safety
from beambots.errors import SafetyError
from beambots.guardian import GuardianRunner
from beambots.safety import DisarmReport, Entry, RejectCode, SafetyState, ThreadExecutor
from beambots.safety._seams import Launched, Launching


class Plain(Robot):
    """No flagged commands: ``safety.disarm`` steps the machine on the caller's thread."""

    name = "leaves_first"
    topology = Link("base")


def _disarm_in_thread(robot: Any) -> tuple[threading.Thread, list[object]]:
    out: list[object] = []

    def go() -> None:
        try:
            out.append(safety.disarm(robot, timeout=60.0))
        except BaseException as exc:  # the test inspects it
            out.append(exc)

    t = threading.Thread(target=go, name="test-disarm")
    t.start()
    return t, out


@pytest.fixture
def robot() -> Iterator[Any]:
    r = Plain.start()
    yield r
    r.stop()


def test_both_runners_launch() -> None:
    # The reordering below is only exercised when the runners launch.
    assert issubclass(ThreadExecutor, Launching)
    assert issubclass(GuardianRunner, Launching)


def test_a_callback_sees_disarming_and_no_arm_slips_in(robot: Any) -> None:
    seen: list[SafetyState] = []
    started, release = threading.Event(), threading.Event()

    def held(opts: Mapping[str, Any]) -> None:
        seen.append(safety.state(robot))  # the callback is a reader too
        started.set()
        release.wait(60)

    safety.register(robot, ("held",), held)
    sub = robot.subscribe(("state_machine",))
    safety.arm(robot)
    t, out = _disarm_in_thread(robot)
    try:
        assert started.wait(60)
        assert seen == [SafetyState.DISARMING]
        assert safety.state(robot) is SafetyState.DISARMING
        assert safety.is_disarming(robot) and not safety.is_armed(robot)
        with pytest.raises(SafetyError) as arm:
            safety.arm(robot)
        assert arm.value.code == RejectCode.DISARMING
        with pytest.raises(SafetyError) as again:
            safety.disarm(robot)
        assert again.value.code == RejectCode.ALREADY_DISARMING
    finally:
        release.set()
        t.join(60)
    assert isinstance(out[0], DisarmReport) and out[0].ok
    assert safety.state(robot) is SafetyState.DISARMED
    # Published after the launch, still in commit order, each transition once.
    got = [(m.payload.from_state, m.payload.to_state) for m in _drain(sub, 3)]
    assert got == [(SafetyState.DISARMED, SafetyState.ARMED), (SafetyState.ARMED, SafetyState.DISARMING),
                   (SafetyState.DISARMING, SafetyState.DISARMED)]


def test_only_the_runs_own_outcome_leaves_the_transient_state(robot: Any) -> None:
    started, release = threading.Event(), threading.Event()

    def held(opts: Mapping[str, Any]) -> None:
        started.set()
        release.wait(60)

    safety.register(robot, ("held",), held)
    safety.arm(robot)
    t, out = _disarm_in_thread(robot)
    try:
        assert started.wait(60)
        # An escalation during the run decides; the run's callbacks_ok must not undo it.
        robot.safety_controller.escalate(robot.name, reason="test escalates mid-run")
        assert safety.state(robot) is SafetyState.ERROR
    finally:
        release.set()
        t.join(60)
    assert safety.state(robot) is SafetyState.ERROR
    assert isinstance(out[0], SafetyError) and out[0].code == RejectCode.IN_ERROR


ENTERED = threading.Event()


class Waiting(CommandHandler):
    """A command that runs until cancelled (cancelled on disarm)."""

    cancel_on_disarm = True

    def run(self, goal: Mapping[str, Any], ctx: Any) -> None:
        ENTERED.set()
        ctx.cancelled.wait(60)


def test_running_commands_are_cancelled_before_a_callback_runs() -> None:
    class Busy(Robot):
        name = "leaves_first_busy"
        topology = Link("base")
        commands = [Command("wait", handler=Waiting, allowed_states=["idle"])]

    robot = Busy.start()
    try:
        cancelled_first: list[bool] = []
        safety.arm(robot)
        ENTERED.clear()
        handle = robot.execute("wait")
        assert ENTERED.wait(60)

        def check(opts: Mapping[str, Any]) -> None:
            cancelled_first.append(handle.cancelled.is_set())

        safety.register(robot, ("check",), check)
        assert safety.disarm(robot).ok
        assert cancelled_first == [True]
        handle.result(60)
    finally:
        robot.stop()


class _Refusing(ThreadExecutor):
    """The real executor whose launch fails; ``run`` still works unless ``broken``."""

    def __init__(self, *, broken: bool = False) -> None:
        super().__init__(warm=0)
        self.broken = broken

    def launch(self, robot: str, entries: Sequence[Entry], timeout: float) -> Launched:
        raise RuntimeError("test: launch refused")

    def run(self, robot: str, entries: Sequence[Entry], timeout: float) -> DisarmReport:
        if self.broken:
            raise RuntimeError("test: run refused")
        return super().launch(robot, entries, timeout).wait()


def _controller(runner: ThreadExecutor) -> safety.SafetyController:
    ctl = safety.SafetyController(install_shutdown_hooks=False, executor=runner)
    ctl.add_robot("r")
    return ctl


def test_a_failed_launch_still_runs_every_callback() -> None:
    ran = threading.Event()
    ctl = _controller(_Refusing())
    ctl.register("r", ("c",), lambda opts: ran.set())
    ctl.arm("r")
    assert ctl.disarm("r").ok
    assert ran.is_set() and ctl.state("r") is SafetyState.DISARMED


def test_a_runner_that_cannot_run_at_all_ends_in_error() -> None:
    ctl = _controller(_Refusing(broken=True))
    ctl.register("r", ("c",), lambda opts: None)
    ctl.arm("r")
    with pytest.raises(RuntimeError, match="run refused"):
        ctl.disarm("r")
    assert ctl.state("r") is SafetyState.ERROR  # unconfirmed callbacks: fail safe


# --------------------------------------------------------------------- the guardian
class GatedRobot(Robot):
    settings = Settings(guardian=True, guardian_window=5.0)
    topology = Link("base")


def test_guardian_readers_see_disarming_while_its_callback_runs() -> None:
    d = tempfile.mkdtemp(prefix="bb-leaves-first-")
    started, gate = os.path.join(d, "started"), os.path.join(d, "gate")
    os.mkfifo(started)
    os.mkfifo(gate)
    rd = os.open(started, os.O_RDONLY | os.O_NONBLOCK)
    keep = os.open(started, os.O_WRONLY | os.O_NONBLOCK)  # no EOF before the callback writes
    robot = GatedRobot.start(name="leaves_first_guardian")
    try:
        safety.register(robot, ("gated",), gated.held, {"started": started, "gate": gate})
        safety.arm(robot)
        t, out = _disarm_in_thread(robot)
        try:
            assert select.select([rd], [], [], 60)[0], "the guardian never ran the callback"
            assert os.read(rd, 64).startswith(b"started")
            # The callback runs in the guardian: this process must already read disarming.
            assert safety.state(robot) is SafetyState.DISARMING
            with pytest.raises(SafetyError) as arm:
                safety.arm(robot)
            assert arm.value.code == RejectCode.DISARMING
        finally:
            with open(gate, "w") as g:  # opening the FIFO's write end lets the callback return
                g.write("go\n")
            t.join(60)
        assert isinstance(out[0], DisarmReport) and out[0].ok, out
        assert safety.state(robot) is SafetyState.DISARMED
    finally:
        robot.stop()
        os.close(rd)
        os.close(keep)
        for p in (started, gate):
            os.unlink(p)
        os.rmdir(d)


def _drain(sub: Any, n: int) -> list[Any]:
    """The next ``n`` safety transitions (the topic also carries operational ones)."""
    out: list[Any] = []
    while len(out) < n:
        m = sub.get(timeout=60)
        assert m is not None, f"only {len(out)} of {n} safety transitions were published"
        if isinstance(m.payload.to_state, SafetyState):
            out.append(m)
    return out
