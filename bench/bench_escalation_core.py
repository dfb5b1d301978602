"""Escalation latency of the supervision core (a script, not a test).

Measures the time from a worker's final raise (the crash that exhausts its supervisor's
restart budget) to that supervisor's monitor callback being entered, p50/p99 over
``--trials`` trials, for two shapes:

- ``flat``: one supervisor (budget 0) with the crashing worker and two idle siblings,
  which must be stopped (reverse order) before the monitor is told;
- ``nested``: topology (budget 0) -> joint supervisor (budget 0) -> crashing worker, with
  an idle sibling subtree: the joint fails to the topology supervisor, which fails to
  its monitor (the path the safety controller watches).

Run: ``.venv/bin/python bench/bench_escalation_core.py [--trials 200]``.
The robot-level figure (failure -> first disarm callback -> ``error``) is built on top.
"""

from __future__ import annotations

import argparse
import logging
import statistics
import threading
import time

from beambots.supervision import ChildSpec, Supervisor, supervision_threads


class Idle:
    def start(self, ctx):
        pass


class CrashOnCue:
    """Crashes when the bench sets its cue, stamping the moment of the final raise."""

    def __init__(self, cue: threading.Event, stamp: list[int]) -> None:
        self.cue, self.stamp = cue, stamp

    def start(self, ctx):
        pass

    def run(self, ctx):
        self.cue.wait()
        self.stamp.append(time.perf_counter_ns())
        raise RuntimeError("unrecoverable fault")


def flat(cue, stamp):
    return Supervisor("topology", [
        ChildSpec("a", Idle), ChildSpec("bad", lambda: CrashOnCue(cue, stamp)),
        ChildSpec("b", Idle)], max_restarts=0)


def nested(cue, stamp):
    def joint(name, worker):
        return ChildSpec(name, lambda: Supervisor(name, [ChildSpec("servo", worker)],
                                                  max_restarts=0), shutdown_timeout=None)
    return Supervisor("topology", [
        joint("shoulder", Idle), joint("elbow", lambda: CrashOnCue(cue, stamp))],
        max_restarts=0)


def trial(build) -> float:
    cue, stamp, entered = threading.Event(), [], []
    told = threading.Event()

    def monitor(info):
        entered.append(time.perf_counter_ns())
        told.set()

    sup = build(cue, stamp)
    sup.monitor(monitor)
    sup.start()
    cue.set()
    if not told.wait(10.0) or not sup.join(10.0):
        raise SystemExit("supervisor did not escalate within 10 s")
    return (entered[0] - stamp[0]) / 1e6


def report(name: str, samples: list[float]) -> None:
    samples = sorted(samples)
    p50 = statistics.median(samples)
    p99 = samples[min(len(samples) - 1, int(round(0.99 * len(samples))) - 1)]
    print(f"{name:7s} n={len(samples)}  p50={p50:.3f} ms  p99={p99:.3f} ms  "
          f"max={samples[-1]:.3f} ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=200)
    args = parser.parse_args()
    # The crash tracebacks are logged after the monitors are told, so they are off the
    # measured path; silenced here only to keep the output readable.
    logging.getLogger("beambots.supervision").setLevel(logging.CRITICAL)
    print("final raise -> monitor callback entered "
          f"(switch interval {__import__('sys').getswitchinterval() * 1e3:.1f} ms)")
    for name, build in (("flat", flat), ("nested", nested)):
        trial(build)  # warm-up
        report(name, [trial(build) for _ in range(args.trials)])
    assert supervision_threads() == [], "bench left supervision threads behind"


if __name__ == "__main__":
    main()
