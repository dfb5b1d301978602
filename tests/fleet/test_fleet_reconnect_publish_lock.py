"""A link that drops between the robot's ONLINE and its PUBACK must not deadlock the fleet
link on the next connection: the fleet e-stop still reaches the robot.

paho runs ``on_publish`` holding its ``_out_message_mutex``, which ``Client.publish`` of a
QoS 1 message takes too. The link used to publish its ``ONLINE`` holding a lock of its own
(``_online_lock``) that its ``on_publish`` took first thing: the two locks taken in
opposite orders. paho keeps a QoS 1 message that was not acknowledged and re-sends it
after the next CONNACK, so a link that drops between the ONLINE and its PUBACK (a
flapping radio, a client taking over the robot's client id: docs/fleet.md, "The network
deadman") makes the PUBACK of the re-sent ONLINE arrive just as the link thread
publishes the new one. Both threads then blocked for good: paho's never read another
message (no e-stop, no release, no keepalive), and the link thread never ran the
deadman again. Now no paho callback takes a lock of the link (docs/fleet.md, "The link
never touches the safety path").

The robot runs in a child process (tests/fleet/fleet_reconnect_robot.py) that orders
the two threads exactly as the deadlock needed them; the e-stop is published by this
test on the real Mosquitto the robot's proxy forwards to. The robot has a 5 s deadman:
with the deadlock, it stayed armed anyway (the blocked link thread runs the deadman).
"""

from __future__ import annotations

import contextlib
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import paho.mqtt.client as mqtt
import pytest

from beambots.fleet import Fleet, LocalBroker
from beambots.fleet import _messages as m
from beambots.fleet._link import FleetLink
from beambots.fleet._mqtt import VERSION, Topics, stop_client

WAIT = 30.0
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def broker() -> Iterator[LocalBroker]:
    with LocalBroker() as b:
        yield b


def test_an_estop_reaches_a_robot_whose_link_dropped_before_its_online_was_acknowledged(broker: LocalBroker) -> None:
    child = subprocess.Popen([sys.executable, "-m", "tests.fleet.fleet_reconnect_robot", str(broker.port)],
                             cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    op = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="beambots-operator-reconnect")
    try:
        assert child.stdout is not None and child.stdin is not None
        assert child.stdout.readline().split() == ["staged"]
        op.connect(broker.host, broker.port)
        op.loop_start()
        msg = m.instant_actions({"headerId": 0, "timestamp": m.timestamp(), "version": VERSION, "manufacturer": "*",
                                 "serialNumber": "*"}, [m.action(m.FLEET_ESTOP, "stop", operator="ann",
                                                                 reason="person in cell")])
        op.publish(Topics("uagv").estop, m.encode(msg), qos=1, retain=True).wait_for_publish(WAIT)
        child.stdin.write("estop sent\n")
        child.stdin.flush()
        answer = child.stdout.readline().split()
        assert answer[:1] == ["held"], (f"the fleet e-stop never reached the robot (it is {answer[1:]}): paho's "
                                        "network thread and the link thread are deadlocked on _online_lock / "
                                        "_out_message_mutex")
    finally:
        op.disconnect()
        op.loop_stop()
        child.kill()
        child.wait()
        for pipe in (child.stdin, child.stdout):
            if pipe is not None:
                pipe.close()


_LOCK, _RLOCK = type(threading.Lock()), type(threading.RLock())


class _NoRobot:
    """Just enough of a robot for a link that is made, never started (no callback reaches it)."""

    name = "lockfree"
    safety_controller = None
    pubsub = None
    operational_state = "idle"

    def emergency_disarm(self, **kw: object) -> None:
        raise AssertionError("no paho callback disarms on its own thread")


class _Subscriber:
    def __init__(self) -> None:
        self.topics: list[object] = []

    def subscribe(self, topics: object) -> None:
        self.topics.append(topics)


class _Msg:
    def __init__(self, topic: str, payload: bytes) -> None:
        self.topic, self.payload, self.retain = topic, payload, False


def test_no_paho_callback_waits_for_a_lock_the_link_holds_around_paho_calls() -> None:
    # paho runs on_publish under its _out_message_mutex (and every callback under
    # _in_callback_mutex): a callback that waited for a lock the link holds around a
    # paho call would deadlock paho's thread against the publisher. Each callback is
    # run here, on a thread of its own, while this thread holds every lock of the link.
    link = FleetLink(_NoRobot(), Fleet(url="mqtt://127.0.0.1:1", serial_number="lockfree"))  # type: ignore[arg-type]
    estop = m.encode(m.instant_actions({"headerId": 0, "timestamp": m.timestamp(), "version": VERSION,
                                        "manufacturer": "*", "serialNumber": "*"},
                                       [m.action(m.FLEET_ESTOP, "stop", operator="ann", reason="drill")]))
    sub = _Subscriber()
    link._online_pending = True  # an ONLINE is awaited: on_publish hands its mid over
    calls = {
        "on_connect": lambda: link._on_connect(sub, None, None, 0, None),
        "on_connect_fail": lambda: link._on_connect_fail(sub, None),
        "on_publish": lambda: link._on_publish(sub, None, 7, 0, None),
        "on_message (e-stop)": lambda: link._on_message(sub, None, _Msg(link.topics.estop, estop)),
        "on_message (instantActions)": lambda: link._on_message(sub, None, _Msg(link._t["instantActions"], b"{}")),
        "on_disconnect": lambda: link._on_disconnect(sub, None, None, 0, None),
    }
    # Every lock the link has, whatever it is named: a lock added later is covered too.
    locks = [v for v in vars(link).values() if isinstance(v, (_LOCK, _RLOCK))]
    assert len(locks) >= 2, f"the link's locks were not found: {sorted(vars(link))}"
    try:
        with contextlib.ExitStack() as held:
            for lock in locks:
                held.enter_context(lock)
            for name, call in calls.items():
                t = threading.Thread(target=call, name=f"paho-callback:{name}", daemon=True)
                t.start()
                t.join(WAIT)
                assert not t.is_alive(), f"{name} waits for a lock the link holds while it calls paho"
        events = []
        while not link._events.empty():
            events.append(link._events.get_nowait()[0])
        # Each callback did its work: the subscription, the hold, the hand-overs.
        assert sub.topics and link.hold is not None and link._estops.get_nowait() is not None
        assert events == ["connected", "published", "actions", "disconnected"]
    finally:
        stop_client(link._client)
