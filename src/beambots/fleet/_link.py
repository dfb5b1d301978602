"""A robot's fleet link: one MQTT connection, its own threads, never on the safety path.

Threads (each owned and joined by :meth:`FleetLink.close`):

* paho's network thread (``loop_start``): connects, reconnects, receives. Its
  callbacks only record and enqueue, except for the fleet e-stop: it sets the hold at
  once (so an arm racing the e-stop is refused at its flip, through the ArmGate) and
  starts the e-stop's disarm thread itself.
* ``beambots-fleet:<robot>``: publishes (connection, state, factsheet), parses instant
  actions and runs the deadman clock; it learns of the robot through the robot's
  pub/sub subscriptions (``("state_machine",)``, ``("safety", "error")``).
* one short-lived thread per running instant action and per e-stop or deadman disarm
  (they block for as long as the safety API does), at most :data:`MAX_RUNNING` actions
  at once.

The safety controller never waits on any of them: they call its public API like any
other caller, and a dead broker only means messages are not sent.
"""

from __future__ import annotations

import collections
import json
import logging
import queue
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any, Protocol

from .. import safety as _safety
from .._generated.safety_machine import FAULT_STATES, RejectCode, SafetyState
from ..errors import DisarmFailed, SafetyError
from ..safety import Blocker
from . import _messages as m
from ._config import Fleet
from ._mqtt import Topics, is_failure, make_client, reason_text, stop_client

__all__ = ["FleetLink", "FleetRobot", "ESTOP_CAUSE", "LINK_LOST_CAUSE"]

log = logging.getLogger("beambots.fleet")

ESTOP_CAUSE = "fleet_estop"         # the disarm a fleet e-stop runs
LINK_LOST_CAUSE = "fleet_link_lost"  # the disarm the deadman runs
MAX_RUNNING = 8        # instant actions running at once; more are answered FAILED busy
KEEP_ACTIONS = 32      # instantActionStates reported (the newest)
KEEP_IDS = 4096        # actionIds remembered so a duplicate is executed once
KEEP_ERRORS = 8        # hardware errors / refused messages reported (the newest)
OP_POLL = 0.2          # seconds between reads of the operational state (it has no topic)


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
    """

    def __init__(self, robot: FleetRobot, fleet: Fleet, *,
                 guardian_health: Callable[[], Any] = lambda: None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.robot = robot
        self.fleet = fleet
        self.manufacturer = fleet.manufacturer
        self.serial = fleet.serial_number or robot.name
        self.topics = Topics(fleet.interface)
        self._t = {t: self.topics.robot(self.manufacturer, self.serial, t)
                   for t in ("connection", "state", "factsheet", "instantActions")}
        self._guardian_health = guardian_health
        self._clock = clock
        self._headers = m.Headers(self.manufacturer, self.serial)
        self._events: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self._lock = threading.Lock()  # guards the small records below, never held while calling out
        self._publish_lock = threading.Lock()  # builds and sends one state message at a time
        self._hold: dict[str, Any] | None = None
        self._actions: collections.OrderedDict[str, m.ActionRecord] = collections.OrderedDict()
        self._seen: collections.OrderedDict[str, None] = collections.OrderedDict()
        self._hw_errors: collections.deque[dict[str, Any]] = collections.deque(maxlen=KEEP_ERRORS)
        self._msg_errors: collections.deque[dict[str, Any]] = collections.deque(maxlen=KEEP_ERRORS)
        self._running: set[threading.Thread] = set()
        self._connected = threading.Event()
        self._online = threading.Event()  # the broker acknowledged our ONLINE
        self._online_lock = threading.Lock()
        self._online_mid: int | None = None
        self._connected_since: str | None = None
        self._down_since: float | None = clock()  # not connected yet counts as down
        self._deadman_running = False  # a deadman disarm is in flight
        self._last_seen: tuple[Any, Any] = (None, None)  # (state, causes) last read
        self.deadman_disarms = 0
        self.estop_disarms = 0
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
        self._thread = threading.Thread(target=self._loop, name=f"beambots-fleet:{robot.name}", daemon=True)

    # ------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Start connecting (in the background) and the link thread; never blocks on the network."""
        ctl = self.robot.safety_controller
        ctl.add_arm_gate(self.robot.name, self)
        ps = self.robot.pubsub
        self._subs = [ps.subscribe_callback(("state_machine",), self._on_transition),
                      ps.subscribe_callback(("safety", "error"), self._on_hardware_error)]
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
    def hold(self) -> dict[str, Any] | None:
        """The fleet e-stop holding this robot ({operator, reason, actionId, since}) or None."""
        h = self._hold
        return dict(h) if h else None

    def arm_blockers(self) -> Sequence[Blocker]:
        """ArmGate: a held robot refuses arm with ``fleet_estop``. One attribute read."""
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
        client.subscribe([(self._t["instantActions"], 0), (self.topics.estop, 1)])
        self._events.put(("connected", None))

    def _on_disconnect(self, client: Any, userdata: Any, flags: Any, reason: Any, properties: Any) -> None:
        self._events.put(("disconnected", reason_text(reason)))

    def _on_publish(self, client: Any, userdata: Any, mid: int, reason: Any, properties: Any) -> None:
        with self._online_lock:
            if mid == self._online_mid and self._connected.is_set():
                self._online.set()

    def _on_message(self, client: Any, userdata: Any, msg: Any) -> None:
        if msg.topic == self.topics.estop:
            self._on_estop(msg.payload)
        else:
            self._events.put(("actions", msg.payload))

    def _on_estop(self, payload: bytes) -> None:
        """Hold first (here, on the network thread), then let the link thread disarm."""
        if not payload:
            return  # a cleared retained message: nothing is asserted
        try:
            _, actions = m.parse_instant_actions(payload, manufacturer=None, serial=None,
                                                 known=(m.FLEET_ESTOP, m.FLEET_RELEASE))
        except m.MessageError as exc:
            self._events.put(("message_error", (f"fleet e-stop message refused: {exc}", None)))
            return
        good = [a for a in actions if a.error is None]
        for a in actions:
            if a.error is not None:
                self._events.put(("message_error", (f"fleet e-stop action refused: {a.error[1]}", a.action_id)))
        if not good:
            return
        last = good[-1]  # one message says one thing: its last valid action wins
        if last.action_type == m.FLEET_ESTOP:
            self._hold = {"operator": last.parameters["operator"], "reason": str(last.parameters.get("reason", "")),
                          "actionId": last.action_id, "since": m.timestamp()}
            # The disarm starts from here too: the link thread may be busy publishing.
            self._spawn(f"estop:{last.action_id}", self._disarm, ESTOP_CAUSE, self._hold)
            self._events.put(("publish", None))
        else:
            was, self._hold = self._hold, None
            if was is not None:
                log.warning("robot %s: fleet e-stop released by %s: %s", self.robot.name,
                            last.parameters["operator"], last.parameters["reason"])
            self._events.put(("publish", None))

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
        self._events.put(("publish", None))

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
            due = self._deadman_due()
            if due is not None and due > now:
                wait = min(wait, due - now)  # wake exactly when the deadman expires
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
            publish = False
            for kind, arg in batch:
                if kind == "stop":
                    return
                publish = self._handle_event(kind, arg) or publish
            self._check_deadman()
            op = self._operational_state()
            if op != last_op:
                last_op = op
                publish = True
            if publish or self._clock() - last_state >= self.fleet.state_interval:
                if self._connected.is_set():
                    self._publish_state()
                    last_state = self._clock()

    def _handle_event(self, kind: str, arg: Any) -> bool:
        """One event of the link thread; True when a state message is due."""
        if kind == "connected":
            with self._lock:
                self._down_since = None
                self._connected_since = m.timestamp()
            self._connected.set()
            with self._online_lock:
                # "Online" once the broker acknowledged our ONLINE (on_publish, paho's
                # thread); this thread never waits for it.
                info = self._client.publish(self._t["connection"], m.encode(m.connection(
                    self._headers.take("connection"), m.ONLINE)), qos=1, retain=True)
                self._online_mid = info.mid
                if info.is_published():
                    self._online.set()
            log.info("robot %s: fleet link up (%s)", self.robot.name, self.fleet.address)
            return True
        if kind == "disconnected":
            if self._connected.is_set():
                log.warning("robot %s: fleet link lost (%s)", self.robot.name, arg)
            self._connected.clear()
            self._online.clear()
            with self._lock:
                if self._down_since is None:
                    self._down_since = self._clock()
            return False
        if kind == "actions":
            return self._handle_actions(arg)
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

    # ------------------------------------------------------------- deadman
    def _deadman_due(self) -> float | None:
        d = self.fleet.deadman
        down = self._down_since
        return None if d is None or down is None else down + d

    def _check_deadman(self) -> None:
        """Armed and cut off for ``deadman`` seconds: disarm. Runs after every event, so
        an arm while the link is still down past the deadman is undone at once too."""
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
        if cause == ESTOP_CAUSE:
            self.estop_disarms += 1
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
    def _handle_actions(self, payload: bytes) -> bool:
        try:
            _, actions = m.parse_instant_actions(payload, manufacturer=self.manufacturer, serial=self.serial,
                                                 known=m.ROBOT_ACTIONS)
        except m.MessageError as exc:
            text = f"instantActions message refused: {exc}"
            log.warning("robot %s: %s", self.robot.name, text)
            with self._lock:
                self._msg_errors.append(m.invalid_instant_action(text, None))
            return True
        for a in actions:
            if a.action_id is not None and a.action_id in self._seen:
                log.info("robot %s: duplicate actionId %r ignored", self.robot.name, a.action_id)
                continue  # executed once; its reported state stands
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
            self._record(a.action_id, a.action_type, m.WAITING)
            # WAITING is reported on its own before the action may finish.
            self._publish_state()
            with self._lock:
                with_msg_errors = bool(self._msg_errors)
                if with_msg_errors:
                    self._msg_errors.clear()  # a valid action supersedes earlier refusals
                busy = len(self._running) >= MAX_RUNNING
            if busy:
                self._record(a.action_id, a.action_type, m.FAILED, m.BUSY,
                             f"{m.BUSY}: {MAX_RUNNING} fleet actions already running")
                continue
            self._spawn(f"action:{a.action_id}", self._run_action, a)
        return True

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
        # Published here, before the action runs, so RUNNING is seen even when it ends at once.
        self._publish_state()
        robot = self.robot
        try:
            if a.action_type == m.ARM:
                _safety.arm(robot)
            elif a.action_type == m.DISARM:
                _safety.disarm(robot)
            elif a.action_type == m.FORCE_DISARM:
                log.warning("robot %s: force_disarm from the fleet by %s: %s", robot.name,
                            a.parameters["operator"], a.parameters["reason"])
                _safety.force_disarm(robot, operator=a.parameters["operator"], reason=a.parameters["reason"])
            elif a.action_type == m.FACTSHEET_REQUEST:
                self._events.put(("factsheet", None))
            # STATE_REQUEST: the FINISHED below publishes the state asked for.
        except SafetyError as exc:
            self._record(a.action_id, a.action_type, m.FAILED, exc.code, f"{exc.code}: {exc}"[:500])
        except Exception as exc:  # never crash the link; report what happened
            log.error("robot %s: fleet action %s raised", robot.name, a.action_type, exc_info=True)
            self._record(a.action_id, a.action_type, m.FAILED, "internal", f"internal: {type(exc).__name__}: {exc}"[:500])
        else:
            self._record(a.action_id, a.action_type, m.FINISHED, m.OK)
        self._events.put(("publish", None))

    def _spawn(self, what: str, fn: Callable[..., None], *args: Any) -> None:
        def body() -> None:
            try:
                fn(*args)
            finally:
                with self._lock:
                    self._running.discard(threading.current_thread())

        t = threading.Thread(target=body, name=f"beambots-fleet:{self.robot.name}:{what}", daemon=True)
        with self._lock:
            self._running.add(t)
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

    def state_message(self) -> dict[str, Any]:
        snap = self.snapshot()
        with self._lock:
            actions = list(self._actions.values())
            hw = list(self._hw_errors)
            msgs = list(self._msg_errors)
        return m.state(self._headers.take("state"), snap, actions, hw, msgs)

    def _publish_state(self) -> None:
        # Retained (beyond VDA 5050, which asks it only of connection and factsheet) so
        # `beambots fleet status` sees every robot's last state and its age at once.
        # One at a time: a state's headerId order is its content's order.
        with self._publish_lock:
            if self._connected.is_set():
                self._client.publish(self._t["state"], m.encode(self.state_message()), qos=0, retain=True)

    def _publish_factsheet(self) -> None:
        cls = type(self.robot)
        doc = (cls.__doc__ or cls.__qualname__).strip().splitlines()[0]
        msg = m.factsheet(self._headers.take("factsheet"), series=f"{cls.__module__}.{cls.__qualname__}",
                          description=doc, state_interval=self.fleet.state_interval)
        self._client.publish(self._t["factsheet"], m.encode(msg), qos=0, retain=True)



def _jsonable(value: Any) -> Any:
    """JSON-ready copy: what JSON cannot carry (enums, paths, errors) as its str()."""
    return json.loads(json.dumps(value, default=str))
