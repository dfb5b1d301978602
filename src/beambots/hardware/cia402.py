"""CANopen CiA 402 drives (servo and stepper drives) through python-canopen.

``pip install beambots[canopen]``. The CiA 402 device profile's power state machine
is driven by the controlword (object 0x6040) and reported by the statusword
(0x6041). Commands used here (controlword bits 0 switch on, 1 enable voltage, 2
quick stop, 3 enable operation, 7 fault reset):

* **Disable voltage** ``0x0000``: from every state but Fault, to *Switch on
  disabled*: the power stage is off, the motor coasts (transitions 7, 9, 10, 12).
* **Quick stop** ``0x0002``: from *Operation enabled* to *Quick stop active*: the
  drive brakes on its quick-stop ramp (transition 11), then, by its quick stop
  option code (0x605A, default 2), goes to *Switch on disabled*.

The statusword's state, by mask (``STATES``): Not ready to switch on ``x0xx 0000``,
Switch on disabled ``x1xx 0000``, Ready to switch on ``x01x 0001``, Switched on
``x01x 0011``, Operation enabled ``x01x 0111``, Quick stop active ``x00x 0111``,
Fault reaction active ``x0xx 1111``, Fault ``x0xx 1000``.

The disarm (:meth:`CiA402Bus.disarm`) connects a fresh ``canopen.Network``; with
``quick_stop`` it first sends every drive the quick stop and waits (up to
``quick_stop_time``) for each to leave *Operation enabled* / *Quick stop active*;
then it sends every drive **disable voltage** by SDO and reads each statusword back:
*Switch on disabled* or *Not ready to switch on* confirms; *Fault* confirms too (the
drive disabled its power stage itself) and is logged. A drive that does not answer
is named and the others are still disarmed.

Process gone: ``heartbeat={"producer_id": 0x7F, "period": 0.1, "consumer_time": 0.3}``
makes the bus produce the host's heartbeat while it runs and set every drive's
heartbeat consumer (0x1016:01) at start, read back: a drive that hears no heartbeat
for ``consumer_time`` raises a communication error and performs its abort connection
option (0x6007: set it to a fault or quick stop reaction). See docs/hardware.md.
"""

from __future__ import annotations

import logging
import struct
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from .._generated import RejectCode
from ..errors import Failed
from ..robot._components import ComponentContext, Controller
from ._canbus import can_bus_kwargs, open_can_for_disarm
from ._cmdserial import check_budget
from ._motion import MotionRefused, is_armed, still_armed
from ._options import check_bool, check_can_interface, check_id_list, check_seconds, reject_unknown
from ._serialbus import NoReply

__all__ = ["CONTROLWORD", "STATUSWORD", "HEARTBEAT_CONSUMER", "CW_DISABLE_VOLTAGE", "CW_QUICK_STOP", "CW_SHUTDOWN",
           "CW_SWITCH_ON", "CW_ENABLE_OPERATION", "STATES", "state_of", "CiA402Bus"]

log = logging.getLogger("beambots.hardware")

CONTROLWORD = 0x6040
STATUSWORD = 0x6041
HEARTBEAT_CONSUMER = 0x1016     # sub 1: bits 23..16 producer node id, 15..0 time in ms
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
# Statusword state -> (mask, value), CiA 402 / IEC 61800-7-201.
STATES = {
    "not ready to switch on": (0x4F, 0x00),
    "switch on disabled": (0x4F, 0x40),
    "ready to switch on": (0x6F, 0x21),
    "switched on": (0x6F, 0x23),
    "operation enabled": (0x6F, 0x27),
    "quick stop active": (0x6F, 0x07),
    "fault reaction active": (0x4F, 0x0F),
    "fault": (0x4F, 0x08),
}
OFF_STATES = ("switch on disabled", "not ready to switch on")
FAULT_STATES = ("fault",)
MOVING_STATES = ("operation enabled", "quick stop active")
DEFAULT_SDO_TIMEOUT = 0.1
DEFAULT_BUDGET = 4.0
DEFAULT_QUICK_STOP_TIME = 1.0
_DISARM_KEYS = ("interface", "channel", "bitrate", "nodes", "sdo_timeout", "quick_stop", "quick_stop_time", "budget")


def state_of(statusword: int) -> str:
    """The CiA 402 state a statusword reports (``"unknown 0x...."`` when none matches)."""
    for name, (mask, value) in STATES.items():
        if statusword & mask == value:
            return name
    return f"unknown 0x{statusword:04x}"


@dataclass(frozen=True)
class Plan:
    """Checked disarm opts."""

    interface: str
    channel: str
    bitrate: int | None
    nodes: list[int]
    sdo_timeout: float
    quick_stop: bool
    quick_stop_time: float
    budget: float

    def reads(self) -> float:
        """Worst-case seconds of the disarm's SDO traffic (each node: a write and a read)."""
        n = len(self.nodes)
        return (2 * n + (2 * n if self.quick_stop else 0)) * self.sdo_timeout + (
            self.quick_stop_time if self.quick_stop else 0.0)

    def opts(self) -> dict[str, Any]:
        return {**can_bus_kwargs(self.interface, self.channel, self.bitrate), "nodes": list(self.nodes),
                "sdo_timeout": self.sdo_timeout, "quick_stop": self.quick_stop,
                "quick_stop_time": self.quick_stop_time, "budget": self.budget}


def check_opts(opts: Any, where: str = "cia402 disarm opts") -> Plan:
    """Validate disarm opts; ValueError naming the bad key and the expected form."""
    if not isinstance(opts, Mapping):
        raise ValueError(f"{where}: must be a mapping with interface, channel, nodes; got {type(opts).__name__}")
    reject_unknown(opts, _DISARM_KEYS, where, what="key(s)")
    interface, channel, bitrate = check_can_interface(opts, where)
    nodes = check_id_list(opts.get("nodes"), where, key="nodes", item="node id", lo=1, hi=127,
                          listed="CANopen node ids")
    return Plan(interface, channel, bitrate, nodes,
                check_seconds("sdo_timeout", opts.get("sdo_timeout", DEFAULT_SDO_TIMEOUT), where),
                check_bool("quick_stop", opts.get("quick_stop", False), where),
                check_seconds("quick_stop_time", opts.get("quick_stop_time", DEFAULT_QUICK_STOP_TIME), where),
                check_seconds("budget", opts.get("budget", DEFAULT_BUDGET), where))


def _network(plan: Plan) -> Any:
    import canopen

    network = canopen.Network()
    # The notifier thread's recv timeout: disconnect() joins it, so it bounds the disarm's tail.
    network.NOTIFIER_CYCLE = 0.01
    return network.connect(**can_bus_kwargs(plan.interface, plan.channel, plan.bitrate))


def _node(network: Any, node_id: int, sdo_timeout: float) -> Any:
    import canopen

    node = canopen.RemoteNode(node_id, canopen.ObjectDictionary())
    network.add_node(node)
    node.sdo.RESPONSE_TIMEOUT = sdo_timeout
    node.sdo.MAX_RETRIES = 1    # one try per request: a missing drive costs one timeout, not two
    return node


def _statusword(node: Any) -> int:
    data = node.sdo.upload(STATUSWORD, 0)
    if len(data) < 2:
        import canopen
        raise canopen.SdoCommunicationError(f"statusword reply of {len(data)} byte(s)")
    return int(struct.unpack_from("<H", data)[0])


def _controlword(node: Any, value: int) -> None:
    node.sdo.download(CONTROLWORD, 0, struct.pack("<H", value))


def disarm_cia402(opts: Any) -> Failed | None:
    """Quick stop (optional), disable voltage and statusword read-back for every drive."""
    import can
    import canopen
    from canopen.sdo.exceptions import SdoError

    opened = open_can_for_disarm(opts, check_opts, lambda p: f"CANopen {p.interface}:{p.channel} (nodes {p.nodes})",
                                 _network, "NO drive disabled")
    if isinstance(opened, Failed):
        return opened
    plan, what, network = opened
    silent: list[int] = []
    refused: list[str] = []
    on: list[str] = []
    faults: list[str] = []
    late: list[int] = []
    deadline = time.monotonic() + plan.budget
    try:
        nodes = {n: _node(network, n, plan.sdo_timeout) for n in plan.nodes}

        def command(value: int, refusals: list[str]) -> list[int]:
            """Send ``value`` to every drive; the nodes that did not answer."""
            missing = []
            for n, node in nodes.items():
                try:
                    _controlword(node, value)
                except canopen.SdoAbortedError as exc:
                    refusals.append(f"node {n}: controlword 0x{value:04x} refused ({exc})")
                except canopen.SdoCommunicationError:
                    missing.append(n)
            return missing

        if plan.quick_stop:
            stop_refused: list[str] = []
            unstopped = command(CW_QUICK_STOP, stop_refused)
            if stop_refused:
                log.warning("%s: quick stop refused (disable voltage follows): %s", what, "; ".join(stop_refused))
            stop_by = min(deadline, time.monotonic() + plan.quick_stop_time)
            braking = [n for n in nodes if n not in unstopped]
            while braking and time.monotonic() < stop_by:
                for n in list(braking):
                    try:
                        if state_of(_statusword(nodes[n])) not in MOVING_STATES:
                            braking.remove(n)
                    except SdoError:
                        braking.remove(n)   # named by the read-back below
            # A drive still braking, or silent to the quick stop, gets disable voltage anyway.
        silent.extend(command(CW_DISABLE_VOLTAGE, refused))
        for n, node in nodes.items():
            if n in silent:
                continue
            if time.monotonic() >= deadline:
                late.append(n)
                continue
            try:
                state = state_of(_statusword(node))
            except canopen.SdoAbortedError as exc:
                refused.append(f"node {n}: statusword read refused ({exc})")
                continue
            except canopen.SdoCommunicationError:
                silent.append(n)
                continue
            if state in FAULT_STATES:
                faults.append(f"node {n}: {state}")
            elif state not in OFF_STATES:
                on.append(f"node {n} ({state})")
    except (can.CanError, OSError) as exc:
        return Failed(f"{what}: the interface failed during disarm: {exc}")
    finally:
        network.disconnect()
    if faults:
        log.warning("%s: disarm confirmed; drives in fault (power stage off): %s", what, "; ".join(faults))
    problems = ([f"no answer from nodes {sorted(silent)}"] if silent else []) + (
        [f"refused: {'; '.join(refused)}"] if refused else []) + ([f"still enabled: {on}"] if on else []) + (
        [f"nodes {late} not read back within the {plan.budget:g} s budget"] if late else [])
    if problems:
        return Failed(f"{what}: disable voltage sent but not confirmed: {'; '.join(problems)}")
    return None


class CiA402Bus(Controller):
    """Robot-level Controller owning the CiA 402 drives on one CAN interface.

    ``Controller("drives", CiA402Bus, interface="socketcan", channel="can0", nodes=[1, 2],
    heartbeat={"producer_id": 0x7F, "period": 0.1, "consumer_time": 0.3})``.

    Options: the disarm opts (``interface``, ``channel``, ``bitrate``, ``nodes``,
    ``sdo_timeout`` default 0.1 s, ``quick_stop`` default False, ``quick_stop_time``,
    ``budget`` default 80% of ``disarm_timeout``), plus ``heartbeat`` (optional, above)
    and ``check`` (read every statusword at start and crash naming silent drives,
    default True). The disarm is registered before anything talks to a drive.
    """

    _OPTIONS: ClassVar[frozenset[str]] = frozenset(set(_DISARM_KEYS) | {"heartbeat", "check"})

    def start(self, ctx: ComponentContext) -> None:
        o = dict(ctx.options)
        where = f"CiA402Bus {'/'.join(ctx.path)}"
        reject_unknown(o, self._OPTIONS, where)
        callback_timeout = float(ctx.robot.settings.disarm_timeout)
        check = check_bool("check", o.pop("check", True), where)
        heartbeat = _check_heartbeat(o.pop("heartbeat", None), where)
        o.setdefault("budget", 0.8 * callback_timeout)
        plan = check_opts({k: v for k, v in o.items() if v is not None}, where)
        if heartbeat is not None and heartbeat[0] in plan.nodes:
            raise ValueError(f"{where}: heartbeat producer_id {heartbeat[0]} is one of the drives' nodes "
                             f"{plan.nodes}: give the host its own node id")
        if plan.reads() > plan.budget:
            raise ValueError(f"{where}: {len(plan.nodes)} nodes x 2 SDO x sdo_timeout {plan.sdo_timeout:g} s"
                             + (f" (x2 with quick_stop) + quick_stop_time {plan.quick_stop_time:g} s"
                                if plan.quick_stop else "")
                             + f" = {plan.reads():g} s does not fit the disarm budget {plan.budget:g} s")
        check_budget(where, 0, plan.sdo_timeout, plan.budget, callback_timeout)
        self.plan, self.nodes = plan, plan.nodes
        self._ctx = ctx
        self._lock = threading.Lock()
        self._beat: Any = None
        ctx.register_disarm(plan.opts())
        self._network = _network(plan)
        self._drives = {n: _node(self._network, n, plan.sdo_timeout) for n in plan.nodes}
        try:
            self._check_drives(check, heartbeat, where)
        except BaseException:
            # A bus that fails its start never runs: close what run() would have closed.
            self._close()
            raise

    def _check_drives(self, check: bool, heartbeat: tuple[int, float, float] | None, where: str) -> None:
        from canopen.sdo.exceptions import SdoError

        if check:
            missing = []
            for n in self.nodes:
                try:
                    self.statusword(n)
                except SdoError:
                    missing.append(n)
            if missing:
                raise NoReply(f"CANopen {self.plan.channel}: nodes {missing} do not answer")
        if heartbeat is not None:
            producer, period, consumer = heartbeat
            value = producer << 16 | round(consumer * 1000)
            with self._lock:
                # NMT state operational (0x05) in the host's heartbeat.
                self._beat = self._network.send_periodic(0x700 + producer, b"\x05", period)
            for n, drive in self._drives.items():
                with self._lock:
                    drive.sdo.download(HEARTBEAT_CONSUMER, 1, struct.pack("<I", value))
                    back = struct.unpack("<I", drive.sdo.upload(HEARTBEAT_CONSUMER, 1)[:4])[0]
                if back != value:
                    raise ValueError(f"{where}: node {n} heartbeat consumer reads 0x{back:08x}, "
                                     f"wrote 0x{value:08x}")

    def _close(self) -> None:
        with self._lock:
            if self._beat is not None:
                self._beat.stop()
            self._network.disconnect()

    def run(self, ctx: ComponentContext) -> None:
        """Hold the network until the component stops; the heartbeat stops with it."""
        try:
            ctx.stopping.wait()
        finally:
            self._close()

    def statusword(self, node_id: int) -> int:
        """Read one drive's statusword by SDO. Any thread."""
        with self._lock:
            return _statusword(self._drives[node_id])

    def state(self, node_id: int) -> str:
        """One drive's CiA 402 state, by name."""
        return state_of(self.statusword(node_id))

    def enable(self, node_id: int) -> None:
        """Shutdown, switch on, enable operation: refused unless armed; write, then re-check."""
        if node_id not in self._drives:
            raise ValueError(f"CANopen {self.plan.channel}: node {node_id} is not one of {self.nodes}")
        if not is_armed(self._ctx.robot):
            raise MotionRefused(RejectCode.NOT_ARMED, f"CANopen {self.plan.channel} node {node_id}: enable refused: "
                                f"robot is not armed")
        with self._lock:
            for cw in (CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE_OPERATION):
                _controlword(self._drives[node_id], cw)
        if not still_armed(self._ctx):
            with self._lock:
                _controlword(self._drives[node_id], CW_DISABLE_VOLTAGE)

    @staticmethod
    def disarm(opts: Mapping[str, Any]) -> Failed | None:
        """Quick stop (optional), then disable voltage on every drive by SDO; statusword read-back.

        Returns:
            None when every drive reads *Switch on disabled* / *Not ready to switch on*
            (or *Fault*: logged); ``Failed`` naming the silent, refusing or still
            enabled drives otherwise.
        """
        return disarm_cia402(opts)


def _check_heartbeat(spec: Any, where: str) -> tuple[int, float, float] | None:
    if spec is None:
        return None
    if not isinstance(spec, Mapping):
        raise ValueError(f"{where}: heartbeat must be a mapping with producer_id, period, consumer_time; got {spec!r}")
    reject_unknown(spec, ("producer_id", "period", "consumer_time"), f"{where} heartbeat", what="key(s)")
    producer = spec.get("producer_id", 0x7F)
    if isinstance(producer, bool) or not isinstance(producer, int) or not 1 <= producer <= 127:
        raise ValueError(f"{where} heartbeat: producer_id must be the host's node id 1..127, got {producer!r}")
    period = check_seconds("period", spec.get("period"), f"{where} heartbeat")
    consumer = check_seconds("consumer_time", spec.get("consumer_time"), f"{where} heartbeat")
    if consumer <= period or consumer > 65.535:
        raise ValueError(f"{where} heartbeat: consumer_time {consumer:g} s must be longer than period "
                         f"{period:g} s (and at most 65.535 s)")
    return producer, period, consumer
