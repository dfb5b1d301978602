"""A hung guardian must not hold a disarm: first callback after ``safety.disarm(robot)``.

A script, not a test: prints figures, asserts nothing. Per trial: a routed robot (the
README's style: flagged ``Arm``/``Disarm`` commands, ``Settings(guardian=True)``, the
default 5 s ``disarm_timeout``) is started and armed, its spawned guardian is
SIGSTOPped, and ``safety.disarm(robot)`` is called. The figure is the time from the
call to the first disarm callback's own CLOCK_MONOTONIC stamp (written to a FIFO).
Each trial also checks that exactly one runner ran the callbacks: one stamp, from
this process, and the stopped guardian gone (SIGKILLed and reaped) before it ran.
Half the trials run with four CPU-bound threads in the robot process.

Goal: first callback <= 100 ms after the call (the acknowledgement deadline,
``beambots.guardian._client.ACK_SECONDS``, plus the kill and the in-process start).

``--shared``: the same with a shared guardian (``python -m beambots.guardian --socket``,
reached with ``GuardianClient.connect`` on a ``SafetyController``, the API a shared
guardian is used through), which the robot cannot kill: past the deadline it takes
the request's claim and runs the callbacks in-process. Each trial checks one runner:
every stamp from this process, and none from the guardian after it is let go.

Usage: nice .venv/bin/python bench/bench_guardian_hung.py [--trials 20] [--shared]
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

HERE = Path(__file__).resolve().parent
N_CALLBACKS = 10


def _stamp(opts):
    fd = os.open(opts["fifo"], os.O_WRONLY | os.O_NONBLOCK)
    try:
        os.write(fd, f"{time.monotonic():.6f} {os.getpid()} {_alive(opts['gpid'])}\n".encode())
    finally:
        os.close(fd)


def _alive(gpid_file: str) -> int:
    try:
        with open(gpid_file) as f, open(f"/proc/{int(f.read())}/stat", "rb") as st:
            return int(st.read().rsplit(b")", 1)[1].split()[0] not in (b"Z", b"X"))
    except (OSError, ValueError, IndexError):
        return 0


def _robot_class(journal: str, fifo: str, gpid: str) -> type:
    from beambots import Actuator, Command, Joint, Link, Robot, Settings
    from beambots.commands import Arm, Disarm

    class StampServo(Actuator):
        def start(self, ctx):
            ctx.register_disarm({"fifo": ctx.options["fifo"], "gpid": ctx.options["gpid"]})

        disarm = staticmethod(_stamp)

    joints = [Joint(f"j{i}", Actuator(f"s{i}", StampServo, fifo=fifo, gpid=gpid)) for i in range(N_CALLBACKS)]

    class HungGuardianArm(Robot):
        settings = Settings(guardian=True, journal=journal, guardian_window=5.0)
        topology = Link("base", *joints)
        commands = [Command("arm", handler=Arm, arm=True, allowed_states=["disarmed"]),
                    Command("disarm", handler=Disarm, disarm=True, allowed_states=["idle"])]

    return HungGuardianArm


def _burn(stop: threading.Event) -> None:
    x = 0
    while not stop.is_set():
        x = (x * 31 + 7) % 1000003


def _lines(fd: int, n: int, timeout: float) -> list[str]:
    buf = b""
    deadline = time.monotonic() + timeout
    while buf.count(b"\n") < n and time.monotonic() < deadline:
        r, _, _ = select.select([fd], [], [], max(0.0, deadline - time.monotonic()))
        if r:
            buf += os.read(fd, 65536)
    return [x for x in buf.decode().split("\n") if x]


def pct(xs: list[float], p: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(round(p / 100 * (len(s) - 1))))]


def trial(tmp: Path, i: int, load: int) -> tuple[float, bool]:
    from beambots import safety

    fifo = tmp / f"stamps-{i}.fifo"
    os.mkfifo(fifo)
    r_fd = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
    w_fd = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)  # keeps the FIFO open between writers
    gpid_file = tmp / f"gpid-{i}"
    robot = _robot_class(str(tmp / f"journal-{i}.db"), str(fifo), str(gpid_file)).start()
    stop = threading.Event()
    burners = [threading.Thread(target=_burn, args=(stop,), daemon=True) for _ in range(load)]
    try:
        gpid = robot._guardian.guardian_pid
        gpid_file.write_text(str(gpid))
        safety.arm(robot)
        for t in burners:
            t.start()
        os.kill(gpid, signal.SIGSTOP)
        os.waitid(os.P_PID, gpid, os.WSTOPPED | os.WNOWAIT)  # every thread of it stopped
        t0 = time.monotonic()
        try:
            safety.disarm(robot)
        except Exception as exc:  # noqa: BLE001 - reported as a failed trial, with its reason
            print(f"trial {i}: safety.disarm raised {type(exc).__name__}: {exc}", flush=True)
        stop.set()
        lines = _lines(r_fd, N_CALLBACKS, 30.0)
        first = min(float(x.split()[0]) for x in lines) if lines else float("nan")
        one_runner = (len(lines) == N_CALLBACKS and all(int(x.split()[1]) == os.getpid() for x in lines)
                      and all(x.split()[2] == "0" for x in lines))
    finally:
        stop.set()
        for t in burners:
            if t.is_alive():
                t.join()
        robot.stop()
    extra = _lines(r_fd, 1, 0.2)  # a second runner would stamp again
    os.close(r_fd)
    os.close(w_fd)
    return first - t0, one_runner and not extra


def trial_shared(tmp: Path, i: int, load: int) -> tuple[float, bool]:
    from beambots.guardian import GuardianClient
    from beambots.safety import SafetyController

    fifo = tmp / f"stamps-{i}.fifo"
    os.mkfifo(fifo)
    r_fd = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
    w_fd = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)  # keeps the FIFO open between writers
    rundir = tmp / f"run-{i}"
    rundir.mkdir(mode=0o700)
    sock = rundir / "guardian.sock"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))  # it imports the callbacks by reference
    guardian = subprocess.Popen([sys.executable, "-m", "beambots.guardian", "--socket", str(sock), "--window", "30"],
                                stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env)
    assert guardian.stdout is not None
    ready = guardian.stdout.readline().decode().strip()
    if ready != f"ready {guardian.pid}":
        raise RuntimeError(f"the shared guardian did not start: {ready!r}")
    gpid_file = tmp / f"gpid-{i}"
    gpid_file.write_text(str(guardian.pid))
    ctl = SafetyController(install_shutdown_hooks=False)
    g = GuardianClient.connect(str(sock), robot="shared", window=5.0)
    stop = threading.Event()
    burners = [threading.Thread(target=_burn, args=(stop,), daemon=True) for _ in range(load)]
    try:
        ctl.add_robot("shared", runner=g.runner, state_sync=g.journal_proxy,
                      registration_validator=g.validate_registration)
        g.attach(ctl, "shared")
        for k in range(N_CALLBACKS):
            ctl.register("shared", ("base", f"s{k}"), _stamp, {"fifo": str(fifo), "gpid": str(gpid_file)})
        ctl.arm("shared")
        for t in burners:
            t.start()
        os.kill(guardian.pid, signal.SIGSTOP)
        os.waitid(os.P_PID, guardian.pid, os.WSTOPPED | os.WNOWAIT)  # every thread of it stopped
        t0 = time.monotonic()
        try:
            ctl.disarm("shared")
        except Exception as exc:  # noqa: BLE001 - reported as a failed trial, with its reason
            print(f"trial {i}: disarm raised {type(exc).__name__}: {exc}", flush=True)
        stop.set()
        lines = _lines(r_fd, N_CALLBACKS, 30.0)
        first = min(float(x.split()[0]) for x in lines) if lines else float("nan")
        one_runner = len(lines) == N_CALLBACKS and all(int(x.split()[1]) == os.getpid() for x in lines)
    finally:
        stop.set()
        for t in burners:
            if t.is_alive():
                t.join()
        os.kill(guardian.pid, signal.SIGCONT)  # it wakes with the request the robot took back
        ctl.shutdown()
        g.close()
        guardian.terminate()
        guardian.wait(30)
    extra = _lines(r_fd, 1, 0.2)  # a second runner (the woken guardian) would stamp again
    os.close(r_fd)
    os.close(w_fd)
    return first - t0, one_runner and not extra


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--shared", action="store_true", help="a shared guardian (GuardianClient.connect)")
    args = ap.parse_args()
    import logging

    logging.disable(logging.CRITICAL)  # the loss is logged CRITICAL every trial by design
    results: dict[int, list[float]] = {0: [], 4: []}
    single = 0
    run = trial_shared if args.shared else trial
    with tempfile.TemporaryDirectory() as d:
        for i in range(args.trials):
            load = 4 if i % 2 else 0
            dt, ok = run(Path(d), i, load)
            results[load].append(dt)
            single += ok
    kind = "shared guardian, controller" if args.shared else "guardian, routed"
    print(f"load average {os.getloadavg()[0]:.2f}; {args.trials} trials; one runner in {single}/{args.trials}")
    for load, xs in results.items():
        ms = [x * 1000 for x in xs if x == x]  # NaN: no callback ran (reported above)
        print(f"hung {kind}, {load} CPU-bound threads: n={len(ms)} first callback p50 {pct(ms, 50):.1f} ms"
              f"  p95 {pct(ms, 95):.1f} ms  max {max(ms):.1f} ms  (goal <= 100 ms)")


if __name__ == "__main__":
    # Run as the importable module, so the guardian can import the callbacks by reference.
    sys.path.insert(0, str(HERE))
    import bench_guardian_hung

    bench_guardian_hung.main()
