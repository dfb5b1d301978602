"""Hardware drivers: components whose ``disarm(opts)`` makes real hardware safe.

Layout (import the driver module you use; each needs its extra, nothing here does):

* ``beambots.hardware.pca9685``: ``PCA9685`` (Controller), ``Servo``, ``ESC``,
  ``ContinuousServo`` on smbus2.
* ``beambots.hardware.dynamixel``: Protocol 2.0 packets, per-model tables, ``DynamixelBus``, ``Servo``.
* ``beambots.hardware.dynamixel1``: Protocol 1.0 (AX, MX on 1.0), ``Dynamixel1Bus``, ``Servo``.
* ``beambots.hardware.feetech``: SCS/STS packets, ``FeetechBus``, ``Servo``.
* ``beambots.hardware.gpio``: ``GpioOutputs`` (gpiozero or gpiod), ``OutputLine``.
* ``beambots.hardware.can``: ``CanBus`` (python-can): CubeMars AK / Damiao MIT mode, ODrive.
* ``beambots.hardware.watchdog``: ``Heartbeat`` (watchdog pulses + dual-channel enable).
* ``beambots.hardware.estop``: ``EStop`` (an input line that disarms with cause ``estop``).

Re-exported here: ``MotionRefused``, the error every actuator's ``move_to`` raises
when the robot is not armed or a target is outside its joint's limits (the
reference's fourth layer, per-actuator safety). Simulators live in ``beambots.testing``.
"""

from ._motion import MotionRefused as MotionRefused

__all__ = ["MotionRefused"]
