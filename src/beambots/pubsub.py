"""Hierarchical, non-blocking publish/subscribe.

Topics are tuples of strings (``("state_machine",)``, ``("safety", "error")``). A
subscription names a prefix and receives every message whose topic starts with it;
the empty prefix ``()`` receives everything.

Publishing never blocks the safety path (docs/design.md: the controller
publishes while it holds a robot's write lock):

* queue subscribers have a bounded queue; when it is full the OLDEST message is
  dropped (a lagging reader still sees the latest state) and ``overflowed`` counts it;
* callback subscribers never run on the publisher's thread: each :class:`PubSub`
  owns one dispatcher thread (started on the first ``subscribe_callback``) that calls
  them in publication order; its own queue is bounded the same way and its drops are
  counted in :attr:`PubSub.callback_overflowed`.

Every message carries a monotonic and a wall-clock timestamp taken at publication.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

__all__ = ["PubSub", "Subscription", "CallbackSubscription", "Message", "Transition",
           "HardwareError", "DisarmCompleted"]

_log = logging.getLogger("beambots.pubsub")

Topic = tuple[str, ...]


@dataclass(frozen=True, slots=True)
class Message:
    """One published message.

    Attributes:
        path: the topic it was published on.
        payload: whatever the publisher sent.
        monotonic: ``time.monotonic()`` (or the PubSub's clock) at publication.
        wall: ``time.time()`` at publication.
    """

    path: Topic
    payload: Any
    monotonic: float
    wall: float


@dataclass(frozen=True, slots=True)
class Transition:
    """A safety state change, published on ``("state_machine",)``.

    Attributes:
        from_state: state before (a ``SafetyState``).
        to_state: state after.
        cause: why (``"api"``, ``"command"``, ``"callbacks"``, ``"topology_failure"``,
            ``"robot_down"``, ``"shutdown"``, ``"signal"``, ``"guardian"``).
    """

    from_state: Any
    to_state: Any
    cause: str | None = None


@dataclass(frozen=True, slots=True)
class HardwareError:
    """A reported hardware error, published on ``("safety", "error")``; changes no state."""

    path: Topic
    error: Any


@dataclass(frozen=True, slots=True)
class DisarmCompleted:
    """A disarm run finished; published on ``("safety", "disarm")`` with its report."""

    report: Any


def _check_topic(path: object, what: str) -> Topic:
    if not isinstance(path, tuple) or not all(isinstance(p, str) and p for p in path):
        raise TypeError(f"{what} must be a tuple of non-empty str, got {path!r}")
    return path


class Subscription:
    """A bounded queue of messages whose topic starts with :attr:`prefix`.

    Made by :meth:`PubSub.subscribe`. Also a context manager (closes on exit).
    """

    def __init__(self, pubsub: PubSub, prefix: Topic, maxsize: int) -> None:
        self.prefix = prefix
        self.maxsize = maxsize
        self.overflowed = 0
        self._pubsub = pubsub
        self._cond = threading.Condition(threading.Lock())
        self._queue: collections.deque[Message] = collections.deque()
        self.closed = False

    def _deliver(self, msg: Message) -> None:
        # Called by the publisher: O(1) under a lock that get() only holds briefly.
        with self._cond:
            if len(self._queue) >= self.maxsize:
                self._queue.popleft()
                self.overflowed += 1
            self._queue.append(msg)
            self._cond.notify()

    def get(self, timeout: float | None = None) -> Message | None:
        """Next message, waiting up to ``timeout`` seconds (forever if None).

        Returns:
            The oldest queued :class:`Message`, or None on timeout (or when closed
            and empty).
        """
        with self._cond:
            if not self._queue and not self.closed:
                self._cond.wait_for(lambda: self._queue or self.closed, timeout)
            return self._queue.popleft() if self._queue else None

    def get_nowait(self) -> Message | None:
        """The oldest queued message, or None if there is none."""
        with self._cond:
            return self._queue.popleft() if self._queue else None

    def drain(self) -> list[Message]:
        """Every queued message, oldest first, without waiting."""
        with self._cond:
            out = list(self._queue)
            self._queue.clear()
            return out

    def __len__(self) -> int:
        return len(self._queue)

    def close(self) -> None:
        """Stop receiving; wakes a waiting :meth:`get`."""
        self._pubsub._remove(self)
        with self._cond:
            self.closed = True
            self._cond.notify_all()

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class CallbackSubscription:
    """A callback subscription (see :meth:`PubSub.subscribe_callback`)."""

    def __init__(self, pubsub: PubSub, prefix: Topic, fn: Callable[[Message], object]) -> None:
        self.prefix = prefix
        self.fn = fn
        self.errors = 0
        self._pubsub = pubsub
        self.closed = False

    def _deliver(self, msg: Message) -> None:
        self._pubsub._enqueue_callback(self, msg)

    def close(self) -> None:
        """Stop receiving; messages already queued for it are skipped."""
        self.closed = True
        self._pubsub._remove(self)

    def __enter__(self) -> CallbackSubscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class PubSub:
    """A registry of subscriptions; one per robot by default.

    Args:
        clock: monotonic clock for :attr:`Message.monotonic` (injectable in tests).
        callback_maxsize: bound of the dispatcher's queue for callback subscribers.
    """

    def __init__(self, *, clock: Callable[[], float] = time.monotonic,
                 callback_maxsize: int = 4096) -> None:
        if callback_maxsize < 1:
            raise ValueError(f"callback_maxsize must be >= 1, got {callback_maxsize}")
        self._clock = clock
        self._lock = threading.Lock()
        # prefix -> subscribers. Replaced, never mutated, so publish() reads it lock-free.
        self._subs: dict[Topic, tuple[Subscription | CallbackSubscription, ...]] = {}
        self._cb_cond = threading.Condition(threading.Lock())
        self._cb_queue: collections.deque[tuple[CallbackSubscription, Message]] = collections.deque()
        self._cb_maxsize = callback_maxsize
        self._dispatcher: threading.Thread | None = None
        self._cb_busy = False
        self._closing = False
        self.callback_overflowed = 0
        self.published = 0

    def publish(self, path: Topic, payload: Any) -> Message:
        """Deliver ``payload`` on topic ``path`` to every matching subscriber.

        Never blocks on a subscriber: queues are bounded (oldest dropped) and
        callbacks run on the dispatcher thread.

        Returns:
            The :class:`Message` delivered.

        Raises:
            TypeError: ``path`` is not a tuple of non-empty str.
        """
        _check_topic(path, "topic")
        msg = Message(path, payload, self._clock(), time.time())
        subs = self._subs
        self.published += 1
        for i in range(len(path) + 1):
            for sub in subs.get(path[:i], ()):
                sub._deliver(msg)
        return msg

    def subscribe(self, prefix: Topic = (), maxsize: int = 1024) -> Subscription:
        """Queue subscriber for every topic starting with ``prefix``.

        Raises:
            TypeError: bad prefix. ValueError: ``maxsize`` < 1.
        """
        _check_topic(prefix, "prefix")
        if not isinstance(maxsize, int) or maxsize < 1:
            raise ValueError(f"maxsize must be an int >= 1, got {maxsize!r}")
        sub = Subscription(self, prefix, maxsize)
        self._add(sub)
        return sub

    def subscribe_callback(self, prefix: Topic, fn: Callable[[Message], object]) -> CallbackSubscription:
        """Call ``fn(message)`` for every topic starting with ``prefix``.

        ``fn`` runs on this PubSub's dispatcher thread (``beambots-pubsub``), never on
        the publisher's, in publication order; an exception is logged and counted in
        the subscription's ``errors``, and delivery goes on.
        """
        _check_topic(prefix, "prefix")
        if not callable(fn):
            raise TypeError(f"subscriber callback must be callable, got {fn!r}")
        sub = CallbackSubscription(self, prefix, fn)
        with self._cb_cond:
            if self._dispatcher is None:
                self._dispatcher = threading.Thread(target=self._dispatch, name="beambots-pubsub",
                                                    daemon=True)
                self._dispatcher.start()
        self._add(sub)
        return sub

    def _add(self, sub: Subscription | CallbackSubscription) -> None:
        with self._lock:
            new = dict(self._subs)
            new[sub.prefix] = new.get(sub.prefix, ()) + (sub,)
            self._subs = new

    def _remove(self, sub: Subscription | CallbackSubscription) -> None:
        with self._lock:
            new = dict(self._subs)
            left = tuple(s for s in new.get(sub.prefix, ()) if s is not sub)
            if left:
                new[sub.prefix] = left
            else:
                new.pop(sub.prefix, None)
            self._subs = new

    def _enqueue_callback(self, sub: CallbackSubscription, msg: Message) -> None:
        with self._cb_cond:
            if len(self._cb_queue) >= self._cb_maxsize:
                self._cb_queue.popleft()
                self.callback_overflowed += 1
            self._cb_queue.append((sub, msg))
            self._cb_cond.notify()

    def _dispatch(self) -> None:
        while True:
            with self._cb_cond:
                self._cb_cond.wait_for(lambda: self._cb_queue or self._closing)
                if not self._cb_queue:
                    return
                sub, msg = self._cb_queue.popleft()
                self._cb_busy = True
            try:
                if not sub.closed:
                    sub.fn(msg)
            except Exception:
                sub.errors += 1
                _log.exception("pubsub callback %r failed on %s", sub.fn, msg.path)
            finally:
                with self._cb_cond:
                    self._cb_busy = False
                    if not self._cb_queue:
                        self._cb_cond.notify_all()  # wakes flush()

    def flush(self, timeout: float | None = None) -> bool:
        """Wait until every queued callback message has been delivered.

        Returns:
            True if the queue emptied within ``timeout``.
        """
        with self._cb_cond:
            return self._cb_cond.wait_for(lambda: not self._cb_queue and not self._cb_busy, timeout)

    @property
    def subscriber_count(self) -> int:
        return sum(len(v) for v in self._subs.values())

    def close(self, timeout: float | None = 1.0) -> None:
        """Stop the dispatcher after it delivered what is queued, and join it."""
        with self._cb_cond:
            self._closing = True
            self._cb_cond.notify_all()
            t = self._dispatcher
        if t is not None and t is not threading.current_thread():
            t.join(timeout)
