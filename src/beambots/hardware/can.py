"""CAN actuators through python-can: one disarm primitive, per-vendor frames.

``pip install beambots[can]``. The disarm opens the CAN interface afresh
(``can.Bus(interface=..., channel=...)``: ``socketcan``/``can0`` on Linux, any
python-can interface, ``virtual`` in tests), sends every motor's disarm frame
first, so they all stop together, then listens until every motor confirmed or
the ``reply_timeout`` ran out. Per vendor:

* ``"mit"``: CubeMars / T-motor AK series in MIT mode (CubeMars "AK Series Module
  Driver User Manual", MIT mode communication protocol): the "exit motor mode"
  frame ``FF FF FF FF FF FF FF FD`` to the motor's id. The AK answers every frame
  with its state (to ``master_id``): byte 0 its id, position 16 bits, velocity 12
  bits, torque current 12 bits, and on newer firmware temperature and an error code
  (bytes 6, 7). It carries no enable flag, so the reply confirms only when it arrives
  AFTER the exit frame (frames queued before are drained first) and shows the motor
  driving NO current (within ``MIT_CURRENT_TOLERANCE`` counts of zero): a reply to a
  control command sent just before the disarm shows its torque, counts as still
  enabled, and the exit frame is sent again for a fresh answer. A reply too short to
  carry the current fails the disarm as "confirmation unavailable".
* ``"damiao"``: Damiao DM-J motors in MIT mode (Damiao DM motor user manual): the
  same "disable" frame ``FF .. FD``. Confirmed by the feedback frame (to
  ``master_id``, the motor's MST_ID), whose byte 0 holds the motor state in its
  high nibble: 0 disabled (confirmed), 1 enabled (not confirmed), 8..E a fault
  (the motor disabled itself: confirmed and logged).
* ``"odrive"``: ODrive CANSimple (ODrive "CAN Protocol" documentation): Set_Axis_State
  (command 0x07, arbitration id ``node_id << 5 | 0x07``) with state 1, IDLE.
  Confirmed by the next Heartbeat (command 0x01) reporting axis_state IDLE.

When the process is gone nobody sends anything: MIT-mode motors keep their last
command (set the motor's own CAN timeout, e.g. Damiao's "CAN timeout" register,
so a silent bus disables it); an ODrive axis keeps running unless its
``axis.config.watchdog_timeout`` is set AND ``axis.config.enable_watchdog = True``.
Say so in your wiring: docs/hardware.md.
"""

from __future__ import annotations

import logging
import struct
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, cast

from .._generated import RejectCode
from ..errors import Failed
from ..robot._components import ComponentContext, Controller
from ._canbus import can_bus_kwargs, open_can_for_disarm
from ._motion import MotionRefused, is_armed, still_armed
from ._options import check_seconds, reject_unknown

__all__ = ["MIT_ENTER", "MIT_EXIT", "ODRIVE_SET_AXIS_STATE", "ODRIVE_HEARTBEAT", "AXIS_STATE_IDLE",
           "AXIS_STATE_CLOSED_LOOP", "DAMIAO_DISABLED", "DAMIAO_ENABLED", "PROTOCOLS", "Motor",
           "disarm_frames", "judge", "check_can_opts", "disarm_can", "CanBus"]

log = logging.getLogger("beambots.hardware")

MIT_ENTER = bytes([0xFF] * 7 + [0xFC])   # "enter motor mode" / Damiao "enable"
MIT_EXIT = bytes([0xFF] * 7 + [0xFD])    # "exit motor mode" / Damiao "disable"
ODRIVE_HEARTBEAT = 0x01                  # axis_error u32, axis_state u8, procedure_result u8, traj_done u8
ODRIVE_SET_AXIS_STATE = 0x07             # requested state u32
AXIS_STATE_IDLE = 1
AXIS_STATE_CLOSED_LOOP = 8
MIT_ZERO_CURRENT = 2048       # the AK's 12-bit torque current field at 0 A (middle of its symmetric range)
MIT_CURRENT_TOLERANCE = 20    # counts (about 1% of full scale): the current sensor's noise at rest
MIT_RESENDS = 3               # fresh exit frames for an AK whose answer still showed current
AK_ERRORS = {1: "over-temperature", 2: "over-current", 3: "over-voltage", 4: "under-voltage", 5: "encoder fault",
             6: "phase current unbalance"}   # the AK reply's byte 7 (0: no fault)
DAMIAO_DISABLED = 0x0
DAMIAO_ENABLED = 0x1
DAMIAO_STATES = {0x0: "disabled", 0x1: "enabled", 0x8: "over-voltage", 0x9: "under-voltage",
                 0xA: "over-current", 0xB: "MOS over-temperature", 0xC: "rotor over-temperature",
                 0xD: "communication lost", 0xE: "overload"}
PROTOCOLS = ("mit", "damiao", "odrive")
DEFAULT_REPLY_TIMEOUT = 0.5   # s for all motors together: an ODrive heartbeats every 100 ms by default


@dataclass(frozen=True)
class Motor:
    """One motor on the bus: its protocol, CAN id (ODrive: node id) and reply id."""

    protocol: str
    id: int
    master_id: int = 0

    def name(self) -> str:
        return f"{self.protocol} id {self.id}"


def odrive_id(node_id: int, cmd: int) -> int:
    """CANSimple arbitration id: node id in bits 10..5, command in bits 4..0."""
    return node_id << 5 | cmd


def disarm_frames(motor: Motor) -> list[tuple[int, bytes]]:
    """The (arbitration id, data) frames that disarm ``motor``."""
    if motor.protocol == "odrive":
        return [(odrive_id(motor.id, ODRIVE_SET_AXIS_STATE), struct.pack("<I", AXIS_STATE_IDLE))]
    return [(motor.id, MIT_EXIT)]


def judge(motor: Motor, arbitration_id: int, data: bytes) -> tuple[str, str] | None:
    """Read one received frame for ``motor``: None if not its reply, else (verdict, detail).

    Verdicts: ``"off"`` (confirmed), ``"alert"`` (confirmed: it disabled itself on a
    fault, ``detail`` says which), ``"on"`` (it answered but is still enabled),
    ``"unavailable"`` (an AK reply too short to carry its state).
    """
    if motor.protocol == "odrive":
        if arbitration_id != odrive_id(motor.id, ODRIVE_HEARTBEAT) or len(data) < 5:
            return None
        axis_error, state = struct.unpack_from("<IB", data)
        if state == AXIS_STATE_IDLE:
            return ("alert", f"axis_error 0x{axis_error:08x}") if axis_error else ("off", "")
        return "on", f"axis_state {state}"
    if arbitration_id != motor.master_id or not data:
        return None
    if motor.protocol == "damiao":
        if len(data) != 8 or data[0] & 0x0F != motor.id & 0x0F:
            return None
        state = data[0] >> 4
        if state == DAMIAO_DISABLED:
            return "off", ""
        if state == DAMIAO_ENABLED:
            return "on", "state enabled"
        return "alert", f"state {DAMIAO_STATES.get(state, hex(state))}"
    if data[0] != motor.id:
        return None
    if len(data) < 6:
        return "unavailable", f"a {len(data)}-byte reply carries no state"
    current = (data[4] & 0x0F) << 8 | data[5]
    if abs(current - MIT_ZERO_CURRENT) > MIT_CURRENT_TOLERANCE:
        return "on", f"torque current {current - MIT_ZERO_CURRENT:+d} counts: still driving"
    if len(data) >= 8 and data[7]:
        return "alert", f"error {data[7]} ({AK_ERRORS.get(data[7], 'unknown')})"
    return "off", ""


def check_can_opts(opts: Any, where: str) -> tuple[str, str, int | None, list[Motor], float, Any]:
    """Validate ``{"interface", "channel", "bitrate", "motors", "reply_timeout", "power_sense"}``."""
    from .estop import check_contact

    if not isinstance(opts, Mapping):
        raise ValueError(f"{where}: opts must be a mapping with interface, channel, motors; got {opts!r}")
    reject_unknown(opts, ("interface", "channel", "bitrate", "motors", "reply_timeout", "power_sense"), where,
                   what="key(s)")
    interface, channel = opts.get("interface"), opts.get("channel")
    for key, value in (("interface", interface), ("channel", channel)):
        if not isinstance(value, str) or not value:
            raise ValueError(f"{where}: {key} must be a python-can {key} name (e.g. 'socketcan', 'can0'), "
                             f"got {value!r}")
    bitrate = opts.get("bitrate")
    if bitrate is not None and (isinstance(bitrate, bool) or not isinstance(bitrate, int) or bitrate <= 0):
        raise ValueError(f"{where}: bitrate must be a positive int, got {bitrate!r}")
    motors_in = opts.get("motors")
    if not isinstance(motors_in, list) or not motors_in:
        raise ValueError(f"{where}: motors must be a non-empty list of {{'protocol', 'id', 'master_id'}}")
    motors = []
    for m in motors_in:
        if not isinstance(m, Mapping):
            raise ValueError(f"{where}: motor {m!r} must be a mapping with protocol and id")
        reject_unknown(m, ("protocol", "id", "master_id"), f"{where} motor {m.get('id')!r}", what="key(s)")
        proto, ident, master = m.get("protocol"), m.get("id"), m.get("master_id", 0)
        if proto not in PROTOCOLS:
            raise ValueError(f"{where}: motor {ident!r} protocol must be one of {', '.join(PROTOCOLS)}, got {proto!r}")
        top = 0x3F if proto == "odrive" else 0x7FF
        for key, v in (("id", ident), ("master_id", master)):
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= top:
                raise ValueError(f"{where}: motor {ident!r} {key} {v!r} must be an int 0..{top:#x}")
        if proto == "odrive" and "master_id" in m:
            raise ValueError(f"{where}: odrive node {ident} replies on its own ids: no master_id")
        motors.append(Motor(proto, cast(int, ident), master))  # an int: checked just above
    if len({(m.protocol == "odrive", m.id) for m in motors}) != len(motors):
        raise ValueError(f"{where}: a motor id is listed twice")
    rt = check_seconds("reply_timeout", opts.get("reply_timeout", DEFAULT_REPLY_TIMEOUT), where)
    sense = opts.get("power_sense")
    # interface and channel were checked to be non-empty strings above
    return (cast(str, interface), cast(str, channel), bitrate, motors, rt,
            None if sense is None else check_contact(sense, where))


def disarm_can(opts: Any) -> Failed | None:
    """The CAN disarm primitive: every motor's disarm frame, then wait for each confirmation.

    Silence: a motor that does not answer makes the disarm fail, unless ``power_sense``
    reads open and NO motor answered (the e-stop cut their power), as on a servo bus.
    """
    import can

    opened = open_can_for_disarm(
        opts, lambda o: check_can_opts(o, "can disarm opts"),
        lambda p: f"CAN {p[0]}:{p[1]} ({', '.join(m.name() for m in p[3])})",
        lambda p: can.Bus(**can_bus_kwargs(p[0], p[1], p[2])), "NO motor disarmed")
    if isinstance(opened, Failed):
        return opened
    (_, _, _, motors, rt, sense), what, bus = opened
    verdicts: dict[Motor, tuple[str, str]] = {}
    unsent: list[str] = []
    resends = {m: MIT_RESENDS for m in motors if m.protocol == "mit"}

    def send_frames(m: Motor) -> None:
        for arb, data in disarm_frames(m):
            # Keep going after a refused send (TX queue full, bus-off): every
            # motor that can be reached must get its frame.
            try:
                bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False), timeout=rt)
            except can.CanError as exc:
                unsent.append(f"{m.name()}: {exc}")

    try:
        with bus:
            # Frames that arrived before our exit frames answer something else: drop
            # them (bounded, so a flooding bus cannot hold the disarm here).
            for _ in range(256):
                if bus.recv(0) is None:
                    break
            for m in motors:
                send_frames(m)
            deadline = time.monotonic() + rt
            pending = set(motors)
            while pending:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                msg = bus.recv(remaining)
                if msg is None:
                    break
                for m in list(pending):
                    v = judge(m, msg.arbitration_id, bytes(msg.data))
                    if v is None:
                        continue
                    verdicts[m] = v
                    if v[0] in ("off", "alert"):
                        pending.discard(m)
                    elif m.protocol == "mit" and resends[m] > 0:
                        # An AK answers only when addressed: ask again with the exit frame
                        # (an answer showing current may be a stale reply to a command).
                        resends[m] -= 1
                        send_frames(m)
                    # else an ODrive may still be leaving closed loop: its heartbeats keep coming
    except (can.CanError, OSError) as exc:
        return Failed(f"{what}: the interface failed during disarm: {exc}")
    alerts = [f"{m.name()}: {d}" for m, (v, d) in verdicts.items() if v == "alert"]
    if alerts:
        log.warning("%s: disarm confirmed; motors in fault: %s", what, "; ".join(alerts))
    silent = [m.name() for m in motors if m not in verdicts]
    on = [f"{m.name()} ({verdicts[m][1]})" for m in motors if m in verdicts and verdicts[m][0] == "on"]
    unavailable = [f"{m.name()} ({verdicts[m][1]})" for m in motors
                   if m in verdicts and verdicts[m][0] == "unavailable"]
    if silent and not verdicts and sense is not None:
        from .estop import read_contact
        if read_contact(sense) is False:
            log.warning("%s: no motor answered; accepted because the power input %s reads open", what,
                        sense["port"])
            return None
    problems = ([f"frame not sent ({'; '.join(unsent)})"] if unsent else []) + (
        [f"no answer from {silent}"] if silent else []) + ([f"still enabled: {on}"] if on else []) + (
        [f"confirmation unavailable: {unavailable}"] if unavailable else [])
    if problems:
        return Failed(f"{what}: disarm frames sent but not confirmed: {'; '.join(problems)}")
    return None


class CanBus(Controller):
    """Robot-level Controller owning one CAN bus of actuators.

    ``Controller("can", CanBus, interface="socketcan", channel="can0",
    motors=[{"protocol": "damiao", "id": 1, "master_id": 0x11}, {"protocol": "odrive", "id": 3}])``.

    Options: ``interface``, ``channel``, ``bitrate`` (optional), ``motors``,
    ``reply_timeout`` (default 0.5 s), ``power_sense`` (as the serial buses). The
    disarm covers every listed motor (bus-owner rule).
    """

    _OPTIONS: ClassVar[frozenset[str]] = frozenset({"interface", "channel", "bitrate", "motors", "reply_timeout",
                                                    "power_sense"})

    def start(self, ctx: ComponentContext) -> None:
        """Register the disarm, then open the bus (component thread)."""
        import can

        o = dict(ctx.options)
        where = f"CanBus {'/'.join(ctx.path)}"
        reject_unknown(o, self._OPTIONS, where)
        opts = {k: v for k, v in o.items() if v is not None}
        self.interface, self.channel, bitrate, self.motors, self.reply_timeout, _ = check_can_opts(opts, where)
        self._ctx = ctx
        self._lock = threading.Lock()
        ctx.register_disarm(opts)
        self._bus = can.Bus(**can_bus_kwargs(self.interface, self.channel, bitrate))

    def run(self, ctx: ComponentContext) -> None:
        """Hold the bus until stopping (component thread)."""
        try:
            ctx.stopping.wait()
        finally:
            with self._lock:
                self._bus.shutdown()

    def _motor(self, ident: int) -> Motor:
        for m in self.motors:
            if m.id == ident:
                return m
        raise ValueError(f"CanBus {self.channel}: motor {ident} is not one of {[m.id for m in self.motors]}")

    def send(self, motor_id: int, arbitration_id: int, data: bytes) -> None:
        """Send a command frame for one motor; refused unless armed. Any thread.

        Write, then re-check: if the robot left ``armed`` meanwhile, the motor's disarm
        frames follow at once.
        """
        import can

        motor = self._motor(motor_id)
        if not is_armed(self._ctx.robot):
            raise MotionRefused(RejectCode.NOT_ARMED, f"CanBus {self.channel} {motor.name()}: frame refused: robot is "
                                f"not armed")
        with self._lock:
            self._bus.send(can.Message(arbitration_id=arbitration_id, data=bytes(data), is_extended_id=False))
        if not still_armed(self._ctx):
            with self._lock:
                for arb, frame in disarm_frames(motor):
                    self._bus.send(can.Message(arbitration_id=arb, data=frame, is_extended_id=False))

    def enable(self, motor_id: int) -> None:
        """Enter motor mode (MIT, Damiao) or closed-loop control (ODrive); refused unless armed."""
        m = self._motor(motor_id)
        if m.protocol == "odrive":
            self.send(m.id, odrive_id(m.id, ODRIVE_SET_AXIS_STATE), struct.pack("<I", AXIS_STATE_CLOSED_LOOP))
        else:
            self.send(m.id, m.id, MIT_ENTER)

    @staticmethod
    def disarm(opts: Mapping[str, Any]) -> Failed | None:
        """Every motor's disarm frame on a freshly opened interface, then each confirmation.

        Args:
            opts: ``{"interface": str, "channel": str, "bitrate": int (optional),
                "motors": [{"protocol": "mit"|"damiao"|"odrive", "id": int, "master_id": int}],
                "reply_timeout": s, "power_sense": {...}}``.

        Returns:
            None when every motor confirmed; ``Failed`` naming the silent or still
            enabled motors otherwise. Runs on an executor thread or in the guardian.
        """
        return disarm_can(opts)
