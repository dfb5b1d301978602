"""A real robot process for the operator tests.

Usage: ``OPS_TEST_CONTROL=DIR python robot_process.py NAME [NAME ...]``. Starts one
:class:`ops_robot.TinyRobot` per name, prints ``ready <pid> <socket>`` and runs until
its stdin closes; then stops every robot and prints ``stopped <socket>``.
"""

from __future__ import annotations

import os
import sys

from ops_robot import TinyRobot

from beambots import operator


def main() -> int:
    robots = [TinyRobot.start(name=n) for n in sys.argv[1:]]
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
