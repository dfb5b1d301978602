"""PCA9685 16-channel PWM board on I2C (smbus2): the bus-owner Controller and a Servo.

Register names are the datasheet's (NXP PCA9685 rev. 4, section 7.3). Each channel n
has four registers from ``LED0_ON_L + 4*n``; bit 4 of ``LEDn_OFF_H`` is the channel's
*full off* bit, which wins over everything else (datasheet 7.3.3: "LEDn_FULL_OFF ...
takes precedence"), so setting it is the one write that makes a channel safe no
matter what the counters hold. ``ALL_LED_OFF_H`` sets it for all 16 channels at once.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import smbus2

from ..errors import Failed
from ..robot._components import Actuator, ComponentContext, Controller
from ._motion import guard_target, still_armed
from ._options import reject_unknown

__all__ = ["MODE1", "MODE2", "LED0_ON_L", "LED0_OFF_H", "ALL_LED_OFF_H", "PRE_SCALE", "FULL_OFF",
           "MODE1_SLEEP", "MODE1_AI", "MODE1_RESTART", "CHANNELS", "led_off_h", "PCA9685", "Servo"]

MODE1 = 0x00          # mode register 1
MODE2 = 0x01          # mode register 2
LED0_ON_L = 0x06      # first channel register; channel n starts at 0x06 + 4*n
LED0_OFF_H = 0x09     # LED0 output and brightness control byte 3 (holds the full-off bit)
ALL_LED_ON_L = 0xFA   # load all the LEDn_ON registers, byte 0
ALL_LED_OFF_H = 0xFD  # load all the LEDn_OFF registers, byte 3 (full-off bit for all channels)
PRE_SCALE = 0xFE      # prescaler for PWM output frequency (writable only while SLEEP)

FULL_OFF = 0x10       # bit 4 of LEDn_OFF_H / ALL_LED_OFF_H: channel fully off
MODE1_RESTART = 0x80  # MODE1 bit 7: restart enabled
MODE1_AI = 0x20       # MODE1 bit 5: register auto-increment (block writes)
MODE1_SLEEP = 0x10    # MODE1 bit 4: low-power mode, oscillator off
OSC_HZ = 25_000_000   # internal oscillator
CHANNELS = 16
DEFAULT_ADDRESS = 0x40


def led_off_h(channel: int) -> int:
    """Address of ``LEDn_OFF_H`` for channel n (0x09 + 4*n)."""
    return LED0_OFF_H + 4 * channel


def _check_channels(channels: Any, where: str) -> list[int]:
    if not isinstance(channels, Sequence) or isinstance(channels, (str, bytes)) or not channels:
        raise ValueError(f"{where}: channels must be a non-empty list of ints 0..15, got {channels!r}")
    for c in channels:
        if isinstance(c, bool) or not isinstance(c, int) or not 0 <= c < CHANNELS:
            raise ValueError(f"{where}: channel {c!r} must be an int 0..15")
    if len(set(channels)) != len(channels):
        raise ValueError(f"{where}: duplicate channels in {list(channels)}")
    return sorted(channels)


def _check_bus_address(bus: Any, address: Any, where: str) -> tuple[int, int]:
    if isinstance(bus, bool) or not isinstance(bus, int) or bus < 0:
        raise ValueError(f"{where}: bus must be the I2C bus number (/dev/i2c-N), got {bus!r}")
    if isinstance(address, bool) or not isinstance(address, int) or not 0x03 <= address <= 0x77:
        raise ValueError(f"{where}: address must be a 7-bit I2C address 0x03..0x77, got {address!r}")
    return bus, address


class PCA9685(Controller):
    """Robot-level Controller owning one PCA9685 board.

    ``Controller("pwm", PCA9685, bus=1, address=0x40, frequency=50)``.

    Options:
        bus: I2C bus number (``/dev/i2c-N``).
        address: 7-bit I2C address (default 0x40).
        frequency: PWM frequency in Hz (default 50, for hobby servos).
        channels: channels this board's disarm turns off (default: all 16, which is one
            ``ALL_LED_OFF_H`` write). Servos may only use listed channels.

    Bus-owner rule: the board registers the disarm for every channel; its Servo
    actuators register nothing.
    """

    _OPTIONS: ClassVar[frozenset[str]] = frozenset({"bus", "address", "frequency", "channels"})

    def start(self, ctx: ComponentContext) -> None:
        """Open the bus, set the frequency with every channel off, register the disarm (component thread)."""
        o = ctx.options
        where = f"PCA9685 {'/'.join(ctx.path)}"
        reject_unknown(o, self._OPTIONS, where)
        self.bus, self.address = _check_bus_address(o.get("bus"), o.get("address", DEFAULT_ADDRESS), where)
        self.channels = _check_channels(o.get("channels", list(range(CHANNELS))), where)
        freq = o.get("frequency", 50)
        if isinstance(freq, bool) or not isinstance(freq, (int, float)) or not 24 <= freq <= 1526:
            raise ValueError(f"{where}: frequency must be 24..1526 Hz (datasheet PRE_SCALE range), got {freq!r}")
        self.frequency = float(freq)
        self._ctx = ctx
        self._lock = threading.Lock()
        self._smbus = smbus2.SMBus(self.bus)
        ctx.register_disarm({"bus": self.bus, "address": self.address, "channels": self.channels})
        a = self.address
        prescale = round(OSC_HZ / (4096 * self.frequency)) - 1
        with self._lock:
            # Every channel off before the oscillator runs, so power-up never twitches a servo.
            self._smbus.write_byte_data(a, ALL_LED_OFF_H, FULL_OFF)
            self._smbus.write_byte_data(a, MODE1, MODE1_SLEEP)       # PRE_SCALE is writable only asleep
            self._smbus.write_byte_data(a, PRE_SCALE, prescale)
            self._smbus.write_byte_data(a, MODE1, MODE1_AI)          # wake, auto-increment for block writes

    def run(self, ctx: ComponentContext) -> None:
        """Hold the bus open until the component stops (component thread)."""
        try:
            ctx.stopping.wait()
        finally:
            with self._lock:
                self._smbus.close()

    def set_pulse(self, channel: int, microseconds: float) -> None:
        """Drive ``channel`` with a pulse of ``microseconds`` each period; the caller checked armed.

        Write, then re-check (beambots.hardware._motion): if the robot stopped being
        armed during the write, the channel is set fully off at once.
        """
        if channel not in self.channels:
            raise ValueError(f"PCA9685 bus {self.bus} address 0x{self.address:02x}: channel {channel} "
                             f"is not one of {self.channels}")
        off = round(microseconds * self.frequency * 4096 / 1_000_000)
        if not 0 <= off < 4096:
            raise ValueError(f"PCA9685: pulse {microseconds} us does not fit a {self.frequency:g} Hz period")
        with self._lock:
            # ON at count 0, OFF at `off`; writing OFF_H also clears the full-off bit.
            self._smbus.write_i2c_block_data(self.address, LED0_ON_L + 4 * channel,
                                             [0, 0, off & 0xFF, off >> 8])
        if not still_armed(self._ctx):
            self.full_off(channel)

    def full_off(self, channel: int) -> None:
        """Set one channel's full-off bit."""
        with self._lock:
            self._smbus.write_byte_data(self.address, led_off_h(channel), FULL_OFF)

    @staticmethod
    def disarm(opts: Mapping[str, Any]) -> Failed | None:
        """Set the full-off bit of every listed channel on a freshly opened bus.

        Args:
            opts: ``{"bus": int, "address": int, "channels": [int, ...]}``.

        Returns:
            None when every write was acknowledged (smbus2 raises on a NACK); ``Failed``
            naming the bus, address and channel otherwise. With all 16 channels listed it
            is one ``ALL_LED_OFF_H`` write. Runs on an executor thread or in the guardian.
        """
        try:
            if not isinstance(opts, Mapping):
                raise ValueError(f"PCA9685 disarm opts must be a mapping with bus, address, channels; got {opts!r}")
            reject_unknown(opts, ("bus", "address", "channels"), "PCA9685 disarm opts", what="key(s)")
            bus, address = _check_bus_address(opts.get("bus"), opts.get("address", DEFAULT_ADDRESS),
                                              "PCA9685 disarm")
            channels = _check_channels(opts.get("channels", list(range(CHANNELS))), "PCA9685 disarm")
        except ValueError as exc:
            return Failed(str(exc))
        where = f"PCA9685 on I2C bus {bus} address 0x{address:02x}"
        try:
            dev = smbus2.SMBus(bus)
        except OSError as exc:
            return Failed(f"{where}: cannot open /dev/i2c-{bus}: {exc}; channels {channels} NOT turned off")
        with dev:
            if len(channels) == CHANNELS:
                try:
                    dev.write_byte_data(address, ALL_LED_OFF_H, FULL_OFF)
                except OSError as exc:
                    return Failed(f"{where}: ALL_LED_OFF_H write failed (channels {channels}): {exc}")
                return None
            failed = []
            for ch in channels:
                # Keep going after a failure: every channel that can be turned off must be.
                try:
                    dev.write_byte_data(address, led_off_h(ch), FULL_OFF)
                except OSError as exc:
                    failed.append(f"channel {ch}: {exc}")
            if failed:
                return Failed(f"{where}: full-off write failed for {'; '.join(failed)}")
        return None


class Servo(Actuator):
    """A hobby servo on one PCA9685 channel.

    ``Actuator("servo", Servo, board="pwm", channel=0)`` under a Joint.

    Options:
        board: name of the PCA9685 controller (``ctx.robot.controller(board)``).
        channel: 0..15 (must be one of the board's channels).
        min_us / max_us: pulse widths at the two ends of travel (default 500 / 2500).
        travel: radians between the two ends (default pi); position 0 is the middle.
        clamp: clamp targets to the joint limits instead of refusing (default False).
    """

    _OPTIONS: ClassVar[frozenset[str]] = frozenset({"board", "channel", "min_us", "max_us", "travel", "clamp"})

    def start(self, ctx: ComponentContext) -> None:
        """Find the board and check the channel is covered by its disarm (component thread)."""
        o = ctx.options
        where = f"PCA9685 Servo {'/'.join(ctx.path)}"
        reject_unknown(o, self._OPTIONS, where)
        self._ctx = ctx
        self.board = ctx.robot.controller(o["board"])
        if not isinstance(self.board, PCA9685):
            raise ValueError(f"{where}: controller {o['board']!r} is not a PCA9685")
        self.channel = o["channel"]
        if self.channel not in self.board.channels:
            raise ValueError(f"{where}: channel {self.channel!r} is not one of board {o['board']!r} "
                             f"channels {self.board.channels}, so its disarm would not cover it")
        self.min_us = float(o.get("min_us", 500))
        self.max_us = float(o.get("max_us", 2500))
        self.travel = float(o.get("travel", math.pi))
        self.clamp = bool(o.get("clamp", False))

    def pulse_us(self, position: float) -> float:
        """Pulse width for a position in radians (0 is mid-travel)."""
        mid = (self.min_us + self.max_us) / 2
        return mid + position / self.travel * (self.max_us - self.min_us)

    def move_to(self, position: float) -> float:
        """Move to ``position`` (rad). Any thread.

        Returns:
            The position commanded (the clamped bound when ``clamp=True``).

        Raises:
            beambots.hardware.MotionRefused: not armed, or outside the joint limits.
            OSError: the I2C write failed.
        """
        target = guard_target(self._ctx, position, clamp=self.clamp)
        self.board.set_pulse(self.channel, self.pulse_us(target))
        return target
