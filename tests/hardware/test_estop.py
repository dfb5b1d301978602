"""EStop: the byte protocol on the pty simulator, and the real pyserial modem-line path."""

from __future__ import annotations

import threading
from contextlib import contextmanager

import pytest
import serial
from hardware_helpers import start_component

from beambots.hardware.estop import ByteReader, EStop
from beambots.testing import ManualClock, SimulatedEStop, patch_modem_lines


@contextmanager
def running_byte_estop(robot, box, window):
    """An EStop on ``box`` in ``bytes`` mode, robot armed, polling on its own thread until exit."""
    es = EStop()
    ctx = start_component(robot, es, ("sensor", "estop"), port=box.port, line="bytes", window=window)
    robot.safety.state = "armed"
    t = threading.Thread(target=es.run, args=(ctx,))
    t.start()
    try:
        yield es
    finally:
        ctx.stopping.set()
        t.join()


def test_pressing_the_simulated_button_disarms_with_cause_estop(robot):
    with SimulatedEStop(period=0.02) as box:
        with running_byte_estop(robot, box, window=5.0):
            box.press()
            assert robot.emergency.wait(timeout=10)
        cause, reason = robot.emergencies[0]
        assert cause == "estop" and box.port in reason and "opened" in reason
        assert robot.registrations == {}   # an input: nothing of its own to disarm


def test_a_silent_box_counts_as_open(robot):
    with SimulatedEStop(period=0.02) as box:
        with running_byte_estop(robot, box, window=0.2):
            box.go_silent()
            assert robot.emergency.wait(timeout=10)


def test_byte_reader_window_with_manual_clock():
    ser = serial.serial_for_url("loop://", timeout=0)
    clock = ManualClock()
    r = ByteReader(ser, window=0.5, clock=clock)
    assert not r.closed()                 # open until the box first says closed
    ser.write(b"C")
    assert r.closed()
    clock.advance(0.5)
    assert r.closed()                     # at the window: still fresh
    clock.advance(0.01)
    assert not r.closed()                 # stale: open
    ser.write(b"CO")
    assert not r.closed()                 # the latest report wins
    ser.close()


def test_modem_line_cts_on_a_pty_through_pyserials_getter(robot):
    """The real adapter path: pyserial's ``cts`` property, lines emulated at its ioctl layer."""
    with SimulatedEStop() as box, patch_modem_lines(box.port) as lines:
        lines.set(box.port, cts=True)
        es = EStop()
        start_component(robot, es, ("sensor", "estop"), port=box.port, line="cts")
        assert lines.get(box.port, "rts")     # the contact loop's source is driven high
        robot.safety.state = "armed"
        assert es.poll_once() and robot.emergencies == []
        lines.set(box.port, cts=False)        # contact opens
        assert not es.poll_once()
        assert robot.emergencies[0][0] == "estop" and "cts" in robot.emergencies[0][1]
        assert not es.poll_once() and es.trips == 1   # disarmed already: no second disarm
        es._ser.close()


def test_modem_line_loop_url_wiring(robot):
    # pyserial's loop:// wires RTS to CTS: dropping RTS is the contact opening.
    es = EStop()
    start_component(robot, es, ("sensor", "estop"), port="loop://", line="cts")
    robot.safety.state = "armed"
    assert es.poll_once()
    es._ser.rts = False
    assert not es.poll_once() and robot.emergencies[0][0] == "estop"
    es._ser.close()


def test_unreadable_line_counts_as_open(robot):
    # On a bare pty the modem ioctls fail (ENOTTY): fail-safe, the robot disarms.
    with SimulatedEStop() as box:
        es = EStop()
        start_component(robot, es, ("sensor", "estop"), port=box.port, line="dsr", drive=None)
        robot.safety.state = "armed"
        assert not es.poll_once() and robot.emergencies
        es._ser.close()


def test_bad_line_is_rejected(robot):
    with pytest.raises(ValueError, match="line 'ri' must be one of cts, dsr, cd, bytes"):
        start_component(robot, EStop(), ("sensor", "estop"), port="loop://", line="ri")


def test_the_estop_gate_refuses_arm_while_the_contact_is_open_and_follows_restarts(robot):
    with SimulatedEStop() as box, patch_modem_lines(box.port) as lines:
        es = EStop()
        ctx = start_component(robot, es, ("sensor", "estop"), port=box.port, line="cts")
        (gate,) = robot.safety_controller.gates
        lines.set(box.port, cts=True)
        assert gate.arm_blockers() == []
        lines.set(box.port, cts=False)
        (blocker,) = gate.arm_blockers()
        assert blocker.code == "estop_open" and "is open" in blocker.reason and box.port in blocker.reason
        lines.set(box.port, cts=True)
        es._ser.close()                          # the sensor crashed: its closed port reads open
        assert "is open" in gate.arm_blockers()[0].reason
        again = EStop()                          # restarted: the same gate asks the new instance
        ctx = start_component(robot, again, ("sensor", "estop"), port=box.port, line="cts")
        assert robot.safety_controller.gates == [gate] and gate.arm_blockers() == []
        ctx.stopping.set()
        again.run(ctx)                           # an orderly stop removes the gate
        assert robot.safety_controller.gates == []


@pytest.mark.parametrize("drive", ["baudrate", "cts", "RTS", 1])
def test_a_drive_that_is_not_an_output_line_is_rejected(robot, drive):
    # setattr(port, drive, True) would set some other attribute of the port (or its
    # baud rate), and the contact loop would never get its source.
    with pytest.raises(ValueError, match=r"drive .* must be 'rts', 'dtr' or None"):
        start_component(robot, EStop(), ("sensor", "estop"), port="loop://", line="cts", drive=drive)


def test_a_bad_baudrate_is_rejected_by_name(robot):
    with pytest.raises(ValueError, match="baudrate must be a positive int, got '9600'"):
        start_component(robot, EStop(), ("sensor", "estop"), port="loop://", line="bytes", baudrate="9600")
