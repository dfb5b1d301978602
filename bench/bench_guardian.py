"""Guardian runner benchmarks (component figures). A script, not a test: prints figures, asserts nothing.

1. Disarm latency of 10 no-op callbacks with four CPU-bound threads in the robot
   process: the in-process ThreadExecutor vs the guardian runner, p50/p95/p99 over
   200 trials each, interleaved in one run. Goal: guardian p99 <= 10 ms.
2. ``kill -9`` of an armed robot process to every callback finished in the guardian:
   p50/p95/p99 over N trials (default 40). Goal: p99 <= 50 ms. Each callback writes
   its CLOCK_MONOTONIC (system-wide on Linux) to a FIFO; the kill time is taken just
   before ``os.kill``.

Usage: .venv/bin/python bench/bench_guardian.py [--trials 200] [--kills 40]
"""

from __future__ import annotations

import argparse
import os
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from beambots.guardian import GuardianClient
from beambots.safety import Entry, ThreadExecutor

HERE = Path(__file__).resolve().parent
N_CALLBACKS = 10


def noop(opts):
    """A no-op disarm callback (importable as ``bench_guardian:noop``)."""


def stamp(opts):
    """Writes this process's monotonic time to the FIFO in opts."""
    fd = os.open(opts["fifo"], os.O_WRONLY | os.O_NONBLOCK)
    try:
        os.write(fd, f"{time.monotonic():.6f}\n".encode())
    finally:
        os.close(fd)


def pct(xs: list[float], p: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(round(p / 100 * (len(s) - 1))))]


def fmt(name: str, xs: list[float]) -> str:
    ms = [x * 1000 for x in xs]
    return (f"{name:<30} n={len(ms):<4} p50 {pct(ms, 50):8.3f} ms  p95 {pct(ms, 95):8.3f} ms  "
            f"p99 {pct(ms, 99):8.3f} ms  max {max(ms):8.3f} ms")


def _burn(stop: threading.Event) -> None:
    x = 0
    while not stop.is_set():
        for _ in range(10000):
            x += 1


class _Stamps:
    """The FIFO ``stamp`` callbacks write to (read after each run)."""

    def __init__(self, d: str) -> None:
        self.path = os.path.join(d, "latency.fifo")
        os.mkfifo(self.path)
        self._r = os.open(self.path, os.O_RDONLY | os.O_NONBLOCK)
        self._w = os.open(self.path, os.O_WRONLY | os.O_NONBLOCK)

    def take(self, n: int) -> list[float]:
        buf = b""
        while buf.count(b"\n") < n:
            select.select([self._r], [], [], 30)
            buf += os.read(self._r, 65536)
        return [float(x) for x in buf.split()]

    def close(self) -> None:
        os.close(self._r)
        os.close(self._w)


def bench_latency(trials: int) -> dict[str, list[float]]:
    """Interleaved trials; returns figures by row name.

    ``report``: from ``runner.run()`` called to it returning in the robot process (the
    controller can apply the machine). ``safe``: from the call to the LAST callback
    finished (the hardware is safe), from callbacks that stamp CLOCK_MONOTONIC.
    """
    import importlib

    # Callbacks must be importable by reference in the guardian (a script's own
    # functions live in __main__, which it cannot import): use this file as a module.
    sys.path.insert(0, str(HERE))
    mod = importlib.import_module("bench_guardian")
    g = GuardianClient.spawn(robot="bench", window=5.0)
    d = tempfile.mkdtemp()
    stamps = _Stamps(d)
    try:
        noops = [Entry(("bench", f"c{i}"), mod.noop, {}) for i in range(N_CALLBACKS)]
        stampers = [Entry(("bench", f"s{i}"), mod.stamp, {"fifo": stamps.path}) for i in range(N_CALLBACKS)]
        for e in noops + stampers:
            g.validate_registration(e.path, e.disarm, e.opts)
        local = ThreadExecutor()
        local.warm_up()
        runners = {"in-process": local, "guardian": g.runner}
        for _ in range(20):  # warm both paths (imports, connections, pools)
            for runner in runners.values():
                runner.run("bench", noops, 5.0)
                runner.run("bench", stampers, 5.0)
                stamps.take(N_CALLBACKS)
        stop = threading.Event()
        burners = [threading.Thread(target=_burn, args=(stop,), daemon=True) for _ in range(4)]
        for t in burners:
            t.start()
        out: dict[str, list[float]] = {}
        try:
            for i in range(trials):
                order = list(runners.items()) if i % 2 == 0 else list(reversed(runners.items()))
                for name, runner in order:
                    t0 = time.perf_counter()
                    rep = runner.run("bench", noops, 5.0)
                    out.setdefault(f"{name} no-op: report", []).append(time.perf_counter() - t0)
                    assert rep.ok, rep.failures
                    m0 = time.monotonic()
                    t0 = time.perf_counter()
                    rep = runner.run("bench", stampers, 5.0)
                    out.setdefault(f"{name} stamp: report", []).append(time.perf_counter() - t0)
                    assert rep.ok, rep.failures
                    out.setdefault(f"{name} stamp: safe", []).append(max(stamps.take(N_CALLBACKS)) - m0)
        finally:
            stop.set()
            for t in burners:
                t.join()
        return out
    finally:
        stamps.close()
        g.close()


ROBOT = r"""
import os, sys
sys.path.insert(0, {here!r})
from beambots.guardian import GuardianClient
from beambots.safety import SafetyController
import bench_guardian
g = GuardianClient.spawn(robot="kill", window=5.0)
ctl = SafetyController(install_shutdown_hooks=False)
ctl.add_robot("kill", runner=g.runner, journal=g.journal_proxy, registration_validator=g.validate_registration)
g.attach(ctl, "kill")
for i in range({n}):
    ctl.register("kill", ("bench", "c%d" % i), bench_guardian.stamp, {{"fifo": {fifo!r}}})
ctl.arm("kill")
print("ready", g.guardian_pid, flush=True)
sys.stdin.read()
"""


def bench_kill(kills: int) -> list[float]:
    out: list[float] = []
    with tempfile.TemporaryDirectory() as d:
        fifo = os.path.join(d, "stamps")
        os.mkfifo(fifo)
        r = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
        w = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)  # keeps the FIFO from reporting EOF
        script = ROBOT.format(here=str(HERE), n=N_CALLBACKS, fifo=fifo)
        try:
            for _ in range(kills):
                p = subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.PIPE, stdout=subprocess.PIPE)
                line = p.stdout.readline().split()
                assert line and line[0] == b"ready", line
                gpid = int(line[1])
                t0 = time.monotonic()
                os.kill(p.pid, signal.SIGKILL)
                buf = b""
                deadline = time.monotonic() + 30
                while buf.count(b"\n") < N_CALLBACKS and time.monotonic() < deadline:
                    ready, _, _ = select.select([r], [], [], deadline - time.monotonic())
                    if ready:
                        buf += os.read(r, 65536)
                stamps = [float(x) for x in buf.split()]
                assert len(stamps) == N_CALLBACKS, f"only {len(stamps)} callbacks ran"
                out.append(max(stamps) - t0)
                p.wait()
                p.stdin.close()
                p.stdout.close()
                pfd = os.pidfd_open(gpid)
                select.select([pfd], [], [], 30)  # the guardian exits after its session
                os.close(pfd)
        finally:
            os.close(r)
            os.close(w)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--kills", type=int, default=40)
    args = ap.parse_args()
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} cpus, switch interval "
          f"{sys.getswitchinterval() * 1000:.0f} ms, {N_CALLBACKS} callbacks")
    rows = bench_latency(args.trials)
    print("disarm latency with 4 CPU-bound threads in the robot process (report = run() returned in the robot;")
    print("safe = last callback finished; stamp callbacks write a FIFO, no-op ones do nothing):")
    for name in sorted(rows):
        print("  " + fmt(name, rows[name]))
    for metric in ("no-op: report", "stamp: report", "stamp: safe"):
        a, b = rows[f"in-process {metric}"], rows[f"guardian {metric}"]
        print(f"  p99 in-process / guardian, {metric}: {pct(a, 99) / pct(b, 99):.1f}x")
    print("  (goal: guardian p99 <= 10 ms)")
    kills = bench_kill(args.kills)
    print("kill -9 of an armed robot to all callbacks finished in the guardian:")
    print("  " + fmt("kill -9 -> disarmed", kills) + "  (goal: p99 <= 50 ms)")


if __name__ == "__main__":
    main()
