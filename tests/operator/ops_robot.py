"""The robot the operator tests run (importable by path, so the guardian can run its callback).

Its servo's disarm callback fails while ``<control>/fail`` exists; its pre-arm check
blocks while ``<control>/interlock`` exists. ``$OPS_TEST_JOURNAL`` sets the journal,
``OPS_TEST_GUARDIAN=1`` turns the guardian on.
"""

from __future__ import annotations

import os
from pathlib import Path

from beambots import Actuator, Command, Joint, Link, Robot, Settings
from beambots.commands import Arm, Disarm
from beambots.errors import Failed

CONTROL = Path(os.environ.get("OPS_TEST_CONTROL", "."))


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
    settings = Settings(disarm_timeout=2.0, journal=os.environ.get("OPS_TEST_JOURNAL") or None,
                        guardian=os.environ.get("OPS_TEST_GUARDIAN") == "1")
    commands = [Command("arm", handler=Arm, allowed_states=["disarmed"]),
                Command("disarm", handler=Disarm, allowed_states=["idle"])]
    prearm_checks = [interlock]
    topology = Link("base", Joint("j1", Actuator("servo", Servo)))
