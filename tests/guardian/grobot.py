"""A robot definition for the guardian integration test (module level: importable)."""

from __future__ import annotations

from beambots import Actuator, Joint, Link, Robot, Settings

import gcallbacks


class FifoServo(Actuator):
    """An actuator whose disarm tells the FIFO in ``opts`` (run by the guardian)."""

    def start(self, ctx):
        ctx.register_disarm({"fifo": ctx.options["fifo"], "tag": "servo"})

    @staticmethod
    def disarm(opts):
        gcallbacks.mark(opts)


def make_robot(journal: str, fifo: str) -> type:
    class GuardedArm(Robot):
        settings = Settings(guardian=True, journal=journal, guardian_window=5.0)
        topology = Link("base", Joint("j1", Actuator("servo", FifoServo, fifo=fifo)))

    return GuardedArm
