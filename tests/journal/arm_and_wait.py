"""A robot process that arms and then waits to be killed.

Usage: arm_and_wait.py JOURNAL. Prints ``armed`` the moment ``safety.arm`` returned.
"""

from __future__ import annotations

import sys

from beambots import Robot, SafetyController, Settings, safety


def main() -> None:
    class Crashy(Robot):
        settings = Settings(journal=sys.argv[1])

    robot = Crashy.start(safety_controller=SafetyController(install_shutdown_hooks=False), name="crashy")
    safety.arm(robot)
    print("armed", flush=True)
    sys.stdin.readline()  # killed by the test before anything else happens


if __name__ == "__main__":
    main()
