"""A fleet e-stop that arrives while an arm is between its gate check and its commit
never leaves the robot armed under the e-stop's hold (real Mosquitto).

On a fleet e-stop each robot holds itself at once (every arm from then on, and again at
its commit, is refused with ``fleet_estop``), then hands the disarm to its e-stop
thread, which calls ``Robot.emergency_disarm``. An arm whose commit had already read
the gates (no hold yet) but not yet assigned ``armed`` used to read as ``disarmed`` to
that thread, which then did nothing: the arm committed and the robot stayed armed
while the e-stop held it. ``emergency_disarm`` now counts an arm in flight as live
(``SafetyController.disarm_if_live``): it waits for the commit, which holds the robot's
write lock, and then disarms.

The window is opened deterministically with a public seam: an arm gate of the test's
own (``SafetyController.add_arm_gate``), added after the fleet link's, waits at the
commit's re-check until the robot has reported the e-stop handled (its hold, and
``disarmed``); that is exactly a GIL switch between the fleet gate's read and the
commit. With the fix the e-stop waits for the arm in flight and reports nothing while
the commit is held: the gate then lets the commit go after ``GATE_WAIT`` and the test
waits for the e-stop's disarm instead.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator, Sequence
from typing import Any

import paho.mqtt.client as mqtt
import pytest
from tests.fleet.fleet_helpers import NoopServo

from beambots import Actuator, Joint, Link, Robot, Settings, safety
from beambots.fleet import Fleet, LocalBroker
from beambots.fleet import _messages as m
from beambots.fleet._mqtt import VERSION, Topics
from beambots.safety import Blocker

WAIT = 30.0  # bounds a broken run only
GATE_WAIT = 2.0  # a fixed robot (its e-stop waits for the commit) always waits this long; a broken one fails either way


class _SlowCommit:
    """An arm gate that, at an arm's second check (the commit's), waits for ``go``."""

    def __init__(self) -> None:
        self.calls = 0
        self.at_commit = threading.Event()
        self.go = threading.Event()
        self.went_on_event = False

    def arm_blockers(self) -> Sequence[Blocker]:
        self.calls += 1
        if self.calls == 2:
            self.at_commit.set()
            self.went_on_event = self.go.wait(GATE_WAIT)
        return ()


@pytest.fixture
def broker() -> Iterator[LocalBroker]:
    with LocalBroker() as b:
        yield b


def test_an_estop_during_an_arms_commit_never_leaves_the_robot_armed(broker: LocalBroker) -> None:
    cls = type("RacedRobot", (Robot,), {
        "settings": Settings(fleet=Fleet(url=broker.url, serial_number="raced", state_interval=30.0)),
        "topology": Link("base", Joint("j1", Actuator("servo", NoopServo)))})
    robot = cls.start()
    gate = _SlowCommit()
    moves: list[str] = []
    moved = threading.Condition()

    def on_move(msg: Any) -> None:
        with moved:
            moves.append(str(msg.payload.to_state))
            moved.notify_all()

    robot.pubsub.subscribe_callback(("state_machine",), on_move)

    def on_message(client: Any, userdata: Any, msg: Any) -> None:
        body = json.loads(msg.payload).get("beambots", {})
        if (body.get("fleetEstop") or {}).get("actionId") == "stop" and body.get("safetyState") == "disarmed":
            gate.go.set()  # the state the e-stop thread asks for once its disarm has ended

    watcher = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="estop-arm-watcher")
    subscribed = threading.Event()
    watcher.on_subscribe = lambda *a: subscribed.set()
    watcher.on_message = on_message
    watcher.connect(broker.host, broker.port)
    watcher.subscribe("uagv/v3/+/raced/state", qos=1)
    watcher.loop_start()
    op = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="beambots-operator-estop-arm")
    op.connect(broker.host, broker.port)
    op.loop_start()
    arming: list[BaseException | None] = []
    try:
        assert robot.fleet_link.wait_connected(WAIT) and subscribed.wait(WAIT)
        robot.safety_controller.add_arm_gate(robot.name, gate)  # after the fleet link's gate

        def arm() -> None:
            try:
                safety.arm(robot)
                arming.append(None)
            except BaseException as exc:  # noqa: BLE001 - reported by the assertion below
                arming.append(exc)

        t = threading.Thread(target=arm, name="test-arm")
        t.start()
        assert gate.at_commit.wait(WAIT)  # the fleet gate has said yes; armed is not assigned yet
        msg = m.instant_actions({"headerId": 0, "timestamp": m.timestamp(), "version": VERSION,
                                 "manufacturer": "*", "serialNumber": "*"},
                                [m.action(m.FLEET_ESTOP, "stop", operator="ann", reason="person in the cell")])
        op.publish(Topics("uagv").estop, m.encode(msg), qos=1, retain=True).wait_for_publish(WAIT)
        t.join(WAIT + GATE_WAIT)
        assert robot.fleet_link.hold is not None
        if not gate.went_on_event:
            # The e-stop waited for the commit: its disarm comes after it.
            with moved:
                assert moved.wait_for(lambda: "armed" not in moves or moves[-1] in ("disarmed", "error"), WAIT)
        # Held by a fleet e-stop: the robot must not be armed, whichever came first.
        assert safety.state(robot) != "armed", (f"the robot is armed under the fleet e-stop's hold (the arm "
                                                f"returned {arming})")
    finally:
        gate.go.set()
        for c in (op, watcher):
            c.disconnect()
            c.loop_stop()
        if safety.state(robot) == "armed":
            safety.disarm(robot)
        robot.stop()
