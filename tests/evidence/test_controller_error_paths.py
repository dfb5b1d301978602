"""The safety controller's error paths, driven through its public seams.

Faults are injected where a robot builder or the robot layer plugs in: a runner that
raises, a router whose hooks raise, a journal that raises, a signal handler that
interrupts the very thread running a disarm. Every test checks where the robot ends
up: a safe state, or error, never "armed" after a fault.
"""

from __future__ import annotations

import logging
import os
import signal
import threading

import pytest
from evidence_helpers import PROBE, WAIT, Call, Gated

from beambots import safety
from beambots.errors import DisarmFailed, RegistrationError, SafetyError
from beambots.pubsub import HardwareError
from beambots.safety import Blocker, DisarmReport, Entry, SafetyController, SafetyState, ThreadExecutor

DISARMED, ARMED, DISARMING, ERROR = (SafetyState.DISARMED, SafetyState.ARMED,
                                     SafetyState.DISARMING, SafetyState.ERROR)


class RaisingRunner:
    """A Runner whose run() raises: the guardian link broke mid-disarm, say."""

    def run(self, robot: str, entries: tuple[Entry, ...], timeout: float) -> DisarmReport:
        raise ConnectionResetError("runner lost")


def test_shutdown_goes_on_to_the_next_robot_when_one_robots_disarm_raises(ctl, caplog):
    ctl.add_robot("a", runner=RaisingRunner())
    ctl.add_robot("b")
    b_disarmed = threading.Event()
    ctl.register("a", ("servo",), lambda opts: None)
    ctl.register("b", ("servo",), lambda opts: b_disarmed.set())
    ctl.arm("a")
    ctl.arm("b")
    with caplog.at_level(logging.CRITICAL, logger="beambots.safety"):
        ctl.shutdown()
    assert b_disarmed.is_set() and ctl.state("b") is DISARMED
    # a's callbacks were never confirmed: the spec's failed outcome, error
    assert ctl.state("a") is ERROR
    assert "robot 'a': shutdown disarm failed" in caplog.text


class HookRaises:
    """Robot hooks whose cancel_commands raises (a broken command layer)."""

    def __init__(self) -> None:
        self.cancels = 0

    def cancel_commands(self) -> None:
        self.cancels += 1
        raise RuntimeError("command table corrupted")

    def prearm_blockers(self) -> list[str]:
        return []


@pytest.mark.parametrize("request_", ["disarm", "topology_down", "escalate"])
def test_a_raising_cancel_commands_hook_never_stops_leaving_armed(ctl, caplog, request_):
    router = HookRaises()
    ctl.add_robot("r", hooks=router)
    ran = threading.Event()
    ctl.register("r", ("servo",), lambda opts: ran.set())
    ctl.arm("r")
    with caplog.at_level(logging.ERROR, logger="beambots.safety"):
        getattr(ctl, request_)("r")
    assert router.cancels == 1
    assert ctl.state("r") is (DISARMED if request_ == "disarm" else ERROR)
    assert ran.is_set() == (request_ != "escalate")  # escalate runs no callbacks (spec)
    assert "cancelling running commands failed" in caplog.text
    assert not ctl.leaving_armed("r")


class RaisingJournal:
    """A recorder that works until ``failing`` is set (a disk that fills up while armed)."""

    def __init__(self) -> None:
        self.calls = 0
        self.failing = False

    def record(self, kind: str, robot: str, /, **fields: object) -> None:
        if self.failing:
            self.calls += 1
            raise OSError("disk full")

    def record_durably(self, kind: str, robot: str, /, **fields: object) -> None:
        self.record(kind, robot, **fields)


def test_a_journal_that_raises_never_stops_a_disarm(ctl, caplog):
    journal = RaisingJournal()
    ctl.add_robot("r", recorder=journal)
    ran = threading.Event()
    ctl.register("r", ("servo",), lambda opts: ran.set())
    ctl.arm("r")
    journal.failing = True
    with caplog.at_level(logging.ERROR, logger="beambots.safety"):
        report = ctl.disarm("r")
    assert report is not None and report.ok and ran.is_set()
    assert ctl.state("r") is DISARMED
    assert journal.calls >= 2  # the transitions and the disarm run: each attempted
    assert "journal failed to record" in caplog.text


def test_a_journal_that_raises_never_stops_topology_down_reaching_error(ctl):
    journal = RaisingJournal()
    ctl.add_robot("r", recorder=journal)
    ran = threading.Event()
    ctl.register("r", ("servo",), lambda opts: ran.set())
    ctl.arm("r")
    journal.failing = True
    report = ctl.topology_down("r", "simulated")
    assert report is not None and ran.is_set()
    assert ctl.state("r") is ERROR


# --------------------------------------------- a signal on the disarming thread
@pytest.fixture
def sigusr1_shutdown(ctl):
    """SIGUSR1 runs ``ctl.shutdown("signal")`` on the main thread, as the real hook does."""
    assert threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGUSR1, lambda signum, frame: ctl.shutdown("signal"))
    yield
    signal.signal(signal.SIGUSR1, old)


class SignalsOnce:
    """A callback that raises SIGUSR1 at the process on its first call, then waits for
    the handler (which runs on the main thread) to have run the callbacks again."""

    def __init__(self) -> None:
        self.calls = 0
        self.again = threading.Event()
        self.lock = threading.Lock()

    def __call__(self, opts: object) -> None:
        with self.lock:
            self.calls += 1
            first = self.calls == 1
        if first:
            os.kill(os.getpid(), signal.SIGUSR1)
            assert self.again.wait(WAIT), "the signal handler never ran the callbacks again"
        else:
            self.again.set()


def test_a_signal_during_a_disarm_on_the_same_thread_runs_the_callbacks_again(ctl, sigusr1_shutdown, caplog):
    ctl.add_robot("r", disarm_timeout=WAIT)
    cb = SignalsOnce()
    ctl.register("r", ("servo",), cb)
    ctl.arm("r")
    with caplog.at_level(logging.CRITICAL, logger="beambots.safety"):
        report = ctl.disarm("r")  # the main thread waits here: the handler interrupts it
    assert cb.calls == 2
    assert report.ok and ctl.state("r") is DISARMED
    assert "shutdown interrupted its own disarm" in caplog.text


def test_a_signal_while_the_same_thread_holds_the_write_lock_runs_the_callbacks_again(ctl, sigusr1_shutdown):
    ctl.add_robot("r", disarm_timeout=WAIT)
    cb = SignalsOnce()
    ctl.register("r", ("servo",), cb)
    ctl.arm("r")
    report = ctl.topology_down("r", "simulated")  # callbacks under the write lock
    assert cb.calls == 2 and report is not None
    assert ctl.state("r") is ERROR


# -------------------------------------------------------------- races by design
def test_shutdown_racing_a_topology_down_leaves_the_robot_in_error(ctl, caplog):
    """topology_down holds the write lock with the robot still reading ``armed``;
    shutdown's own disarm queues behind it and is then refused (already in error)."""
    ctl.add_robot("r", disarm_timeout=WAIT)
    cb = Gated(1)
    ctl.register("r", ("servo",), cb)
    ctl.arm("r")
    down = Call(ctl.topology_down, "r", "simulated")
    cb.wait_started(0)
    assert ctl.state("r") is ARMED and ctl.leaving_armed("r")
    with caplog.at_level(logging.INFO, logger="beambots.safety"):
        stop = Call(ctl.shutdown)
        stop.thread.join(PROBE)  # lets shutdown reach the lock before the release
        cb.release[0].set()
        down.join()
        stop.join()
    assert ctl.state("r") is ERROR
    assert cb.calls == 1  # shutdown did not run the callbacks a second time


def test_stop_robot_of_a_robot_in_error_runs_nothing_and_forgets_it(ctl):
    ctl.add_robot("r")
    calls = []
    ctl.register("r", ("servo",), calls.append)
    ctl.arm("r")
    ctl.escalate("r")
    assert ctl.stop_robot("r") is None
    assert calls == [] and ctl.robots() == []


def test_a_disarm_interrupted_before_its_report_counts_as_failed(ctl, caplog):
    """The runner raised while the robot was disarming: no report, so callbacks_failed."""
    ctl.add_robot("r", runner=RaisingRunner())
    ctl.arm("r")
    with caplog.at_level(logging.CRITICAL, logger="beambots.safety"), \
            pytest.raises(ConnectionResetError, match="runner lost"):
        ctl.disarm("r")
    assert ctl.state("r") is ERROR
    assert "treating as failed" in caplog.text


def test_the_executor_keeps_serving_after_a_hung_callback(ctl):
    """A hung callback never blocks a later disarm (design: each with its own timeout)."""
    ex = ThreadExecutor()
    ctl.add_robot("r", runner=ex, disarm_timeout=0.2)
    hang = threading.Event()
    ctl.register("r", ("hung",), lambda opts: hang.wait(WAIT))
    ctl.arm("r")
    with pytest.raises(DisarmFailed) as ei:
        ctl.disarm("r")
    assert [(p, k) for p, k, _ in ei.value.failures] == [(("hung",), "timeout")]
    assert ctl.state("r") is ERROR
    hang.set()
    ctl.unregister("r", ("hung",))
    ctl.force_disarm("r", operator="tester", reason="hung callback released")
    ctl.arm("r")
    assert ctl.disarm("r").ok


# ------------------------------------------------------- gates and bad input
class RaisingGate:
    def arm_blockers(self) -> list[Blocker]:
        raise OSError("guardian socket unreadable")


class ClosedGate:
    def __init__(self) -> None:
        self.closed = True

    def arm_blockers(self) -> list[Blocker]:
        return [Blocker("guardian_unavailable", "guardian down")] if self.closed else []


def test_an_arm_gate_that_raises_refuses_the_arm(ctl):
    ctl.add_robot("r")
    ctl.add_arm_gate("r", RaisingGate())
    (reason,) = ctl.arm_blockers("r")
    assert "OSError" in reason and "guardian socket unreadable" in reason
    with pytest.raises(SafetyError) as ei:
        ctl.arm("r")
    assert ei.value.code == "prearm_failed"
    assert ctl.state("r") is DISARMED


def test_the_first_gate_blocker_gives_the_code_and_a_removed_gate_no_longer_refuses(ctl):
    ctl.add_robot("r")
    gate = ClosedGate()
    ctl.add_arm_gate("r", gate)
    ctl.add_arm_gate("r", RaisingGate())
    with pytest.raises(SafetyError) as ei:
        ctl.arm("r")
    assert ei.value.code == "guardian_unavailable"
    assert ei.value.reason[0] == "guardian down" and len(ei.value.reason) == 2
    ctl.remove_arm_gate("r", gate)
    gate.closed = False
    with pytest.raises(SafetyError) as ei:
        ctl.arm("r")
    assert ei.value.code == "prearm_failed"  # the raising gate is still there


def test_a_blocker_names_a_code_the_spec_does_not_declare():
    with pytest.raises(ValueError, match=r"Blocker code 'no_such_code' is not a code of the spec"):
        Blocker("no_such_code", "x")
    with pytest.raises(TypeError, match="Blocker reason must be a str, got 42"):
        Blocker("prearm_failed", 42)  # type: ignore[arg-type]


def test_a_registration_validator_refuses_by_its_reason_and_none_clears_it(ctl):
    ctl.add_robot("r")

    def refuse(path, disarm, opts):
        raise ValueError("not importable")

    ctl.set_registration_validator("r", refuse)
    with pytest.raises(RegistrationError, match="not importable"):
        ctl.register("r", ("servo",), lambda opts: None)
    ctl.set_registration_validator("r", None)
    ctl.register("r", ("servo",), lambda opts: None)
    assert [e.path for e in ctl.registrations("r")] == [("servo",)]


class Named:
    """What ``beambots.safety``'s functions accept: a name and the controller it is on."""

    def __init__(self, name: str, controller: SafetyController) -> None:
        self.name, self.safety_controller = name, controller


def test_safety_report_error_publishes_a_hardware_error_and_changes_nothing(ctl):
    ctl.add_robot("r")
    ctl.arm("r")
    sub = ctl.pubsub("r").subscribe(("safety", "error"))
    safety.report_error(Named("r", ctl), ("base", "servo"), OSError("overcurrent"))
    msg = sub.get(timeout=WAIT)
    assert msg is not None and msg.path == ("safety", "error")
    assert isinstance(msg.payload, HardwareError) and msg.payload.path == ("base", "servo")
    assert isinstance(msg.payload.error, OSError) and str(msg.payload.error) == "overcurrent"
    assert ctl.state("r") is ARMED
    with pytest.raises(TypeError, match="report_error path must be a tuple of str"):
        ctl.report_error("r", "base/servo", "x")  # type: ignore[arg-type]


def test_a_private_executor_warms_with_its_first_robot_and_drains_with_its_last(ctl):
    ex = ThreadExecutor(warm=4)
    ctl.add_robot("a", runner=ex)
    assert ex.idle == 4  # parked workers: the first disarm needs no thread start
    ctl.add_robot("b", runner=ex)
    assert ex.idle == 4  # warmed once, not per robot
    ctl.register("a", ("servo",), lambda opts: None)
    ctl.arm("a")
    assert ctl.disarm("a").ok
    ctl.remove_robot("a")
    assert ex.idle >= 1  # b still uses it
    ctl.remove_robot("b")
    assert ex.idle == 0  # the last robot went: no worker outlives it


def test_controllers_on_the_real_clock_share_one_executor_and_an_injected_clock_gets_its_own():
    a = SafetyController(install_shutdown_hooks=False)
    b = SafetyController(install_shutdown_hooks=False)
    assert a.executor is b.executor  # one warm pool however many controllers a suite builds
    c = SafetyController(install_shutdown_hooks=False, clock=lambda: 1000.0)
    assert c.executor is not a.executor and isinstance(c.executor, ThreadExecutor)
