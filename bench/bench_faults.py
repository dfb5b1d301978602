"""Latency to safe for the fault matrix in docs/reliability.md (a script, not a test).

For each fault, the time from the injected fault to the robot being safe (the
``disarmed`` or ``error`` transition published), over ``--trials`` trials:

- ``crash loop, depth d``: a servo d joints deep starts crashing on every run, from
  its first crash to ``error`` (topology budget 3 in 5 s);
- ``guardian SIGKILL`` / ``guardian SIGSTOP``: the armed robot's guardian is killed or
  stopped, to ``disarmed`` (cause ``guardian_lost``; default window 0.5 s);
- ``operator disarm, 70 idle clients``: an operator ``disarm`` request while 70
  connections sit idle on the socket, from the request to its answer.

Run: ``.venv/bin/python bench/bench_faults.py [--trials 5]``.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "faults"))

import fparts  # noqa: E402 - importable by the guardian through the path above

from beambots import Actuator, Joint, Link, Robot, SafetyController, Settings, operator, safety  # noqa: E402

GO = threading.Event()
FIRST: list[float] = []


class Looping(Actuator):
    def start(self, ctx):
        ctx.register_disarm({})

    def run(self, ctx):
        while not GO.wait(0.01):
            if ctx.stopping.is_set():
                return
        if not FIRST:
            FIRST.append(time.perf_counter())
        raise RuntimeError("servo does not answer")

    @staticmethod
    def disarm(opts):
        return None


def _chain(depth):
    node = Joint(f"j{depth}", Actuator("servo", Looping))
    for level in range(depth - 1, 0, -1):
        node = Joint(f"j{level}", Link(f"l{level}", node))
    return Link("base", node)


def _until(sub, state):
    while True:
        msg = sub.get(timeout=60.0)
        if msg is None:
            raise RuntimeError(f"never reached {state}")
        if msg.path == ("state_machine",) and msg.payload.to_state == state:
            return time.perf_counter()


def crash_loop(depth):
    class R(Robot):
        topology = _chain(depth)

    GO.clear()
    FIRST.clear()
    ctl = SafetyController(install_shutdown_hooks=False)
    robot = R.start(safety_controller=ctl)
    try:
        sub = robot.subscribe(("state_machine",))
        safety.arm(robot)
        GO.set()
        end = _until(sub, "error")
        return end - FIRST[0]
    finally:
        GO.clear()
        robot.stop()
        ctl.shutdown()


def guardian_fault(sig, fifo):
    class R(Robot):
        settings = Settings(guardian=True)
        topology = Link("base", Joint("j", Actuator("servo", fparts.Servo, fifo=fifo)))

    ctl = SafetyController(install_shutdown_hooks=False)
    robot = R.start(safety_controller=ctl)
    old = robot._guardian.guardian_pid
    try:
        sub = robot.subscribe(("state_machine",))
        safety.arm(robot)
        t0 = time.perf_counter()
        os.kill(old, sig)
        return _until(sub, "disarmed") - t0
    finally:
        robot.stop()
        ctl.shutdown()
        try:
            os.kill(old, signal.SIGKILL)
        except ProcessLookupError:
            pass


def idle_clients_disarm():
    class R(Robot):
        topology = Link("base", Joint("j", Actuator("servo", Looping)))

    ctl = SafetyController(install_shutdown_hooks=False)
    robot = R.start(safety_controller=ctl)
    idle = []
    try:
        safety.arm(robot)
        path = Path(operator.server_socket())
        for _ in range(70):
            c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            c.connect(str(path))
            idle.append(c)
        t0 = time.perf_counter()
        resp = operator.request(path, {"op": "disarm", "robot": robot.name})
        assert resp["ok"], resp
        return time.perf_counter() - t0
    finally:
        for c in idle:
            c.close()
        robot.stop()
        ctl.shutdown()


def _drain(fd):
    try:
        while os.read(fd, 1 << 16):
            pass
    except BlockingIOError:
        pass


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--trials", type=int, default=5)
    args = p.parse_args()
    logging.disable(logging.CRITICAL)
    os.environ.setdefault("BEAMBOTS_RUNTIME_DIR", tempfile.mkdtemp(prefix="bb-bench-"))
    os.chmod(os.environ["BEAMBOTS_RUNTIME_DIR"], 0o700)
    fifo = os.path.join(tempfile.mkdtemp(), "cb.fifo")
    os.mkfifo(fifo)
    keep = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
    cases = [(f"crash loop, depth {d}", lambda d=d: crash_loop(d)) for d in (1, 2, 3, 4)]
    cases += [("guardian SIGKILL -> disarmed", lambda: guardian_fault(signal.SIGKILL, fifo)),
              ("guardian SIGSTOP -> disarmed", lambda: guardian_fault(signal.SIGSTOP, fifo)),
              ("operator disarm, 70 idle clients", idle_clients_disarm)]
    for name, fn in cases:
        xs = sorted(fn() for _ in range(args.trials))
        _drain(keep)
        print(f"{name:36s} median {statistics.median(xs) * 1000:8.1f} ms   worst {xs[-1] * 1000:8.1f} ms")


if __name__ == "__main__":
    main()
