"""PCA9685 on the recording smbus2 fake: full-off bits, ALL_LED, failures."""

from __future__ import annotations

import errno
import json

import pytest
from hardware_helpers import start_component

from beambots.errors import Failed
from beambots.hardware import MotionRefused
from beambots.hardware import pca9685 as pca
from beambots.robot._topology import Joint
from beambots.testing import I2COp, patch_smbus


def test_register_addresses_are_the_datasheets():
    # NXP PCA9685 section 7.3: LED0_ON_L 06h, LED0_OFF_H 09h, LED15_OFF_H 45h, ALL_LED_OFF_H FDh.
    assert (pca.LED0_ON_L, pca.led_off_h(0), pca.led_off_h(15), pca.ALL_LED_OFF_H) == (0x06, 0x09, 0x45, 0xFD)
    assert pca.FULL_OFF == 1 << 4


def test_disarm_sets_full_off_bit_of_each_listed_channel_on_a_fresh_bus():
    with patch_smbus() as i2c:
        assert pca.PCA9685.disarm({"bus": 1, "address": 0x41, "channels": [0, 3, 15]}) is None
    assert i2c.opened == [1]
    assert i2c.ops == [I2COp(1, "write_byte_data", 0x41, 0x09, 0x10),
                       I2COp(1, "write_byte_data", 0x41, 0x15, 0x10),
                       I2COp(1, "write_byte_data", 0x41, 0x45, 0x10)]


def test_disarm_with_all_channels_is_one_all_led_write():
    with patch_smbus() as i2c:
        assert pca.PCA9685.disarm({"bus": 0, "address": 0x40, "channels": list(range(16))}) is None
    assert i2c.ops == [I2COp(0, "write_byte_data", 0x40, pca.ALL_LED_OFF_H, pca.FULL_OFF)]


def test_nack_becomes_failed_naming_bus_address_channel_and_others_still_written():
    with patch_smbus() as i2c:
        i2c.fail(op="write_byte_data", register=pca.led_off_h(3))
        result = pca.PCA9685.disarm({"bus": 1, "address": 0x40, "channels": [2, 3, 4]})
    assert isinstance(result, Failed)
    assert "bus 1" in result.reason and "0x40" in result.reason and "channel 3" in result.reason
    assert [o.register for o in i2c.writes()] == [pca.led_off_h(2), pca.led_off_h(3), pca.led_off_h(4)]


def test_all_led_nack_is_failed():
    with patch_smbus() as i2c:
        i2c.fail(OSError(errno.EIO, "Input/output error"))
        result = pca.PCA9685.disarm({"bus": 1, "address": 0x40, "channels": list(range(16))})
    assert isinstance(result, Failed) and "ALL_LED_OFF_H" in result.reason and "Input/output" in result.reason


def test_missing_bus_is_failed():
    with patch_smbus() as i2c:
        i2c.missing_buses.add(7)
        result = pca.PCA9685.disarm({"bus": 7, "address": 0x40, "channels": [0]})
    assert isinstance(result, Failed) and "/dev/i2c-7" in result.reason and "NOT turned off" in result.reason


@pytest.mark.parametrize("bad, msg", [
    ({"bus": "1", "address": 0x40, "channels": [0]}, "bus"),
    ({"bus": 1, "address": 0x99, "channels": [0]}, "address"),
    ({"bus": 1, "address": 0x40, "channels": [16]}, "channel 16"),
    ({"bus": 1, "address": 0x40, "channels": [0], "freq": 50}, "unknown key"),
])
def test_bad_opts_fail_without_raising(bad, msg):
    with patch_smbus():
        result = pca.PCA9685.disarm(bad)
    assert isinstance(result, Failed) and msg in result.reason


@pytest.fixture
def board(robot):
    with patch_smbus() as i2c:
        b = pca.PCA9685()
        start_component(robot, b, ("controller", "pwm"), bus=1, address=0x40, frequency=50)
        servo = pca.Servo()
        start_component(robot, servo, ("base", "j1", "servo"),
                        joint=Joint("j1", limits={"lower": -1.0, "upper": 1.0}), board="pwm", channel=2)
        yield i2c, b, servo


def test_start_turns_everything_off_before_waking_and_registers_all_channels(board, robot):
    i2c, _, _ = board
    assert i2c.ops[0] == I2COp(1, "write_byte_data", 0x40, pca.ALL_LED_OFF_H, pca.FULL_OFF)
    assert I2COp(1, "write_byte_data", 0x40, pca.PRE_SCALE, 121) in i2c.ops   # 25 MHz / (4096 * 50) - 1
    disarm, opts = robot.registrations[("controller", "pwm")]
    assert disarm is pca.PCA9685.disarm and opts == {"bus": 1, "address": 0x40, "channels": list(range(16))}
    assert list(robot.registrations) == [("controller", "pwm")]   # the servo registers nothing


def test_servo_move_writes_the_pulse_when_armed(board, robot):
    i2c, _, servo = board
    robot.safety.state = "armed"
    servo.move_to(0.0)   # mid travel: 1500 us at 50 Hz = 307 counts
    assert i2c.ops[-1] == I2COp(1, "write_i2c_block_data", 0x40, pca.LED0_ON_L + 8, [0, 0, 307 & 0xFF, 307 >> 8])


def test_servo_refuses_when_not_armed_and_outside_limits(board, robot):
    i2c, _, servo = board
    n = len(i2c.ops)
    with pytest.raises(MotionRefused, match="not armed"):
        servo.move_to(0.1)
    robot.safety.state = "armed"
    with pytest.raises(MotionRefused, match=r"joint 'j1': target 1.2 is above the upper limit 1.0"):
        servo.move_to(1.2)
    assert len(i2c.ops) == n


def test_channel_outside_the_boards_disarm_is_refused(board, robot):
    i2c, b, _ = board
    with patch_smbus():
        small = pca.PCA9685()
        start_component(robot, small, ("controller", "small"), bus=1, address=0x41, channels=[0, 1])
    with pytest.raises(ValueError, match="channel 5 is not one of board 'small' channels"):
        start_component(robot, pca.Servo(), ("base", "j2", "servo"), joint=Joint("j2"), board="small", channel=5)


def test_dead_servo_still_disarmed_through_the_board(board, robot):
    i2c, _, servo = board
    robot.safety.state = "armed"
    servo.move_to(0.5)
    del servo
    disarm, opts = robot.registrations[("controller", "pwm")]
    assert disarm(json.loads(json.dumps(opts))) is None
    assert i2c.ops[-1] == I2COp(1, "write_byte_data", 0x40, pca.ALL_LED_OFF_H, pca.FULL_OFF)
    assert i2c.opened == [1, 1]   # a fresh bus object for the disarm
