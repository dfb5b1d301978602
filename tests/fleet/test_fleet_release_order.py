"""A release lifts a fleet e-stop's hold only when it is after the newest e-stop holding
the robot: an older e-stop arriving late does not lower that bar, and a release of the
same millisecond is not after it (real Mosquitto).

docs/fleet.md: "A release lifts only a hold made by an e-stop older than itself: a
release whose header ``timestamp`` is not after the holding e-stop's (a replay of an
old release, or one that crossed a newer e-stop) ... is refused and the robot stays
held." The robot once remembered the timestamp of the *last* e-stop message it
received, not of the newest: an e-stop delivered late (a QoS 1 publish paho re-sends
with its original payload after its operator's link came back, or a replay) replaced
the newer stamp by its old one, and then a release stamped between the two, older than
the e-stop that holds the robot, lifted the hold: the robot could be armed. And a
release of the very millisecond of the e-stop lifted it (``<``, not ``<=``).

The messages are published on the e-stop topic the way an operator's tool publishes
them (QoS 1); the robot's state messages, read from the broker, are what the test
waits on.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import paho.mqtt.client as mqtt
import pytest
from tests.fleet.fleet_helpers import NoopServo

from beambots import Actuator, Joint, Link, Robot, Settings, safety
from beambots.errors import SafetyError
from beambots.fleet import Fleet, LocalBroker
from beambots.fleet import _messages as m
from beambots.fleet._mqtt import VERSION, Topics

WAIT = 30.0  # bounds a broken run only


class _States:
    """Every state message of the fleet, in order (a subscriber on the broker)."""

    def __init__(self, broker: LocalBroker) -> None:
        self.cond = threading.Condition()
        self.states: list[dict[str, Any]] = []
        self.client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="release-order-states")
        subscribed = threading.Event()
        self.client.on_subscribe = lambda *a: subscribed.set()
        self.client.on_connect = lambda c, *a: c.subscribe("uagv/#", qos=1)
        self.client.on_message = self._on_message
        self.client.connect(broker.host, broker.port)
        self.client.loop_start()
        assert subscribed.wait(WAIT)

    def _on_message(self, client: Any, userdata: Any, msg: Any) -> None:
        if msg.topic.endswith("/state"):
            with self.cond:
                self.states.append(json.loads(msg.payload))
                self.cond.notify_all()

    def wait(self, pred: Callable[[dict[str, Any]], bool]) -> dict[str, Any]:
        with self.cond:
            assert self.cond.wait_for(lambda: bool(self.states) and pred(self.states[-1]), WAIT), \
                f"no state matched; last: {self.states[-1:]}"
            return self.states[-1]

    def close(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()


def _estop_topic_msg(action_type: str, action_id: str, wall: float, **params: str) -> bytes:
    return m.encode(m.instant_actions({"headerId": 0, "timestamp": m.timestamp(wall), "version": VERSION,
                                       "manufacturer": "*", "serialNumber": "*"},
                                      [m.action(action_type, action_id, **params)]))


@pytest.fixture
def broker() -> Iterator[LocalBroker]:
    with LocalBroker() as b:
        yield b


@contextlib.contextmanager
def _held_cell(broker: LocalBroker, serial: str) -> Iterator[tuple[Robot, _States, mqtt.Client]]:
    """A fleet robot, a subscriber to every state message, and an operator client,
    connected; everything stopped after (the robot disarmed first if still live)."""
    cls = type(f"Robot_{serial}", (Robot,), {"settings": Settings(fleet=Fleet(url=broker.url, serial_number=serial)),
                                            "topology": Link("base", Joint("j1", Actuator("servo", NoopServo)))})
    robot = cls.start()
    states = _States(broker)
    op = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="beambots-operator-release-order")
    op.connect(broker.host, broker.port)
    op.loop_start()
    try:
        assert robot.fleet_link.wait_connected(WAIT)
        yield robot, states, op
    finally:
        op.disconnect()
        op.loop_stop()
        states.close()
        if safety.state(robot) != "disarmed":
            safety.disarm(robot)
        robot.stop()


def test_a_late_older_estop_does_not_let_an_older_release_lift_a_newer_hold(broker: LocalBroker) -> None:
    topic = Topics("uagv").estop
    with _held_cell(broker, "held") as (robot, states, op):
        safety.arm(robot)
        now = time.time()

        def held_by(action_id: str) -> Callable[[dict[str, Any]], bool]:
            return lambda s: (s["beambots"]["fleetEstop"] or {}).get("actionId") == action_id

        # The e-stop that holds the robot: now.
        op.publish(topic, _estop_topic_msg(m.FLEET_ESTOP, "stop-now", now, operator="ann", reason="person in cell"),
                   qos=1, retain=True).wait_for_publish(WAIT)
        states.wait(lambda s: held_by("stop-now")(s) and s["beambots"]["safetyState"] == "disarmed")
        # An e-stop from a minute ago, delivered late (re-sent after its sender's link came back).
        op.publish(topic, _estop_topic_msg(m.FLEET_ESTOP, "stop-minute-ago", now - 60, operator="bob"),
                   qos=1).wait_for_publish(WAIT)
        states.wait(held_by("stop-minute-ago"))
        # A release from 30 s ago: older than the e-stop holding the robot, so refused.
        op.publish(topic, _estop_topic_msg(m.FLEET_RELEASE, "release-30s-ago", now - 30, operator="bob",
                                           reason="drill over"), qos=1).wait_for_publish(WAIT)
        last = states.wait(lambda s: s["beambots"]["fleetEstop"] is None or any(
            ref.get("referenceValue") == "release-30s-ago" for e in s["errors"]
            for ref in e.get("errorReferences", [])))
        assert last["beambots"]["fleetEstop"] is not None, (
            "a release stamped 30 s ago lifted the hold of the e-stop stamped now (an older e-stop had arrived "
            "in between)")
        with pytest.raises(SafetyError) as refused:
            safety.arm(robot)
        assert refused.value.code == "fleet_estop"


def test_a_release_stamped_the_same_millisecond_as_the_estop_does_not_lift_it(broker: LocalBroker) -> None:
    # "not after" the holding e-stop's timestamp is refused: an equal one is not after
    # (two operators in one millisecond: which came first cannot be told, so held).
    topic = Topics("uagv").estop
    with _held_cell(broker, "same") as (robot, states, op):
        now = time.time()
        op.publish(topic, _estop_topic_msg(m.FLEET_ESTOP, "stop", now, operator="ann"), qos=1,
                   retain=True).wait_for_publish(WAIT)
        states.wait(lambda s: (s["beambots"]["fleetEstop"] or {}).get("actionId") == "stop")
        op.publish(topic, _estop_topic_msg(m.FLEET_RELEASE, "same-ms-release", now, operator="bob",
                                           reason="crossed"), qos=1).wait_for_publish(WAIT)
        last = states.wait(lambda s: s["beambots"]["fleetEstop"] is None or any(
            ref.get("referenceValue") == "same-ms-release" for e in s["errors"]
            for ref in e.get("errorReferences", [])))
        assert last["beambots"]["fleetEstop"] is not None, "a release not after the e-stop's timestamp lifted it"
