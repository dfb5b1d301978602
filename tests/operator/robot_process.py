"""A real robot process for the operator tests.

Usage: ``python robot_process.py CONTROL_DIR NAME [NAME ...]``. Starts one robot per
name (each with one servo whose disarm callback fails while ``CONTROL_DIR/fail``
exists, and a pre-arm check that blocks while ``CONTROL_DIR/interlock`` exists),
prints ``ready <pid> <socket>`` and runs until its stdin closes; then stops every
robot and prints ``stopped``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from beambots import Actuator, Command, Joint, Link, Robot, Settings, operator
from beambots.commands import Arm, Disarm
from beambots.errors import Failed

CONTROL = Path(sys.argv[1])


class Servo(Actuator):
    def start(self, ctx):
        ctx.register_disarm({"control": str(CONTROL), "path": "/".join(ctx.path)})

    @staticmethod
    def disarm(opts):
        if (Path(opts["control"]) / "fail").exists():
            return Failed(f"{opts['path']}: torque-off not acknowledged")
        return None


def interlock(robot):
    return "interlock open" if (CONTROL / "interlock").exists() else None


class TinyRobot(Robot):
    settings = Settings(disarm_timeout=2.0, journal=os.environ.get("OPS_TEST_JOURNAL") or None)
    commands = [Command("arm", handler=Arm, allowed_states=["disarmed"]),
                Command("disarm", handler=Disarm, allowed_states=["idle"])]
    prearm_checks = [interlock]
    topology = Link("base", Joint("j1", Actuator("servo", Servo)))


def main() -> int:
    robots = [TinyRobot.start(name=n) for n in sys.argv[2:]]
    for r in robots:
        # Idempotent; the robot runtime enrols every robot itself once wired (issue 8).
        operator.enroll(r)
        assert r.safety_controller.registrations(r.name), "servo registered its disarm callback"
    print(f"ready {os.getpid()} {operator.server_socket()}", flush=True)
    sys.stdin.read()  # until the test closes our stdin
    for r in robots:
        r.stop()
        operator.withdraw(r)
    print(f"stopped {operator.server_socket()}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
