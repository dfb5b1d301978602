"""A robot process for the kill tests: guardian on, journal at argv[1], callbacks write
to the FIFO at argv[2]. Arms, prints ``armed <pid> <guardian pid>``, then waits until
killed (or its stdin closes)."""

from __future__ import annotations

import sys

import fparts

from beambots import Actuator, Joint, Link, Robot, Settings, safety

journal, fifo = sys.argv[1], sys.argv[2]


class Killed(Robot):
    settings = Settings(guardian=True, journal=journal)
    topology = Link("base", Joint("j", Actuator("servo", fparts.Servo, fifo=fifo)))


robot = Killed.start()
safety.arm(robot)
print("armed", robot._guardian.guardian_pid, flush=True)
sys.stdin.read()
robot.stop()
