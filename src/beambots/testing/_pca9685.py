"""A simulated PCA9685 (NXP PCA9685 datasheet rev. 4) behind the recording smbus fake.

``i2c.attach(bus, address, SimulatedPCA9685())`` inside :func:`patch_smbus`: the
chip's registers then behave as the datasheet says (power-up values, ALL_LED
registers loading every channel and reading back 0, PRE_SCALE writable only in
SLEEP, auto-increment only with MODE1 AI), and :meth:`SimulatedPCA9685.output`
says what a servo or ESC on a channel sees: ``"low"``, ``"high"``, ``"hi-z"`` or
a pulse width in microseconds. Faults: ``drop_writes`` (the chip ACKs and ignores
every write, as a chip in reset or another master's address clash would),
``ignored_registers`` (the same for some registers only) and the
OE pin level, ``oe`` (``"low"`` enables the outputs; breakouts pull it low).
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["SimulatedPCA9685"]

MODE1, MODE2, LED0_ON_L, ALL_LED_ON_L, PRE_SCALE = 0x00, 0x01, 0x06, 0xFA, 0xFE
SLEEP, AI = 0x10, 0x20
INVRT, OUTDRV = 0x10, 0x04
OSC_HZ = 25_000_000


class SimulatedPCA9685:
    """Register-level model of one PCA9685 (attach it to a FakeI2C bus address)."""

    def __init__(self) -> None:
        self.regs = bytearray(256)
        self.drop_writes = False
        # Registers whose writes are ACKed and lost (another I2C master or program
        # rewriting them): the read-back is what must notice.
        self.ignored_registers: set[int] = set()
        self.oe: str | Callable[[], str] = "low"
        self.power_cycle()

    def power_cycle(self) -> None:
        """Back to the power-up register values (datasheet 7.3: MODE1 11h, MODE2 04h, full off)."""
        self.regs[:] = bytes(256)
        self.regs[MODE1] = 0x11          # SLEEP | ALLCALL
        self.regs[MODE2] = OUTDRV
        self.regs[PRE_SCALE] = 0x1E      # 200 Hz
        for ch in range(16):
            self.regs[LED0_ON_L + 4 * ch + 3] = 0x10   # LEDn_OFF_H full off

    # -- the bus side (FakeSMBus calls these) ---------------------------------------------
    @property
    def auto_increment(self) -> bool:
        return bool(self.regs[MODE1] & AI)

    def read(self, register: int) -> int:
        if ALL_LED_ON_L <= register <= ALL_LED_ON_L + 3:
            return 0   # the ALL_LED registers are write-only: they read 00h
        return self.regs[register]

    def write(self, register: int, value: int) -> None:
        if self.drop_writes or register in self.ignored_registers:
            return
        value &= 0xFF
        if register == PRE_SCALE and not self.regs[MODE1] & SLEEP:
            return     # PRE_SCALE is written only while SLEEP is set
        if ALL_LED_ON_L <= register <= ALL_LED_ON_L + 3:
            for ch in range(16):
                self.regs[LED0_ON_L + 4 * ch + (register - ALL_LED_ON_L)] = value
            return
        self.regs[register] = value

    # -- what the outputs do -------------------------------------------------------------
    @property
    def frequency(self) -> float:
        return OSC_HZ / (4096 * (self.regs[PRE_SCALE] + 1))

    def _oe(self) -> str:
        return self.oe() if callable(self.oe) else self.oe

    def output(self, channel: int) -> str | float:
        """What channel ``channel``'s pin does: a level, ``"hi-z"``, or a pulse in microseconds."""
        mode2 = self.regs[MODE2]
        inv = bool(mode2 & INVRT)
        if self._oe() == "high":
            outne = mode2 & 0x03
            if outne == 0:
                return "low"
            return "high" if outne == 1 and mode2 & OUTDRV else "hi-z"
        base = LED0_ON_L + 4 * channel
        on = self.regs[base] | (self.regs[base + 1] & 0x0F) << 8
        off = self.regs[base + 2] | (self.regs[base + 3] & 0x0F) << 8
        full_on, full_off = self.regs[base + 1] & 0x10, self.regs[base + 3] & 0x10
        off_level, on_level = ("high", "low") if inv else ("low", "high")
        if full_off or self.regs[MODE1] & SLEEP:
            return off_level   # full off wins over everything; asleep, the PWM stops
        if full_on:
            return on_level
        width = (off - on) % 4096
        if width == 0:
            return off_level
        us = width * 1_000_000 / (4096 * self.frequency)
        return f"inverted {us:.0f} us" if inv else us
