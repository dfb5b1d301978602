"""A real robot process for the console and MCP tests (and bench/bench_console.py).

Usage: ``BB_TEST_CONTROL=DIR python robot_proc.py NAME [NAME ...]``. Starts one
:class:`Plain` robot per name (no flagged commands: an arm or disarm request flips the
state itself, so its caller is the recorded cause), prints ``ready <pid> <socket>``,
then obeys one command per stdin line, answering ``ok <line>`` on stdout:

* ``fail NAME on|off`` — NAME's disarm callback fails (``Failed``) or succeeds;
* ``hwerror NAME TEXT`` — report a hardware error on NAME's servo;
* ``quit`` (or end of input) — stop every robot and exit.

Each disarm callback appends the wall time it started at to ``DIR/NAME.starts`` (the
benchmark's click-to-callback figure). ``$BB_TEST_JOURNAL`` sets the journal.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from beambots import Actuator, Command, CommandHandler, Joint, Link, Robot, Settings, safety
from beambots.errors import Failed

CONTROL = Path(os.environ.get("BB_TEST_CONTROL", "."))


class Servo(Actuator):
    def start(self, ctx):
        ctx.register_disarm({"control": str(CONTROL), "robot": ctx.robot.name})

    @staticmethod
    def disarm(opts):
        control = Path(opts["control"])
        with open(control / f"{opts['robot']}.starts", "a") as f:
            f.write(f"{time.time()!r}\n")
        if (control / f"{opts['robot']}.fail").exists():
            return Failed("torque-off not acknowledged")
        return None


class Wave(CommandHandler):
    def run(self, goal, ctx):
        return {"waved": int(goal.get("times", 1))}


class Plain(Robot):
    settings = Settings(disarm_timeout=2.0, journal=os.environ.get("BB_TEST_JOURNAL") or None)
    commands = [Command("wave", handler=Wave, allowed_states=["idle"])]
    topology = Link("base", Joint("j1", Actuator("servo", Servo)))


def main() -> int:
    robots = {n: Plain.start(name=n) for n in sys.argv[1:]}
    from beambots import operator

    print(f"ready {os.getpid()} {operator.server_socket()}", flush=True)
    for line in sys.stdin:
        words = line.split(maxsplit=2)
        if not words or words[0] == "quit":
            break
        if words[0] == "fail":
            flag = CONTROL / f"{words[1]}.fail"
            if words[2].strip() == "on":
                flag.write_text("on")
            else:
                flag.unlink(missing_ok=True)
        elif words[0] == "hwerror":
            safety.report_error(robots[words[1]], ("base", "j1", "servo"), words[2].strip())
        else:
            print(f"unknown {line.strip()}", flush=True)
            continue
        print(f"ok {line.strip()}", flush=True)
    for r in robots.values():
        r.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
