"""Disarm latency as users call it: from ``safety.disarm(robot)`` to the callbacks' own stamps.

A script, not a test: prints figures and the goals they are held to, asserts nothing.
Every figure starts at the call a user makes on a started robot and ends when the LAST
disarm callback has run (each callback writes its own CLOCK_MONOTONIC stamp, which is
system-wide on Linux, so stamps from the guardian process compare with the caller's
clock). The hardware is safe only then, so this is the figure that matters; the
executor-only and runner-only figures in bench_disarm.py / bench_guardian.py are
component figures.

Rows (all in one run, interleaved where two paths are compared):

1. ``safety.disarm(robot)`` on a robot with 10 actuators routed through the flagged
   built-in Disarm command (the README robot), in-process executor vs
   ``Settings(guardian=True)``, idle and with four CPU-bound threads in the robot
   process. Goal: guardian under load p99 <= 15 ms.
2. ``kill -9`` of an armed guardian robot process → every callback run by the guardian.
3. No-op fan-out through ``safety.disarm(robot)`` with N = 100 and 1000 registered
   callbacks (the call returns when every callback returned). Goals: N=100 <= 325 us
   (half of BEAM's median) and N=1000 <= 2.5 ms. Baseline in the same run: BEAM's
   ``Task.async_stream`` over N no-op functions (``max_concurrency: N``), the way the
   original system fans out, when ``elixir`` is installed (Debian: ``apt-get install
   elixir``); without it the row says so.

Usage: .venv/bin/python bench/bench_public_disarm.py [--trials 100] [--kills 30] [--fanout 300]
"""

from __future__ import annotations

import argparse
import importlib
import os
import select
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
N_ACTUATORS = 10

# Callbacks must be importable by reference in the guardian (a script's own functions live
# in __main__, which the guardian cannot import): the robot classes below are used through
# this file imported as the module ``bench_public_disarm``.
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

from beambots import Actuator, Command, Joint, Link, Robot, Settings, safety  # noqa: E402
from beambots.commands import Arm, Disarm  # noqa: E402


def _stamp(fifo: str) -> None:
    fd = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
    try:
        os.write(fd, f"{time.monotonic():.6f}\n".encode())
    finally:
        os.close(fd)


class StampServo(Actuator):
    """An actuator whose disarm writes its own monotonic stamp to the FIFO in its options."""

    def start(self, ctx: Any) -> None:
        ctx.register_disarm({"fifo": ctx.options["fifo"]})

    @staticmethod
    def disarm(opts: dict[str, Any]) -> None:
        _stamp(opts["fifo"])


def noop(opts: Any) -> None:
    """A no-op disarm callback (fan-out rows)."""


def robot_class(fifo: str, *, guardian: bool, n: int = N_ACTUATORS) -> type[Robot]:
    """The README robot shape: flagged Arm/Disarm commands, ``n`` actuators on joints."""
    joints = [Joint(f"j{i}", Actuator("servo", StampServo, fifo=fifo)) for i in range(n)]
    return type("BenchArm", (Robot,), {
        "__module__": __name__,
        "name": "bench_arm",
        "settings": Settings(guardian=guardian, guardian_window=5.0),
        "commands": [Command("arm", handler=Arm, allowed_states=["disarmed"]),
                     Command("disarm", handler=Disarm, allowed_states=["idle", "executing"])],
        "topology": Link("base", *joints),
    })


class FanoutRobot(Robot):
    """No flagged commands: ``safety.disarm`` goes straight to the controller."""

    name = "bench_fanout"
    topology = Link("base")


# ------------------------------------------------------------------------- figures
def pct(xs: list[float], p: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(round(p / 100 * (len(s) - 1))))]


def row(name: str, xs: list[float], unit: str = "ms") -> str:
    k = 1e3 if unit == "ms" else 1e6
    v = [x * k for x in xs]
    return (f"{name:<52} n={len(v):<4} p50 {pct(v, 50):9.3f} {unit}  p95 {pct(v, 95):9.3f} {unit}  "
            f"p99 {pct(v, 99):9.3f} {unit}  max {max(v):9.3f} {unit}")


def goal(label: str, value: float, limit: float, unit: str) -> str:
    verdict = "met" if value <= limit else f"NOT met ({value / limit:.2f}x the goal)"
    return f"  goal {label}: {value:.3f} {unit} <= {limit:g} {unit}: {verdict}"


# ------------------------------------------------------------------- stamp reader
class Stamps:
    """A FIFO the callbacks stamp into; kept open for writing so it never reports EOF."""

    def __init__(self, d: str) -> None:
        self.path = os.path.join(d, "stamps.fifo")
        os.mkfifo(self.path)
        self._r = os.open(self.path, os.O_RDONLY | os.O_NONBLOCK)
        self._w = os.open(self.path, os.O_WRONLY | os.O_NONBLOCK)
        self._buf = b""

    def take(self, n: int, timeout: float = 30.0) -> list[float]:
        deadline = time.monotonic() + timeout
        while self._buf.count(b"\n") < n:
            left = deadline - time.monotonic()
            if left <= 0:
                got = self._buf.count(b"\n")
                raise TimeoutError(f"only {got} of {n} callbacks stamped")
            if select.select([self._r], [], [], left)[0]:
                self._buf += os.read(self._r, 65536)
        lines = self._buf.split(b"\n")
        taken, rest = lines[:n], lines[n:]
        self._buf = b"\n".join(rest)
        return [float(x) for x in taken]

    def close(self) -> None:
        os.close(self._r)
        os.close(self._w)


def _burn(stop: threading.Event) -> None:
    x = 0
    while not stop.is_set():
        for _ in range(10000):
            x += 1


class Load:
    """Four CPU-bound threads in this (the robot's) process while the block runs."""

    def __init__(self, threads: int = 4) -> None:
        self.stop = threading.Event()
        self.threads = [threading.Thread(target=_burn, args=(self.stop,), daemon=True) for _ in range(threads)]

    def __enter__(self) -> Load:
        for t in self.threads:
            t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        for t in self.threads:
            t.join()


# ---------------------------------------------------------------------- 1. latency
def bench_latency(trials: int) -> dict[str, list[float]]:
    mod = importlib.import_module("bench_public_disarm")  # see the note at the imports
    d = tempfile.mkdtemp(prefix="bb-bench-")
    stamps = Stamps(d)
    robots: dict[str, Robot] = {}
    try:
        for label, guardian in (("in-process", False), ("guardian", True)):
            cls = mod.robot_class(stamps.path, guardian=guardian)
            robots[label] = cls.start(name=f"bench_{label.replace('-', '_')}")
        for _ in range(10):  # warm both paths (imports, pools, connections)
            for r in robots.values():
                safety.arm(r)
                safety.disarm(r)
                stamps.take(N_ACTUATORS)
        out: dict[str, list[float]] = {}
        for load in (False, True):
            ctx = Load() if load else None
            if ctx:
                ctx.__enter__()
            try:
                for i in range(trials):
                    items = list(robots.items())
                    for label, r in (items if i % 2 == 0 else items[::-1]):
                        safety.arm(r)
                        t0 = time.monotonic()
                        safety.disarm(r)
                        returned = time.monotonic()
                        last = max(stamps.take(N_ACTUATORS))
                        key = f"{label}, {'4 CPU-bound threads' if load else 'idle'}"
                        out.setdefault(f"{key}: last callback ran", []).append(last - t0)
                        out.setdefault(f"{key}: disarm() returned", []).append(returned - t0)
            finally:
                if ctx:
                    ctx.__exit__(None, None, None)
        return out
    finally:
        for r in robots.values():
            r.stop()
        stamps.close()
        shutil.rmtree(d, ignore_errors=True)


# ------------------------------------------------------------------------- 2. kill -9
KILL_ROBOT = r"""
import sys
sys.path.insert(0, {here!r})
import bench_public_disarm as b
from beambots import safety
robot = b.robot_class({fifo!r}, guardian=True).start(name="bench_kill")
safety.arm(robot)
print("ready", flush=True)
sys.stdin.read()
"""


def bench_kill(kills: int) -> list[float]:
    out: list[float] = []
    d = tempfile.mkdtemp(prefix="bb-bench-")
    stamps = Stamps(d)
    try:
        script = KILL_ROBOT.format(here=str(HERE), fifo=stamps.path)
        for _ in range(kills):
            p = subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                 stderr=subprocess.DEVNULL)  # the guardian's log of each kill
            assert p.stdout is not None and p.stdin is not None
            line = p.stdout.readline()
            assert line.startswith(b"ready"), line
            t0 = time.monotonic()
            os.kill(p.pid, signal.SIGKILL)
            out.append(max(stamps.take(N_ACTUATORS)) - t0)
            p.wait()
            p.stdin.close()
            p.stdout.close()
    finally:
        stamps.close()
        shutil.rmtree(d, ignore_errors=True)
    return out


# ------------------------------------------------------------------------ 3. fan-out
def bench_fanout(n: int, trials: int) -> list[float]:
    robot = FanoutRobot.start(name=f"bench_fanout_{n}")
    try:
        for i in range(n):
            safety.register(robot, ("bench", f"c{i}"), noop)
        for _ in range(20):
            safety.arm(robot)
            safety.disarm(robot)
        out = []
        for _ in range(trials):
            safety.arm(robot)
            t0 = time.perf_counter()
            safety.disarm(robot)
            out.append(time.perf_counter() - t0)
        return out
    finally:
        robot.stop()


BEAM_FANOUT = """
noop = fn _ -> :ok end
for n <- [100, 1000] do
  run = fn -> 1..n |> Task.async_stream(noop, max_concurrency: n, timeout: 5000) |> Stream.run() end
  for _ <- 1..20, do: run.()
  times = for _ <- 1..TRIALS do
    t0 = System.monotonic_time(:nanosecond)
    run.()
    System.monotonic_time(:nanosecond) - t0
  end
  sorted = Enum.sort(times)
  IO.puts("#{n} #{Enum.at(sorted, div(length(sorted), 2))}")
end
"""


def beam_fanout(trials: int) -> dict[int, float] | str:
    """BEAM's median no-op fan-out in seconds by N, or why there is none."""
    exe = shutil.which("elixir")
    if exe is None:
        return "elixir not installed (apt-get install elixir): no BEAM baseline in this run"
    res = subprocess.run([exe, "-e", BEAM_FANOUT.replace("TRIALS", str(trials))], capture_output=True,
                         text=True, timeout=600)
    if res.returncode != 0:
        return f"elixir failed: {res.stderr.strip()[-300:]}"
    out = {}
    for line in res.stdout.split("\n"):
        if line.strip():
            n, ns = line.split()
            out[int(n)] = int(ns) / 1e9
    return out


def _section(title: str) -> None:
    print(f"\n== {title}")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=100, help="latency trials per path and load (default 100)")
    ap.add_argument("--kills", type=int, default=30, help="kill -9 trials (default 30)")
    ap.add_argument("--fanout", type=int, default=300, help="fan-out trials per N (default 300)")
    args = ap.parse_args(argv)
    os.environ.setdefault("BEAMBOTS_OPERATOR", "off")  # no socket needed to measure

    _section(f"1. safety.disarm(robot), {N_ACTUATORS} actuators, routed through the flagged Disarm command")
    lat = bench_latency(args.trials)
    for name, xs in lat.items():
        print(row(name, xs))
    g = lat["guardian, 4 CPU-bound threads: last callback ran"]
    print(goal("guardian under load, p99", pct(g, 99) * 1e3, 15.0, "ms"))

    _section("2. kill -9 of an armed guardian robot → every callback run by the guardian")
    print(row("kill -9 → last callback ran", bench_kill(args.kills)))

    _section("3. no-op fan-out through safety.disarm(robot) (returns when every callback returned)")
    beam = beam_fanout(args.fanout)
    for n, limit_us in ((100, 325.0), (1000, 2500.0)):
        xs = bench_fanout(n, args.fanout)
        print(row(f"beambots N={n}", xs, unit="us"))
        med = statistics.median(xs) * 1e6
        if isinstance(beam, dict):
            print(f"  BEAM Task.async_stream N={n}: median {beam[n] * 1e6:.1f} us "
                  f"(beambots median is {med / (beam[n] * 1e6):.2f}x BEAM's)")
        print(goal(f"N={n} median", med, limit_us, "us"))
    if isinstance(beam, str):
        print(f"  BEAM baseline: {beam}")


if __name__ == "__main__":
    main()
