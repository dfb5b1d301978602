"""Benchmark (not a test): topology failure → first disarm callback, and → ``error``.

A robot whose topology budget is spent by one crash (every budget 0) is armed; a
component raises; we time, on ``time.monotonic``:

- crash → the first disarm callback starting (``first callback``),
- crash → the robot reaching ``error`` (the Transition message's own timestamp).

p50 / p99 over 200 trials (goal: p99 under 2 ms on an idle machine).
Run: ``.venv/bin/python bench/bench_escalation.py [TRIALS]``.
"""

from __future__ import annotations

import logging
import statistics
import sys
import threading
import time

from beambots import Actuator, Joint, Link, Robot, SafetyController, Settings, safety

TRIGGER = threading.Event()
STAMPS: dict[str, float] = {}


class Doomed(Actuator):
    def start(self, ctx):
        ctx.register_disarm({"name": "doomed"})

    def run(self, ctx):
        TRIGGER.wait()
        STAMPS["crash"] = time.monotonic()
        raise RuntimeError("persistent fault")

    @staticmethod
    def disarm(opts):
        STAMPS.setdefault("callback", time.monotonic())


class Steady(Actuator):
    def start(self, ctx):
        ctx.register_disarm({"name": "steady"})

    @staticmethod
    def disarm(opts):
        STAMPS.setdefault("callback", time.monotonic())


class Bench(Robot):
    settings = Settings(topology_max_restarts=0, topology_max_seconds=60.0)
    topology = Link("base", Joint("shoulder", Actuator("servo", Steady)),
                    Joint("elbow", Actuator("servo", Doomed)))


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(q / 100 * (len(xs) - 1))))]


def main(trials: int = 200) -> None:
    logging.disable(logging.CRITICAL)  # expected crash logs would dominate the timings
    ctl = SafetyController(install_shutdown_hooks=False)
    to_cb: list[float] = []
    to_err: list[float] = []
    for _ in range(trials):
        TRIGGER.clear()
        STAMPS.clear()
        r = Bench.start(safety_controller=ctl)
        sub = r.subscribe(("state_machine",))
        safety.arm(r)
        sub.get(timeout=5)
        TRIGGER.set()
        while True:
            m = sub.get(timeout=10)
            if m is None:
                raise SystemExit("robot never reached error")
            if m.payload.to_state == "error":
                break
        to_cb.append((STAMPS["callback"] - STAMPS["crash"]) * 1e3)
        to_err.append((m.monotonic - STAMPS["crash"]) * 1e3)
        safety.force_disarm(r)
        r.stop()
    print(f"topology failure latency over {trials} trials (ms; crash raise → ...)")
    print(f"{'':24}{'p50':>8}{'p99':>8}{'max':>8}")
    for label, xs in (("first disarm callback", to_cb), ("robot in error", to_err)):
        print(f"{label:24}{statistics.median(xs):8.3f}{pct(xs, 99):8.3f}{max(xs):8.3f}")
    print(f"goal: p99 < 2 ms → {'met' if pct(to_err, 99) < 2.0 else 'NOT met'} "
          f"(error p99 {pct(to_err, 99):.3f} ms)")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 200)
