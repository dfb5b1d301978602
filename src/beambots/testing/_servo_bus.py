"""Simulated Dynamixel 2.0 and Feetech SCS/STS buses on a pty.

They parse the real packets the drivers write (the same bytes a U2D2 or a Feetech
URT-1 would carry), keep a control table per servo id, and answer ping, read,
write and sync write. ``silent = True`` makes the bus ignore everything (a
disconnected or unpowered bus: nothing is applied, nothing answers);
``corrupt = True`` damages the CRC/checksum of every reply.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from types import ModuleType
from typing import ClassVar

from ..hardware import dynamixel as dxl
from ..hardware import feetech as ft
from ..hardware._serialbus import CorruptPacket, Packet
from ._pty import PtyDevice

__all__ = ["SimulatedServo", "SimulatedDynamixelBus", "SimulatedFeetechBus"]


class SimulatedServo:
    """One simulated servo: a 256-byte control table and the family's register map."""

    def __init__(self, servo_id: int, *, torque_address: int, goal_address: int, present_address: int,
                 width: int, byteorder: str, model: tuple[int, bytes]) -> None:
        self.id = servo_id
        self.table = bytearray(256)
        self._torque, self._goal, self._present = torque_address, goal_address, present_address
        self._width, self._order = width, byteorder
        addr, data = model
        self.table[addr:addr + len(data)] = data

    @property
    def torque_enabled(self) -> bool:
        """Whether the servo holds torque (its torque-enable register is non-zero)."""
        return self.table[self._torque] != 0

    def _word(self, addr: int) -> int:
        return int.from_bytes(self.table[addr:addr + self._width], self._order, signed=self._width == 4)  # type: ignore[arg-type]

    @property
    def goal_position(self) -> int:
        """Goal position register, in ticks."""
        return self._word(self._goal)

    @property
    def present_position(self) -> int:
        """Present position register, in ticks (follows the goal while torque is on)."""
        return self._word(self._present)

    def write(self, address: int, data: bytes) -> bool:
        """Apply a write to the control table; False if it runs off the table."""
        if address + len(data) > len(self.table):
            return False
        self.table[address:address + len(data)] = data
        if self.torque_enabled:
            self.table[self._present:self._present + self._width] = self.table[self._goal:self._goal + self._width]
        return True


class _ServoBusSim(PtyDevice):
    family = "bus"
    # Provided by the family: its driver module (the ADDR_* registers, packet_reader,
    # status_packet, as the drivers use them), the width in bytes of a position
    # register, and the model number a ping reports.
    wire: ClassVar[ModuleType]
    WIDTH: ClassVar[int]
    MODEL: ClassVar[int]

    def __init__(self, ids: Iterable[int]) -> None:
        super().__init__(self.family)
        self.servos: dict[int, SimulatedServo] = {i: self._make_servo(i) for i in ids}
        self.silent = False
        self.corrupt = False
        self.packets: list[Packet] = []        # every valid instruction packet, in order
        self.corrupt_packets = 0               # instruction packets that failed CRC/checksum
        self._reader = self.wire.packet_reader()

    def _make_servo(self, servo_id: int) -> SimulatedServo:
        w = self.wire
        return SimulatedServo(servo_id, torque_address=w.ADDR_TORQUE_ENABLE, goal_address=w.ADDR_GOAL_POSITION,
                              present_address=w.ADDR_PRESENT_POSITION, width=self.WIDTH, byteorder="little",
                              model=(w.ADDR_MODEL_NUMBER, self.MODEL.to_bytes(2, "little")))

    def _handle(self, pkt: Packet) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    # -- shared ----------------------------------------------------------------------------
    def on_bytes(self, data: bytes) -> None:
        if self.silent:
            return
        for item in self._reader.feed(data):
            with self.lock:
                if isinstance(item, CorruptPacket):
                    self.corrupt_packets += 1
                else:
                    self.packets.append(item)
                    self._handle(item)
                self.lock.notify_all()

    def reply(self, servo_id: int, error: int, params: bytes = b"") -> None:
        """Send a status packet (damaged when ``corrupt`` is set)."""
        pkt = bytearray(self.wire.status_packet(servo_id, error, params))
        if self.corrupt:
            pkt[-1] ^= 0xFF
        self.send(bytes(pkt))

    def wait_for(self, predicate: Callable[[], bool], timeout: float = 10.0) -> bool:
        """Wait until ``predicate()`` (evaluated under the simulator lock) holds; False on timeout."""
        deadline = time.monotonic() + timeout
        with self.lock:
            while not predicate():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self.lock.wait(remaining)
            return True

    def torque(self) -> dict[int, bool]:
        """Torque state of every simulated servo, by id."""
        with self.lock:
            return {i: s.torque_enabled for i, s in self.servos.items()}

    def set_torque(self, servo_id: int, on: bool) -> None:
        """Set a servo's torque directly (test setup: as if a previous run left it on)."""
        with self.lock:
            s = self.servos[servo_id]
            s.write(s._torque, b"\x01" if on else b"\x00")

    def _apply_sync_write(self, address: int, length: int, rest: bytes) -> None:
        for off in range(0, len(rest) - length, length + 1):
            target = self.servos.get(rest[off])
            if target is not None:
                target.write(address, rest[off + 1:off + 1 + length])


class SimulatedDynamixelBus(_ServoBusSim):
    """Dynamixel Protocol 2.0 servos (X-series control table) behind a pty.

    ``with SimulatedDynamixelBus(ids=[1, 2]) as sim: DynamixelBus.disarm({"port": sim.port, ...})``.
    """

    family = "dynamixel"
    wire = dxl
    WIDTH = 4     # X-series positions are 4-byte signed words
    MODEL = 1060  # XL430-W250

    def _handle(self, pkt: Packet) -> None:
        p = pkt.params
        if pkt.instruction == dxl.INST_STATUS:
            return  # our own kind of packet echoed back: not an instruction
        if pkt.instruction == dxl.INST_SYNC_WRITE and pkt.id == dxl.BROADCAST_ID and len(p) >= 4:
            self._apply_sync_write(int.from_bytes(p[0:2], "little"), int.from_bytes(p[2:4], "little"), p[4:])
            return
        servo = self.servos.get(pkt.id)
        if servo is None:
            return  # no such id on the bus: silence, as on a real bus
        if pkt.instruction == dxl.INST_PING:
            self.reply(pkt.id, 0, bytes(servo.table[0:2]) + b"\x2d")   # model + firmware 45
        elif pkt.instruction == dxl.INST_READ and len(p) == 4:
            addr, n = int.from_bytes(p[0:2], "little"), int.from_bytes(p[2:4], "little")
            if addr + n > len(servo.table):
                self.reply(pkt.id, 7)   # access error
            else:
                self.reply(pkt.id, 0, bytes(servo.table[addr:addr + n]))
        elif pkt.instruction == dxl.INST_WRITE and len(p) >= 3:
            ok = servo.write(int.from_bytes(p[0:2], "little"), p[2:])
            self.reply(pkt.id, 0 if ok else 7)
        else:
            self.reply(pkt.id, 2)       # instruction error


class SimulatedFeetechBus(_ServoBusSim):
    """Feetech STS servos (STS3215 control table, little-endian words) behind a pty."""

    family = "feetech"
    wire = ft
    WIDTH = 2    # STS positions are 2-byte little-endian words
    MODEL = 777  # STS3215 model number as the SDK reports it (0x0309)

    def _handle(self, pkt: Packet) -> None:
        p = pkt.params
        if pkt.instruction == ft.INST_SYNC_WRITE and pkt.id == ft.BROADCAST_ID and len(p) >= 2:
            self._apply_sync_write(p[0], p[1], p[2:])
            return
        servo = self.servos.get(pkt.id)
        if servo is None:
            return
        if pkt.instruction == ft.INST_PING:
            self.reply(pkt.id, 0)
        elif pkt.instruction == ft.INST_READ and len(p) == 2:
            addr, n = p[0], p[1]
            if addr + n > len(servo.table):
                self.reply(pkt.id, 0x02)   # angle/range error bit: the closest the servo has
            else:
                self.reply(pkt.id, 0, bytes(servo.table[addr:addr + n]))
        elif pkt.instruction == ft.INST_WRITE and len(p) >= 2:
            servo.write(p[0], p[1:])
            self.reply(pkt.id, 0)
