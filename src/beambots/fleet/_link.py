"""A robot's fleet link: one MQTT connection, its own threads, never on the safety path.

Threads (each owned and joined by :meth:`FleetLink.close`):

* paho's network thread (``loop_start``): connects, reconnects, receives. Its
  callbacks only record and enqueue, except for the fleet e-stop: it sets the hold at
  once (so an arm racing the e-stop is refused at its flip, through the ArmGate) and
  hands the disarm to the e-stop thread, before anything else (no log line, no event
  for the link thread): paho's thread never waits for a disarm, so a slow or hung
  disarm callback cannot stall its keepalive, its acknowledgements or the next
  message (a release, a newer e-stop).

  No paho callback takes a lock of ours, nor waits for anything: they set attributes
  and put on :class:`queue.SimpleQueue` (unbounded, its put never blocks). paho runs
  some callbacks under its own mutexes (``on_publish`` under ``_out_message_mutex``,
  which ``Client.publish`` of a QoS 1 message takes too), so a callback that took a
  lock held around a paho call would deadlock the two threads: paho's would read
  nothing more (no e-stop, no keepalive) and the link thread would never run the
  deadman again. Holding ``_publish_lock`` around a publish is therefore safe, and
  the rule is on the callbacks' side: keep them lock-free.
* ``beambots-fleet:<robot>:estop``: parked on a queue, it runs each e-stop's disarm
  the moment the hold is set; it does nothing else, so it is never busy with a
  publish when an e-stop arrives (a disarm never waits on a publish).
* ``beambots-fleet:<robot>``: publishes (connection, state, factsheet), parses instant
  actions and runs the deadman clock; it learns of the robot through the robot's
  pub/sub subscriptions (``("state_machine",)``, ``("safety", "error")``).
* one short-lived thread per running arm/disarm/force-disarm action and per deadman
  disarm (they block for as long as the safety API does), at most :data:`MAX_RUNNING`
  at once, disarms counted apart (nothing else can make a disarm busy); the requests
  (state, factsheet) are answered on the link thread.

The safety controller never waits on any of them: they call its public API like any
other caller, and a dead broker only means messages are not sent.
"""

from __future__ import annotations

import collections
import json
import logging
import queue
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from datetime import datetime
from typing import Any, Protocol

from .. import authority
from .._generated.safety_machine import FAULT_STATES, RejectCode, SafetyState
from ..errors import DisarmFailed, SafetyError
from ..safety import Blocker
from . import _messages as m
from ._config import Fleet
from ._mqtt import Topics, is_failure, make_client, reason_text, stop_client

__all__ = ["FleetLink", "FleetRobot", "ESTOP_CAUSE", "LINK_LOST_CAUSE", "FLEET_CAUSE", "CAPABILITY"]

log = logging.getLogger("beambots.fleet")

ESTOP_CAUSE = "fleet_estop"         # the disarm a fleet e-stop runs
LINK_LOST_CAUSE = "fleet_link_lost"  # the disarm the deadman runs
FLEET_CAUSE = "fleet"                # every instant action's request: the front end that asked
# The capability each instant action needs (read, disarm, arm, force_disarm, execute):
# what an authority decision is asked about, see FleetLink.admit.
CAPABILITY = {m.ARM: "arm", m.DISARM: "disarm", m.FORCE_DISARM: "force_disarm",
              m.STATE_REQUEST: "read", m.FACTSHEET_REQUEST: "read"}
# The operator op each capability stands for, as the authority model names requests.
_OP_OF = {"arm": "arm", "disarm": "disarm", "force_disarm": "force_disarm", "read": "status"}
# A disarm has its own MAX_RUNNING slots (no other action can make it busy) and is run
# again under a repeated actionId. Not forceDisarm: that acknowledges an error, and a
# replayed acknowledgement must not clear a new error nobody has looked at.
_DISARMS = frozenset((m.DISARM,))
# Answered on the link thread itself: the state message that follows is the answer.
_READS = frozenset((m.STATE_REQUEST, m.FACTSHEET_REQUEST))
# An arm in the same message as one of these is refused (CONFLICTING_ACTION).
_MAKES_SAFE = frozenset((m.DISARM, m.FORCE_DISARM))
MAX_RUNNING = 8        # actions running at once, per lane (disarms, others); more are answered FAILED busy
KEEP_ACTIONS = 32      # instantActionStates reported (the newest)
KEEP_IDS = 4096        # actionIds remembered so a duplicate is executed once
KEEP_ERRORS = 8        # hardware errors / refused messages reported (the newest)
OP_POLL = 0.2          # seconds between reads of the operational state (it has no topic)


# What a state message says, header aside: (snapshot, actions, hardware errors,
# message errors); two equal contents make the same message.
_Content = tuple[m.Snapshot, tuple[m.ActionRecord, ...], tuple[dict[str, Any], ...], tuple[dict[str, Any], ...]]


class FleetRobot(Protocol):
    """What the link needs of a running robot (``beambots.Robot`` is one)."""

    name: str
    safety_controller: Any
    pubsub: Any

    @property
    def operational_state(self) -> str: ...

    def emergency_disarm(self, *, cause: str = ..., reason: object = ..., timeout: float | None = ...) -> None: ...


class FleetLink:
    """The robot side of the fleet (see the module docstring for its threads).

    Args:
        robot: the running robot.
        fleet: its :class:`Fleet` settings.
        guardian_health: returns the guardian's health as JSON-ready data (or None).
        clock: monotonic clock of the deadman and the state interval.
        wall: wall clock (seconds since the epoch) an instant action's header
            timestamp is compared with.
    """

    def __init__(self, robot: FleetRobot, fleet: Fleet, *,
                 guardian_health: Callable[[], Any] = lambda: None,
                 clock: Callable[[], float] = time.monotonic, wall: Callable[[], float] = time.time) -> None:
        self.robot = robot
        self.fleet = fleet
        self.manufacturer = fleet.manufacturer
        self.serial = fleet.serial_number or robot.name
        self.topics = Topics(fleet.interface)
        self._t = {t: self.topics.robot(self.manufacturer, self.serial, t)
                   for t in ("connection", "state", "factsheet", "instantActions")}
        self._guardian_health = guardian_health
        self._clock = clock
        self._wall = wall
        self._headers = m.Headers(self.manufacturer, self.serial)
        self._events: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self._lock = threading.Lock()  # guards the small records below, never held while calling out
        self._publish_lock = threading.Lock()  # builds and sends one state message at a time
        self._last_content: _Content | None = None  # what the last state message said
        self._hold: dict[str, Any] | None = None
        # The newest header timestamp of the e-stops received while the hold is in place:
        # what a release must be after (docs/fleet.md, "The fleet e-stop").
        self._hold_stamp: datetime | None = None
        self._actions: collections.OrderedDict[str, m.ActionRecord] = collections.OrderedDict()
        self._seen: collections.OrderedDict[str, None] = collections.OrderedDict()
        self._hw_errors: collections.deque[dict[str, Any]] = collections.deque(maxlen=KEEP_ERRORS)
        self._msg_errors: collections.deque[dict[str, Any]] = collections.deque(maxlen=KEEP_ERRORS)
        # Running action/disarm threads -> whether each is in the disarm lane.
        self._running: dict[threading.Thread, bool] = {}
        # Fleet arms started and not yet ended, and whether a fleet disarm was admitted
        # after one of them: then every arm is refused at the flip until they end (an
        # arm still routing through its command must not arm after that disarm).
        self._arms_in_flight = 0
        self._arm_revoked = False
        self._connected = threading.Event()
        self._online = threading.Event()  # the broker acknowledged our ONLINE
        # The mid of this connection's ONLINE, and whether its PUBACK is awaited: the
        # link thread writes both, paho's on_publish only reads the second (no lock, see
        # the module docstring), and the link thread compares the mid it is handed.
        self._online_mid: int | None = None
        self._online_pending = False
        self._connected_since: str | None = None
        self._down_since: float | None = clock()  # not connected yet counts as down
        # When the current connection came up; it resets the deadman clock (clears
        # _down_since) only once it has stayed up for fleet.uptime_needed seconds.
        self._up_since: float | None = None
        self.connects = 0  # connections made (a flapping link, a taken-over client id shows here)
        self._deadman_running = False  # a deadman disarm is in flight
        self._last_seen: tuple[Any, Any] = (None, None)  # (state, causes) last read
        self.deadman_disarms = 0
        self.estop_disarms = 0
        # CLOCK_MONOTONIC ns of the last e-stop message's arrival in our callback and of
        # its hold being set (the benchmark splits the e-stop's latency with them).
        self.estop_received_ns: int | None = None
        self.estop_held_ns: int | None = None
        self._closing = False
        self._subs: list[Any] = []
        user, password = fleet.credentials
        self._client = make_client(f"beambots-{self.manufacturer}-{self.serial}", fleet.address,
                                   username=user, password=password, ca_file=fleet.ca_file)
        # VDA 5050 "Connection": the last will is CONNECTION_BROKEN, retained, QoS 1; its
        # header is fixed when set, so its headerId and timestamp are those of the connect.
        self._client.will_set(self._t["connection"], m.encode(m.connection(
            self._headers.take("connection"), m.CONNECTION_BROKEN)), qos=1, retain=True)
        self._client.reconnect_delay_set(min_delay=1, max_delay=max(2, fleet.keepalive))
        self._client.on_connect = self._on_connect
        self._client.on_disconnect = self._on_disconnect
        self._client.on_message = self._on_message
        self._client.on_publish = self._on_publish
        self._client.on_connect_fail = self._on_connect_fail
        self._last_error: str | None = None  # why the last connection attempt failed
        self._thread = threading.Thread(target=self._loop, name=f"beambots-fleet:{robot.name}", daemon=True)
        # The holds to disarm for, in arrival order; None ends the e-stop thread. A C
        # queue: its put is one lock release, the cheapest wake-up Python has.
        self._estops: queue.SimpleQueue[dict[str, Any] | None] = queue.SimpleQueue()
        self._estop_thread = threading.Thread(target=self._estop_loop, name=f"beambots-fleet:{robot.name}:estop",
                                              daemon=True)

    # ------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Start connecting (in the background) and the link thread; never blocks on the network."""
        ctl = self.robot.safety_controller
        ctl.add_arm_gate(self.robot.name, self)
        ps = self.robot.pubsub
        self._subs = [ps.subscribe_callback(("state_machine",), self._on_transition),
                      ps.subscribe_callback(("safety", "error"), self._on_hardware_error)]
        self._estop_thread.start()
        self._thread.start()
        a = self.fleet.address
        self._client.connect_async(a.host, a.port, keepalive=self.fleet.keepalive)
        self._client.loop_start()

    def close(self, timeout: float = 5.0) -> None:
        """Orderly stop: last state, ``OFFLINE`` (retained), disconnect, join every thread.

        Runs on the caller's thread (the robot's stop). Idempotent.
        """
        if self._closing:
            return
        self._closing = True
        for s in self._subs:
            s.close()
        self._events.put(("stop", None))
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        deadline = time.monotonic() + timeout
        with self._lock:
            running = list(self._running)
        for t in running:
            t.join(max(0.0, deadline - time.monotonic()))
            if t.is_alive():
                log.error("robot %s: fleet action thread %s still running at close; abandoned", self.robot.name,
                          t.name)
        if self._connected.is_set():
            self._publish_state()
            info = self._client.publish(self._t["connection"], m.encode(m.connection(
                self._headers.take("connection"), m.OFFLINE)), qos=1, retain=True)
            try:
                info.wait_for_publish(max(0.1, deadline - time.monotonic()))
            except (RuntimeError, ValueError) as exc:
                log.info("robot %s: OFFLINE not confirmed by the broker: %s", self.robot.name, exc)
        stop_client(self._client)
        # paho's thread is joined: no e-stop can arrive any more. One that arrived while
        # we were closing is still disarmed (the queue is in order, the end comes last).
        self._estops.put(None)
        if self._estop_thread.is_alive() and self._estop_thread is not threading.current_thread():
            self._estop_thread.join(max(0.1, deadline - time.monotonic()))
            if self._estop_thread.is_alive():
                log.error("robot %s: fleet e-stop thread still disarming at close; abandoned", self.robot.name)
        with self._lock:  # an e-stop may have started a disarm while we were closing
            late = list(self._running)
        for t in late:
            t.join(max(0.1, deadline - time.monotonic()))
        try:
            self.robot.safety_controller.remove_arm_gate(self.robot.name, self)
        except SafetyError:
            pass  # the robot was already forgotten: its gates went with it

    # --------------------------------------------------------------- reads
    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    def wait_connected(self, timeout: float | None = None) -> bool:
        """Wait until the broker acknowledged this connection's ONLINE (True) or ``timeout``."""
        return self._online.wait(timeout)

    @property
    def last_error(self) -> str | None:
        """Why the last attempt to reach the broker failed (None once connected)."""
        return self._last_error

    @property
    def hold(self) -> dict[str, Any] | None:
        """The fleet e-stop holding this robot ({operator, reason, actionId, since}) or None."""
        h = self._hold
        return dict(h) if h else None

    def arm_blockers(self) -> Sequence[Blocker]:
        """ArmGate: a held robot refuses arm with ``fleet_estop``; while a fleet disarm
        came after a fleet arm still under way, every arm is refused with ``disarming``.
        Two attribute reads."""
        if self._arm_revoked:
            return (Blocker(RejectCode.DISARMING, "a fleet disarm arrived after this fleet arm was asked for: the "
                            "arm is not run (arm again once the disarm is done)"),)
        h = self._hold
        if h is None:
            return ()
        return (Blocker(RejectCode.FLEET_ESTOP, f"fleet e-stop held since {h['since']} by "
                        f"{h['operator']}: {h['reason'] or 'no reason given'}; release with beambots fleet release"),)

    # ------------------------------------------------- paho callbacks (network thread)
    def _on_connect(self, client: Any, userdata: Any, flags: Any, reason: Any, properties: Any) -> None:
        if is_failure(reason):
            log.warning("robot %s: broker %s refused the connection: %s", self.robot.name, self.fleet.address,
                        reason_text(reason))
            return
        self._last_error = None
        client.subscribe([(self._t["instantActions"], 0), (self.topics.estop, 1)])
        self._events.put(("connected", None))

    def _on_connect_fail(self, client: Any, userdata: Any) -> None:
        # paho calls this from inside the ``except OSError`` around its connect attempt
        # and then retries silently; the exception is the only place the cause (a wrong
        # CA, a refused port) is named, so read it here and say it once per cause.
        exc = sys.exc_info()[1]
        text = f"{type(exc).__name__}: {exc}" if exc is not None else "the connection attempt failed"
        if text != self._last_error:
            self._last_error = text
            hint = ""
            if self.fleet.address.tls:
                hint = f" (TLS, CA file {self.fleet.ca_file or 'the system default'})"
            log.error("robot %s: cannot connect to fleet broker %s%s: %s; retrying", self.robot.name,
                      self.fleet.address, hint, text)

    def _on_disconnect(self, client: Any, userdata: Any, flags: Any, reason: Any, properties: Any) -> None:
        self._events.put(("disconnected", reason_text(reason)))

    def _on_publish(self, client: Any, userdata: Any, mid: int, reason: Any, properties: Any) -> None:
        # paho calls this holding its _out_message_mutex, which the link thread's
        # publish needs: hand the mid to the link thread, take no lock (module docstring).
        # _online_pending is set before the ONLINE is published, so its PUBACK is never
        # missed; while nothing is pending, a state's publish wakes nobody.
        if self._online_pending:
            self._events.put(("published", mid))

    def _on_message(self, client: Any, userdata: Any, msg: Any) -> None:
        if msg.topic != self.topics.estop:
            # The retain flag travels with the payload: a retained instant action is refused.
            self._events.put(("actions", (msg.payload, bool(msg.retain))))
            return
        self.estop_received_ns = time.monotonic_ns()
        try:
            self._on_estop(msg.payload)
        except Exception:
            # An exception out of a callback ends paho's network thread: no more e-stops,
            # no reconnects. Say it loudly and keep the thread.
            log.critical("robot %s: handling a fleet e-stop message raised", self.robot.name, exc_info=True)

    def _on_estop(self, payload: bytes) -> None:
        """Hold first, then hand the disarm to the e-stop thread; everything else after."""
        if not payload:
            return  # a cleared retained message: nothing is asserted (a hold stays)
        try:
            header, actions = m.parse_instant_actions(payload, manufacturer=None, serial=None,
                                                      known=(m.FLEET_ESTOP, m.FLEET_RELEASE))
        except m.MessageError as exc:
            self._events.put(("message_error", (f"fleet e-stop message refused: {exc}", None)))
            return
        good = [a for a in actions if a.error is None]
        last = good[-1] if good else None  # one message says one thing: its last valid action wins
        stamp = m.parse_timestamp(header["timestamp"])
        if last is not None and last.action_type == m.FLEET_ESTOP:
            hold = {"operator": last.parameters["operator"], "reason": str(last.parameters.get("reason", "")),
                    "actionId": last.action_id, "since": m.timestamp()}
            held = self._hold_stamp if self._hold is not None else None
            self._hold = hold  # who and why: the e-stop received last (each one re-asserts the hold)
            # The newest stamp, never the last received: an older e-stop delivered late
            # (paho re-sends a QoS 1 publish with its original payload once its
            # sender's link is back; a replay) holds too, but must not lower the bar a
            # release has to clear below the newer e-stop already holding the robot.
            if held is None or (stamp is not None and stamp > held):
                self._hold_stamp = stamp
            self.estop_held_ns = time.monotonic_ns()
            # The disarm request first: the hold above already refuses every arm, and
            # the e-stop thread starts the disarm while this thread goes back to the
            # network (a disarm here would hold paho's keepalive for as long as the
            # slowest callback). The refusals below wake the link thread, after it.
            self._estops.put(hold)
            self.estop_disarms += 1
        for a in actions:
            if a.error is not None:
                self._events.put(("message_error", (f"fleet e-stop action refused: {a.error[1]}", a.action_id)))
        if last is None or last.action_type == m.FLEET_ESTOP:
            return
        held = self._hold_stamp
        if self._hold is not None and held is not None and (stamp is None or stamp <= held):
            # An older release (a replay, or one that crossed a newer e-stop) must not
            # lift a newer hold; nor may one whose age cannot be read, nor one of the
            # same millisecond (which came first cannot be told). Fail safe: held.
            self._events.put(("message_error", (
                f"fleet release {last.action_id!r} refused: its timestamp {header['timestamp']!r} is not "
                f"after that of the newest e-stop holding this robot ({held.isoformat()})", last.action_id)))
            return
        was, self._hold, self._hold_stamp = self._hold, None, None
        if was is not None:
            log.warning("robot %s: fleet e-stop released by %s: %s", self.robot.name,
                        last.parameters["operator"], last.parameters["reason"])
        self._events.put(("publish", None))

    def _estop_loop(self) -> None:
        """The e-stop thread: each hold's disarm, the moment paho's thread hands it over."""
        while True:
            hold = self._estops.get()
            if hold is None:
                return
            try:
                self._disarm(ESTOP_CAUSE, hold)
            except Exception:
                # This thread is the only one that disarms for an e-stop: it must outlive
                # whatever one disarm raised (the hold stays: no arm is admitted).
                log.critical("robot %s: the fleet e-stop's disarm raised", self.robot.name, exc_info=True)

    # ------------------------------------------------ pubsub callbacks (dispatcher)
    def _on_transition(self, msg: Any) -> None:
        to_state = getattr(msg.payload, "to_state", None)
        if to_state is not None:
            try:
                causes = self.robot.safety_controller.last_causes(self.robot.name)
            except SafetyError:
                causes = self._last_seen[1]
            self._last_seen = (to_state, causes)
        if to_state == SafetyState.ARMED:
            with self._lock:
                # Arming means someone judged the robot fit: earlier warnings are history.
                self._hw_errors.clear()
        if self._disarm_under_way():
            # Not even a wake-up for the link thread while a disarm runs (see _run: a
            # disarming state is not reported); the transition that ends the disarm
            # comes through here after the state left disarming, and wakes it then.
            return
        self._events.put(("moved", None))

    def _on_hardware_error(self, msg: Any) -> None:
        p = msg.payload
        with self._lock:
            self._hw_errors.append(m.hardware_error(getattr(p, "path", ()), getattr(p, "error", p), msg.wall))
        self._events.put(("publish", None))

    # --------------------------------------------------------- the link thread
    def _loop(self) -> None:
        try:
            self._run()
        except BaseException:
            # Fail safe: a link that cannot run its deadman must not leave an armed robot
            # believing it is supervised.
            log.critical("robot %s: fleet link thread failed", self.robot.name, exc_info=True)
            if self.fleet.deadman is not None:
                self._spawn("deadman", self._disarm, LINK_LOST_CAUSE, "the fleet link thread failed")
            raise

    def _run(self) -> None:
        last_state = -1e9
        last_op: object = None
        while True:
            now = self._clock()
            wait = OP_POLL
            if self._connected.is_set():  # no state is sent while cut off: no need to wake for one
                wait = min(wait, max(0.0, last_state + self.fleet.state_interval - now))
            for due in (self._deadman_due(), self._stable_due()):
                if due is not None and due > now:
                    wait = min(wait, due - now)  # wake exactly when the deadman expires or the link proves stable
            try:
                batch = [self._events.get(timeout=wait)]
            except queue.Empty:
                batch = []
            # Whatever else is queued is handled now too, and answered with ONE state
            # message: a burst (an e-stop's transitions) costs one message, not five.
            while True:
                try:
                    batch.append(self._events.get_nowait())
                except queue.Empty:
                    break
            publish = moved = False
            for kind, arg in batch:
                if kind == "stop":
                    return
                if kind == "moved":
                    moved = True
                    continue
                try:
                    publish = self._handle_event(kind, arg) or publish
                except Exception:
                    # One event that cannot be handled (a message no check foresaw) must
                    # not end the thread that runs the deadman and answers every action.
                    log.critical("robot %s: fleet link could not handle a %s event; it goes on", self.robot.name,
                                 kind, exc_info=True)
                    publish = True
            self._check_uptime()
            self._check_deadman()
            op = self._operational_state()
            if op != last_op:
                last_op = op
                moved = True
            due = self._clock() - last_state >= self.fleet.state_interval
            if moved and not (publish or due) and self._disarm_under_way():
                # A transition into disarming (or between its steps) is not reported: its
                # end is, a moment later. Fifty robots reporting "disarming" at once spend
                # the CPU the e-stop's other robots need to start their own disarm, for a
                # state nobody acts on (an operator waits for disarmed). The periodic
                # report still goes out during a long disarm.
                moved = False
            if (publish or moved or due) and self._connected.is_set():
                # Between periodic reports, a message that would say what the last one
                # said is not sent (a burst of transitions and events, one state).
                if self._publish_state(only_if_changed=not due):
                    last_state = self._clock()

    def _handle_event(self, kind: str, arg: Any) -> bool:
        """One event of the link thread; True when a state message is due."""
        if kind == "connected":
            with self._lock:
                # Not yet a reset of the deadman clock: that waits until this connection
                # has stayed up for uptime_needed (_check_uptime).
                self._up_since = self._clock()
                self.connects += 1
                self._connected_since = m.timestamp()
            self._connected.set()
            # "Online" once the broker acknowledged our ONLINE: its PUBACK comes back
            # through on_publish as a "published" event, handled on this thread after
            # _online_mid is set below (events are in order), so no lock is needed and
            # none is held while paho publishes. This thread never waits for it.
            self._online_pending = True
            info = self._client.publish(self._t["connection"], m.encode(m.connection(
                self._headers.take("connection"), m.ONLINE)), qos=1, retain=True)
            self._online_mid = info.mid
            if info.rc == 0 and info.is_published():  # is_published raises once the link dropped again
                self._set_online()
            log.info("robot %s: fleet link up (%s)", self.robot.name, self.fleet.address)
            return True
        if kind == "disconnected":
            if self._connected.is_set():
                log.warning("robot %s: fleet link lost (%s)", self.robot.name, arg)
            self._connected.clear()
            self._online.clear()
            with self._lock:
                up, self._up_since = self._up_since, None
                if self._down_since is None:
                    self._down_since = self._clock()
                elif up is not None:
                    # Dropped before it proved stable: the link still counts as down since
                    # its first drop, so a flapping link cannot keep the deadman from firing.
                    log.warning("robot %s: fleet link dropped %.3f s after it came up (less than %g s): the deadman "
                                "counts it as down since %.3f s ago", self.robot.name, self._clock() - up,
                                self.fleet.uptime_needed, self._clock() - self._down_since)
            return False
        if kind == "published":
            if arg == self._online_mid and self._connected.is_set():
                self._set_online()
            return False
        if kind == "actions":
            payload, retained = arg
            return self._handle_actions(payload, retained)
        if kind == "message_error":
            text, aid = arg
            log.warning("robot %s: %s", self.robot.name, text)
            with self._lock:
                self._msg_errors.append(m.invalid_instant_action(text, aid))
            return True
        if kind == "factsheet":
            self._publish_factsheet()
            return False
        return kind == "publish"

    def _set_online(self) -> None:
        self._online_pending = False
        self._online.set()

    # ------------------------------------------------------------- deadman
    def _deadman_due(self) -> float | None:
        """When the deadman fires: ``deadman`` after the link went down; None while a
        connection is up (the fleet can reach the robot) or nothing is due."""
        d = self.fleet.deadman
        down = self._down_since
        return None if d is None or down is None or self._connected.is_set() else down + d

    def _stable_due(self) -> float | None:
        """When the current connection will have stayed up long enough to count as up."""
        up = self._up_since
        return None if up is None or self._down_since is None else up + self.fleet.uptime_needed

    def _check_uptime(self) -> None:
        """A connection that stayed up for ``uptime_needed`` resets the deadman clock."""
        due = self._stable_due()
        if due is not None and self._clock() >= due:
            with self._lock:
                self._down_since = None
            log.info("robot %s: fleet link up for %g s: the deadman clock is reset", self.robot.name,
                     self.fleet.uptime_needed)

    def _check_deadman(self) -> None:
        """Armed and cut off for ``deadman`` seconds: disarm. Runs after every event, so
        an arm while the link is still down past the deadman is undone at once too.

        Runs on the link thread, which also publishes: what keeps a publish from holding
        the deadman off is that it cannot wait on paho's thread. The link thread calls
        paho only through ``Client.publish``; with paho's own thread running
        (``loop_start``), publish queues the packet and wakes that thread through a
        non-blocking socket pair, never writing the broker's socket itself, and the only
        paho mutexes it takes (``_mid_generate_mutex``, ``_out_message_mutex`` for QoS 1)
        are held by paho's thread around non-blocking work and our callbacks, which take
        no lock and never block (module docstring). A dead or frozen broker therefore
        makes a publish fail or queue, never wait, and the next wake-up (at the latest
        when the deadman is due, see _run) runs this check. A link thread that dies
        disarms on its way out (_loop).
        """
        due = self._deadman_due()
        if due is None or self._clock() < due or self._deadman_running:
            return
        try:
            armed = self.robot.safety_controller.is_armed(self.robot.name)
        except SafetyError:
            return
        if not armed:
            return
        self._deadman_running = True
        self.deadman_disarms += 1
        log.critical("robot %s: no broker connection for %.3f s (deadman %.3f s) while armed: disarming",
                     self.robot.name, self._clock() - (self._down_since or 0.0), self.fleet.deadman)
        self._spawn("deadman", self._disarm, LINK_LOST_CAUSE, f"no fleet broker connection for {self.fleet.deadman} s")

    def _disarm(self, cause: str, reason: object) -> None:
        """E-stop and deadman: a direct disarm (no command routing), like any e-stop."""
        try:
            self.robot.emergency_disarm(cause=cause, reason=reason)
        except DisarmFailed as exc:
            log.critical("robot %s: %s disarm failed, robot is in error: %s", self.robot.name, cause, exc)
        except SafetyError as exc:
            log.info("robot %s: %s disarm not needed: %s", self.robot.name, cause, exc)
        finally:
            if cause == LINK_LOST_CAUSE:
                self._deadman_running = False
            self._events.put(("publish", None))

    # ------------------------------------------------------------- actions
    def _handle_actions(self, payload: bytes, retained: bool) -> bool:
        try:
            header, actions = m.parse_instant_actions(payload, manufacturer=self.manufacturer, serial=self.serial,
                                                      known=m.ROBOT_ACTIONS)
        except m.MessageError as exc:
            text = f"instantActions message refused: {exc}"
            log.warning("robot %s: %s", self.robot.name, text)
            with self._lock:
                self._msg_errors.append(m.invalid_instant_action(text, None))
            return True
        # A message that disarms arms nothing: its actions run on threads of their own,
        # so an arm beside a disarm could end after it and leave the robot armed.
        disarms = any(a.error is None and a.action_type in _MAKES_SAFE for a in actions)
        admitted: list[m.ParsedAction] = []
        refused: list[str] = []
        asked: dict[str, str] = {}  # safety action type -> the actionId of this message that runs it
        for a in actions:
            if a.action_id is not None and a.action_id in self._seen and a.action_type not in _DISARMS:
                # Executed once; its reported state stands. Never a disarm: running one
                # again is safe, while a sender that reuses ids (a counter that restarted)
                # would otherwise have its disarm silently dropped.
                refused.append(f"{a.action_id!r}: duplicate actionId, ignored")
                continue
            if a.action_id is not None:
                self._remember(a.action_id)
            if a.error is not None:
                code, text = a.error
                with self._lock:
                    self._msg_errors.append(m.invalid_instant_action(text, a.action_id))
                if a.action_id is not None:
                    self._record(a.action_id, a.action_type, m.FAILED, code, f"{code}: {text}")
                continue
            assert a.action_id is not None
            refusal = self.admit(a, header, retained=retained)
            if refusal is None and disarms and a.action_type == m.ARM:
                refusal = (m.CONFLICTING_ACTION, "this message also disarms the robot: an arm beside a disarm is "
                           "not run (send the arm in a message of its own)")
            if refusal is None and a.action_type not in _READS:
                # One message asks for each safety action once: a second would only
                # race the first (and 600 arms would be 600 threads and states).
                first = asked.setdefault(a.action_type, a.action_id)
                if first != a.action_id:
                    refusal = (m.CONFLICTING_ACTION, f"this message already asks for {a.action_type} "
                               f"(actionId {first!r}): it runs once")
            if refusal is not None:
                code, text = refusal
                refused.append(f"{a.action_type} {a.action_id!r}: {text}")
                with self._lock:
                    self._msg_errors.append(m.invalid_instant_action(f"{code}: {text}", a.action_id))
                self._record(a.action_id, a.action_type, m.FAILED, code, f"{code}: {text}"[:500])
                continue
            self._record(a.action_id, a.action_type, m.WAITING)
            admitted.append(a)
            if a.action_type in _MAKES_SAFE:
                with self._lock:
                    # In message order, here on the link thread: every fleet arm asked
                    # for before this disarm and still under way is revoked.
                    if self._arms_in_flight:
                        self._arm_revoked = True
        if refused:
            # One line per message, not per action: a flood of refused actions must not
            # turn into a flood of log lines (nor their cost, ahead of the next disarm).
            log.warning("robot %s: %d fleet action(s) refused; first: %s", self.robot.name, len(refused), refused[0])
        if not admitted:
            return True
        # WAITING is reported before any action may finish: one state message for the
        # whole message, so a message of many actions costs one publish, not one each
        # (a flood of them would otherwise hold the link thread, and a disarm behind it).
        self._publish_state()
        with self._lock:
            self._msg_errors.clear()  # a valid action supersedes earlier refusals
        for a in admitted:
            assert a.action_id is not None
            if a.action_type in _READS:
                # Nothing to wait for: answered here, with no thread (a flood of them
                # costs no thread starts) and no slot.
                if a.action_type == m.FACTSHEET_REQUEST:
                    self._events.put(("factsheet", None))
                self._record(a.action_id, a.action_type, m.FINISHED, m.OK)
                continue
            with self._lock:
                # Disarms and other actions count apart: no flood of arms or requests
                # can make a disarm busy.
                lane = a.action_type in _DISARMS
                busy = sum(1 for v in self._running.values() if v == lane) >= MAX_RUNNING
            if busy:
                self._record(a.action_id, a.action_type, m.FAILED, m.BUSY,
                             f"{m.BUSY}: {MAX_RUNNING} fleet actions already running")
                continue
            if a.action_type == m.ARM:
                with self._lock:
                    self._arms_in_flight += 1
            self._spawn(f"action:{a.action_id}", self._run_action, a, lane=lane)
        return True

    def admit(self, action: m.ParsedAction, header: Mapping[str, Any], *, retained: bool) -> tuple[str, str] | None:
        """The one place the fleet link decides whether a well-formed instant action runs.

        Runs on the link thread, before the action is reported WAITING. Refused, in
        this order: an action that arrived retained (only the fleet e-stop is a
        retained message: a retained command would run again on every reconnect and
        restart), an action type with no declared capability, and, except for a
        disarm, one whose header ``timestamp`` cannot be read, is older than
        ``fleet.action_max_age`` or that far in the future (a replay, a stale queue, a
        wrong clock). A disarm is never held back by a clock: running a late one is
        safe, refusing a current one is not. Whoever passed the broker's ACL (only
        operator accounts may publish on a robot's instantActions) may then ask for
        the action's capability (:data:`CAPABILITY`); the request the action makes
        carries the cause :data:`FLEET_CAUSE`.

        Returns:
            None to run it, else (code, why): the action is answered FAILED with that
            ``actionResult`` and never runs.
        """
        if retained:
            return (m.RETAINED_ACTION, "instant actions must not be retained (only the fleet e-stop is): a retained "
                    f"{action.action_type} would run again on every reconnect; publish it with retain=false")
        capability = CAPABILITY.get(action.action_type)
        if capability is None:
            return (m.UNKNOWN_ACTION, f"{action.action_type} needs no declared capability: not run")
        # The one authority model decides, with what this robot's Fleet grants the fleet
        # (the broker's ACL already decided who may publish here at all).
        caller = authority.Caller(FLEET_CAUSE, action.parameters.get("operator"),
                                  authority.ALL if self.fleet.capabilities is None
                                  else authority.parse(self.fleet.capabilities))
        try:
            authority.check(caller, _OP_OF[capability], robot=self.robot.name)
        except SafetyError as exc:
            return (exc.code.value, str(exc))
        if capability == "disarm":
            return None
        stamp = m.parse_timestamp(str(header.get("timestamp")))
        if stamp is None:
            return (m.STALE_ACTION, f"header timestamp {header.get('timestamp')!r} is not ISO 8601 UTC: its age "
                    "cannot be told")
        age = self._wall() - stamp.timestamp()
        bound = self.fleet.action_max_age
        if age > bound:
            return (m.STALE_ACTION, f"sent {age:.1f} s ago (header timestamp {header['timestamp']}), more than the "
                    f"{bound:g} s an instant action may be old (Fleet action_max_age)")
        if -age > bound:
            return (m.FUTURE_ACTION, f"stamped {-age:.1f} s in the future (header timestamp {header['timestamp']}), "
                    f"more than {bound:g} s: the sender's clock is wrong (keep operator clocks in step, NTP)")
        return None

    def _remember(self, action_id: str) -> None:
        self._seen[action_id] = None
        while len(self._seen) > KEEP_IDS:
            self._seen.popitem(last=False)

    def _record(self, action_id: str, action_type: str, status: str, result: str | None = None,
                description: str | None = None) -> None:
        with self._lock:
            self._actions.pop(action_id, None)
            self._actions[action_id] = m.ActionRecord(action_id, action_type, status, result, description)
            while len(self._actions) > KEEP_ACTIONS:
                self._actions.popitem(last=False)

    def _run_action(self, a: m.ParsedAction) -> None:
        """Body of an action thread: the safety API, exactly as any caller uses it."""
        assert a.action_id is not None
        self._record(a.action_id, a.action_type, m.RUNNING)
        if a.action_type in _MAKES_SAFE:
            # A disarm never waits on a publish: the link thread reports RUNNING (or, if
            # the disarm was quicker, what it ended as) while the request is under way.
            self._events.put(("publish", None))
        else:
            # Published here, before the action runs, so RUNNING is seen even when it ends at once.
            self._publish_state()
        robot = self.robot
        ctl = robot.safety_controller
        try:
            # The safety API as any caller uses it, routed the same way, with the fleet
            # recorded as the cause of every request.
            if a.action_type == m.ARM:
                ctl.arm(robot, cause=FLEET_CAUSE)
            elif a.action_type == m.DISARM:
                ctl.disarm(robot, cause=FLEET_CAUSE)
            elif a.action_type == m.FORCE_DISARM:
                log.warning("robot %s: force_disarm from the fleet by %s: %s", robot.name,
                            a.parameters["operator"], a.parameters["reason"])
                ctl.force_disarm(robot, operator=a.parameters["operator"], reason=a.parameters["reason"],
                                 cause=FLEET_CAUSE)
            elif a.action_type == m.FACTSHEET_REQUEST:
                self._events.put(("factsheet", None))
            # STATE_REQUEST: the FINISHED below publishes the state asked for.
        except SafetyError as exc:
            self._record(a.action_id, a.action_type, m.FAILED, exc.code, f"{exc.code}: {exc}"[:500])
        except Exception as exc:  # never crash the link; report what happened
            log.error("robot %s: fleet action %s raised", robot.name, a.action_type, exc_info=True)
            self._record(a.action_id, a.action_type, m.FAILED, "internal",
                         f"internal: {type(exc).__name__}: {exc}"[:500])
        else:
            self._record(a.action_id, a.action_type, m.FINISHED, m.OK)
        finally:
            if a.action_type == m.ARM:
                with self._lock:
                    self._arms_in_flight -= 1
                    if not self._arms_in_flight:
                        self._arm_revoked = False
        self._events.put(("publish", None))

    def _spawn(self, what: str, fn: Callable[..., None], *args: Any, lane: bool = True) -> None:
        def body() -> None:
            try:
                fn(*args)
            finally:
                with self._lock:
                    self._running.pop(threading.current_thread(), None)

        t = threading.Thread(target=body, name=f"beambots-fleet:{self.robot.name}:{what}", daemon=True)
        with self._lock:
            self._running[t] = lane
        t.start()

    # ------------------------------------------------------------ publishing
    def _operational_state(self) -> str | None:
        try:
            return self.robot.operational_state
        except SafetyError:
            return None

    def snapshot(self) -> m.Snapshot:
        """What a state message says now (reads only; safe from any thread)."""
        ctl = self.robot.safety_controller
        try:
            st = ctl.state(self.robot.name)
            causes = ctl.last_causes(self.robot.name)
            self._last_seen = (st, causes)
        except SafetyError:
            # Forgotten by the controller (the robot is stopping): the last state we read
            # is the truth of the final message.
            st, causes = self._last_seen
        return m.Snapshot(
            safety_state=str(st) if st is not None else "unknown",
            operational_state=self._operational_state(),
            in_fault=st is not None and SafetyState(st) in FAULT_STATES,
            last_causes=_jsonable(causes), guardian=_jsonable(self._guardian_health()),
            hold=self.hold, connected_since=self._connected_since, deadman=self.fleet.deadman)

    def _content(self) -> _Content:
        snap = self.snapshot()
        with self._lock:
            return snap, tuple(self._actions.values()), tuple(self._hw_errors), tuple(self._msg_errors)

    def state_message(self) -> dict[str, Any]:
        return self._message(self._content())

    def _message(self, content: _Content) -> dict[str, Any]:
        snap, actions, hw, msgs = content
        return m.state(self._headers.take("state"), snap, list(actions), list(hw), list(msgs))

    def _publish_state(self, *, only_if_changed: bool = False) -> bool:
        """Send a state message now (unless it would repeat the last one and
        ``only_if_changed``); True when one was sent."""
        # Retained (beyond VDA 5050, which asks it only of connection and factsheet) so
        # `beambots fleet status` sees every robot's last state and its age at once.
        # One at a time: a state's headerId order is its content's order.
        with self._publish_lock:
            if not self._connected.is_set():
                return False
            content = self._content()
            if only_if_changed and content == self._last_content:
                return False
            self._last_content = content
            self._client.publish(self._t["state"], m.encode(self._message(content)), qos=0, retain=True)
            return True

    def _disarm_under_way(self) -> bool:
        try:
            return bool(self.robot.safety_controller.is_disarming(self.robot.name))
        except SafetyError:
            return False

    def _publish_factsheet(self) -> None:
        cls = type(self.robot)
        doc = (cls.__doc__ or cls.__qualname__).strip().splitlines()[0]
        msg = m.factsheet(self._headers.take("factsheet"), series=f"{cls.__module__}.{cls.__qualname__}",
                          description=doc, state_interval=self.fleet.state_interval)
        self._client.publish(self._t["factsheet"], m.encode(msg), qos=0, retain=True)



def _jsonable(value: Any) -> Any:
    """JSON-ready copy: what JSON cannot carry (enums, paths, errors) as its str()."""
    return json.loads(json.dumps(value, default=str))
