"""beambots.pubsub: hierarchical topics, bounded queues, callback dispatch, timestamps."""

from __future__ import annotations

import threading
import time

import pytest

from beambots.pubsub import HardwareError, Message, PubSub, Transition


def test_prefix_subscriptions() -> None:
    ps = PubSub()
    everything = ps.subscribe(())
    safety = ps.subscribe(("safety",))
    errors = ps.subscribe(("safety", "error"))
    ps.publish(("safety", "error"), HardwareError(("servo",), "overcurrent"))
    ps.publish(("safety", "disarm"), "report")
    ps.publish(("state_machine",), Transition("armed", "disarming", "api"))
    assert [m.path for m in everything.drain()] == [("safety", "error"), ("safety", "disarm"),
                                                     ("state_machine",)]
    assert [m.path for m in safety.drain()] == [("safety", "error"), ("safety", "disarm")]
    assert [m.payload.error for m in errors.drain()] == ["overcurrent"]


def test_get_times_out_with_none() -> None:
    sub = PubSub().subscribe(("x",))
    assert sub.get(timeout=0.01) is None


def test_get_wakes_on_publish() -> None:
    ps = PubSub()
    sub = ps.subscribe(("x",))
    got: list[Message | None] = []
    t = threading.Thread(target=lambda: got.append(sub.get(timeout=60)))
    t.start()
    ps.publish(("x", "y"), 1)
    t.join(60)
    assert got[0].payload == 1 and got[0].path == ("x", "y")


def test_timestamps_on_every_message() -> None:
    ps = PubSub(clock=lambda: 42.0)
    sub = ps.subscribe(())
    before = time.time()
    ps.publish(("a",), None)
    msg = sub.get(0)
    assert msg.monotonic == 42.0 and before <= msg.wall <= time.time()


def test_bounded_queue_drops_oldest_and_counts() -> None:
    ps = PubSub()
    sub = ps.subscribe((), maxsize=3)
    for i in range(10):
        ps.publish(("n",), i)  # never blocks although nobody reads
    assert sub.overflowed == 7
    assert [m.payload for m in sub.drain()] == [7, 8, 9]


def test_callback_subscribers_run_on_the_dispatcher_thread() -> None:
    ps = PubSub()
    seen: list[tuple[object, str]] = []
    ps.subscribe_callback(("a",), lambda m: seen.append((m.payload, threading.current_thread().name)))
    for i in range(5):
        ps.publish(("a", "b"), i)
    assert ps.flush(60)
    assert [p for p, _ in seen] == [0, 1, 2, 3, 4]
    assert {name for _, name in seen} == {"beambots-pubsub"}
    ps.close()


def test_a_blocked_callback_never_blocks_publish() -> None:
    ps = PubSub(callback_maxsize=2)
    release = threading.Event()
    entered = threading.Event()

    def slow(m: Message) -> None:
        entered.set()
        release.wait()

    ps.subscribe_callback((), slow)
    ps.publish(("a",), 0)
    assert entered.wait(60)
    for i in range(1, 6):
        ps.publish(("a",), i)  # returns although the callback is stuck
    assert ps.callback_overflowed == 3
    release.set()
    assert ps.flush(60)
    ps.close()


def test_a_failing_callback_is_logged_and_delivery_goes_on(caplog) -> None:
    ps = PubSub()
    good: list[object] = []

    def bad(m: Message) -> None:
        raise RuntimeError("subscriber bug")

    sub = ps.subscribe_callback((), bad)
    ps.subscribe_callback((), lambda m: good.append(m.payload))
    ps.publish(("a",), 1)
    assert ps.flush(60)
    assert good == [1] and sub.errors == 1 and "subscriber bug" in caplog.text
    ps.close()


def test_close_stops_delivery() -> None:
    ps = PubSub()
    sub = ps.subscribe(())
    sub.close()
    ps.publish(("a",), 1)
    assert sub.get(0) is None and ps.subscriber_count == 0


@pytest.mark.parametrize("bad", [["a"], ("a", ""), ("a", 1), "a"])
def test_bad_topics_are_refused(bad) -> None:
    with pytest.raises(TypeError, match="tuple of non-empty str"):
        PubSub().publish(bad, None)
