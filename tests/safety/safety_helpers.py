"""Helpers of the safety runtime tests: real controllers, real threads."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from beambots.errors import SafetyError
from beambots.safety import SafetyController, SafetyState

SPEC_PATH = Path(__file__).resolve().parents[2] / "spec" / "safety.toml"


class Blocker:
    """A disarm callback that signals it started and blocks until released.

    Only its first call blocks (later calls, e.g. from a topology_down that overtakes
    the blocked disarm, return at once) unless ``every_call`` is set.
    """

    def __init__(self, *, every_call: bool = False) -> None:
        self.started = threading.Event()
        self.release = threading.Event()
        self.calls = 0
        self.every_call = every_call
        self._lock = threading.Lock()

    def __call__(self, opts: object) -> None:
        with self._lock:
            self.calls += 1
            first = self.calls == 1
        if first or self.every_call:
            self.started.set()
            self.release.wait()


class Disarming:
    """Puts a robot in ``disarming`` for real: a disarm running on another thread,
    held by a :class:`Blocker` callback. ``finish()`` releases it and joins."""

    def __init__(self, ctl: SafetyController, robot: str, path: tuple[str, ...] = ("blocker",)):
        self.ctl = ctl
        self.robot = robot
        self.blocker = Blocker()
        self.error: BaseException | None = None
        self.report = None
        ctl.register(robot, path, self.blocker)
        if ctl.state(robot) is not SafetyState.ARMED:
            ctl.arm(robot)
        self.thread = threading.Thread(target=self._run, name="test-disarm")
        self.thread.start()
        assert self.blocker.started.wait(30), "disarm callback never started"

    def _run(self) -> None:
        try:
            self.report = self.ctl.disarm(self.robot, timeout=60.0)
        except BaseException as exc:  # the test inspects it
            self.error = exc

    def finish(self) -> None:
        self.blocker.release.set()
        self.thread.join(60)
        assert not self.thread.is_alive()


def put_in(ctl: SafetyController, robot: str, state: str, disarmings: list[Disarming]) -> None:
    """Reach ``state`` through real transitions only."""
    if state == "disarmed":
        return
    if state == "armed":
        ctl.arm(robot)
    elif state == "disarming":
        disarmings.append(Disarming(ctl, robot))
    elif state == "error":
        ctl.arm(robot)
        ctl.escalate(robot, reason="test puts the robot in error")
    else:
        raise ValueError(state)
    assert ctl.state(robot) == state


def expect_code(code: str, fn, *args, **kwargs) -> SafetyError:
    with pytest.raises(SafetyError) as info:
        fn(*args, **kwargs)
    assert info.value.code == code, info.value
    return info.value
