"""A simulated fleet robot, one per process: ``python -m beambots.fleet._sim --url URL --serial NAME``.

Used by the fleet demo, the tests and the benchmark. Two simulated servos; each disarm
callback prints ``callback <serial> <path> <CLOCK_MONOTONIC ns>`` when it starts (the
clock is the same for every process of the machine, so a benchmark can compare it
with the moment it sent the e-stop). Prints ``ready <serial>`` once its fleet link is
connected; stops in order (final state, OFFLINE) when its standard input closes.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from typing import Any

from ..robot import Actuator, Joint, Link, Robot, Settings
from ._config import Fleet

_out = threading.Lock()


def say(*words: object) -> None:
    with _out:
        sys.stdout.write(" ".join(str(w) for w in words) + "\n")
        sys.stdout.flush()


class SimServo(Actuator):
    """A servo that only says when its disarm starts."""

    def start(self, ctx: Any) -> None:
        ctx.register_disarm({"serial": ctx.robot.name, "path": "/".join(ctx.path)})

    @staticmethod
    def disarm(opts: Any) -> None:
        say("callback", opts["serial"], opts["path"], time.monotonic_ns())


class SimArmBase(Robot):
    """A simulated two-servo fleet arm."""

    topology = Link("base", Joint("shoulder", Actuator("servo1", SimServo)),
                    Joint("elbow", Actuator("servo2", SimServo)))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m beambots.fleet._sim")
    p.add_argument("--url", required=True)
    p.add_argument("--serial", required=True)
    p.add_argument("--manufacturer", default="beambots")
    p.add_argument("--deadman", type=float)
    p.add_argument("--ca-file")
    p.add_argument("--state-interval", type=float, default=30.0)
    a = p.parse_args(argv)
    fleet = Fleet(url=a.url, manufacturer=a.manufacturer, serial_number=a.serial, deadman=a.deadman,
                  ca_file=a.ca_file, state_interval=a.state_interval)
    cls = type("SimArm", (SimArmBase,), {"settings": Settings(fleet=fleet), "__module__": __name__,
                                         "__doc__": SimArmBase.__doc__})
    robot = cls.start(name=a.serial)
    try:
        link = robot.fleet_link
        if link.wait_connected(60.0):
            say("ready", a.serial)
        else:
            say("unconnected", a.serial)
        sys.stdin.read()  # until the parent closes our stdin (or dies)
    finally:
        robot.stop()
    say("stopped", a.serial)
    return 0


if __name__ == "__main__":
    sys.exit(main())
