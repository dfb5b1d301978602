"""A guardian lost while an arm is committing never leaves the robot armed without one.

docs/guardian.md: when the guardian is lost "an armed robot is disarmed at once", and
"arming is refused ... until a guardian is back" (the client is an arm gate). An arm's
commit re-checks the gates and assigns ``armed`` under the robot's write lock
(``_arming.arm`` step 3). A loss that lands after the guardian's gate said yes but
before ``armed`` is assigned must still end in a disarm: the loss's disarm goes
through the controller's locked path, so it waits for that commit and then disarms,
instead of reading ``disarmed`` lock-free and doing nothing.

The window is opened deterministically with a public seam: an arm gate of the test's
own (``SafetyController.add_arm_gate``), added after the guardian's, waits at the
commit's re-check until the guardian is back (``GuardianHealth(healthy=True)``),
which recovery publishes only after its loss disarm. A robot whose loss disarm reads
the state without the lock gets there; a fixed one waits for the commit, so the gate
lets the commit go after ``GATE_WAIT`` and the loss disarm follows it.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Callable, Sequence
from typing import Any

import gcallbacks
import grobot
from ghelpers import WAIT, wait_exit

from beambots import safety
from beambots.guardian import HEALTH_TOPIC, GuardianClient
from beambots.safety import Blocker, SafetyController

GATE_WAIT = 5.0  # only a fixed client, whose loss disarm waits for the commit, makes the gate wait this long


class _SlowCommit:
    """An arm gate that, at an arm's check number ``commit_call`` (the commit's), waits for ``go``.

    A direct arm checks the gates twice (``_arming.arm`` steps 1 and 3); a routed one
    once more first, before its arm command runs.
    """

    def __init__(self, commit_call: int) -> None:
        self.commit_call = commit_call
        self.calls = 0
        self.at_commit = threading.Event()
        self.go = threading.Event()

    def arm_blockers(self) -> Sequence[Blocker]:
        self.calls += 1
        if self.calls == self.commit_call:
            self.at_commit.set()
            self.go.wait(GATE_WAIT)
        return ()


def _lose_the_guardian_during_the_commit(ctl: SafetyController, name: str, g: GuardianClient,
                                         arm: Callable[[], None], commit_call: int) -> list[BaseException | None]:
    """Arm with the commit held at its gate re-check, SIGKILL the guardian meanwhile, let
    the commit go once the guardian is back (or after GATE_WAIT); what the arm returned."""
    gpid = g.guardian_pid
    gate = _SlowCommit(commit_call)
    back = threading.Event()
    arming: list[BaseException | None] = []

    def on_health(msg: Any) -> None:  # a Message whose payload is a GuardianHealth
        if msg.payload.healthy:
            back.set()
            gate.go.set()

    ctl.add_arm_gate(name, gate)  # after the guardian's gate
    health = ctl.pubsub(name).subscribe_callback(HEALTH_TOPIC, on_health)

    def arming_thread() -> None:
        try:
            arm()
            arming.append(None)
        except BaseException as exc:  # noqa: BLE001 - reported by the caller's assertion
            arming.append(exc)

    t = threading.Thread(target=arming_thread, name="test-arm")
    t.start()
    try:
        assert gate.at_commit.wait(WAIT)  # the guardian's gate has said yes; armed is not assigned yet
        os.kill(gpid, signal.SIGKILL)  # the guardian is lost (its channel closes)
        assert wait_exit(gpid)
        t.join(WAIT + GATE_WAIT)
        assert not t.is_alive()
        assert back.wait(WAIT)  # recovery is done: its loss disarm (if any) has run
    finally:
        gate.go.set()
        t.join(WAIT)
        health.close()
    return arming


def test_a_guardian_lost_during_an_arms_commit_leaves_the_robot_disarmed(fifo):
    g = GuardianClient.spawn(robot="r3", window=5.0)
    ctl = SafetyController(install_shutdown_hooks=False)
    try:
        ctl.add_robot("r3", runner=g.runner, state_sync=g.journal_proxy,
                      registration_validator=g.validate_registration)
        g.attach(ctl, "r3")
        ctl.register("r3", ("base", "servo"), gcallbacks.mark, {"fifo": fifo.path})
        arming = _lose_the_guardian_during_the_commit(ctl, "r3", g, lambda: ctl.arm("r3"), 2)
        assert arming == [None]  # the arm had passed every gate: it committed
        # Armed after the loss, without a guardian when it committed: the loss disarms it.
        assert ctl.state("r3").value == "disarmed", "the robot stayed armed: the guardian's loss disarmed nothing"
        (line,) = fifo.lines(1)
        assert line.split()[:3] == ["ran", "-", str(os.getpid())]  # in-process: no guardian then
    finally:
        if ctl.state("r3").value == "armed":
            ctl.disarm("r3")
        ctl.shutdown()
        g.close()


def test_a_routed_robot_is_disarmed_too(tmp_path, journal_path, fifo):
    """With a flagged disarm command the loss's disarm is routed first, and the routed
    path reads the state before any lock: its ``already_disarmed`` is decided again."""
    gpid_file = tmp_path / "guardian.pid"
    robot = grobot.make_routed_robot(str(journal_path), fifo.path, str(gpid_file)).start()
    try:
        g = robot._guardian
        gpid_file.write_text(str(g.guardian_pid))
        arming = _lose_the_guardian_during_the_commit(robot.safety_controller, robot.name, g,
                                                      lambda: safety.arm(robot), 3)
        assert arming == [None]
        assert safety.state(robot) == "disarmed", "the robot stayed armed: the guardian's loss disarmed nothing"
        (line,) = fifo.lines(1)
        word, _tag, pid, _stamp, alone = line.split()
        assert (word, int(pid), alone) == ("ran", os.getpid(), "guardian=gone")  # in-process, one runner
    finally:
        if safety.state(robot) == "armed":
            safety.disarm(robot)
        robot.stop()
