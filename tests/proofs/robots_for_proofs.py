"""Robots for the robot-level proof tests and ``beambots verify robots_for_proofs:GoodRobot``.

Both pass the class checks; ``StrandedRobot`` still fails a proof (a custom state with
no way back), which the class checks do not look at.
"""

from __future__ import annotations

from beambots import Command, CommandHandler, Robot, State
from beambots.commands import Arm, Disarm


class Noop(CommandHandler):
    def run(self, goal, ctx):
        return None


class GoodRobot(Robot):
    """Built-in Arm/Disarm and a custom state with a command into it and one out."""

    states = [State("waving", doc="arm up, waving")]
    commands = [
        Command("arm", handler=Arm, allowed_states=["disarmed"]),
        Command("disarm", handler=Disarm, allowed_states=["idle", "waving", "executing"]),
        Command("wave", handler=Noop, allowed_states=["idle"], next_state="waving"),
        Command("rest", handler=Noop, allowed_states=["waving"], next_state="idle"),
    ]


class StrandedRobot(Robot):
    """Once ``parked``, only ``beep`` runs, and it stays in ``parked``."""

    states = [State("parked")]
    commands = [
        Command("arm", handler=Arm, allowed_states=["disarmed"]),
        Command("disarm", handler=Disarm, allowed_states=["idle", "parked", "executing"]),
        Command("park", handler=Noop, allowed_states=["idle"], next_state="parked"),
        Command("beep", handler=Noop, allowed_states=["parked"]),
    ]


NOT_A_ROBOT = 42
