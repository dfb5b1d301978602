"""Conformance: every (state, event) cell of spec/safety.toml, through the real runtime.

The expectations are read from the spec file itself (``load_spec``), the behaviour
from a running robot: a real ``Robot`` on a real ``SafetyController``, put into each
state for real (armed by an arm, disarming by a disarm whose callback is held, error
by an escalation), then sent the cell's event through the entry point the runtime
uses for it. For each cell the test checks what a caller and an observer see:

* the target (the first transition published, or none for a rejection/self-loop);
* the actions that happened, in order: disarm callbacks ran or not, running commands
  cancelled or not (the ``cancel_commands`` hook, and a real running command), the
  acknowledgement recorded or not;
* the code the caller got (the cell's rejection code, or none);
* command admission in the state (``admits_commands`` and ``command_reject``).

Any hand edit of the generated module (a target, an action, a code,
``ADMITS_COMMANDS``, ``COMMAND_REJECT``) makes the runtime disagree with the spec
file, and this test fails on that cell.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import pytest

from beambots import Command, CommandHandler, Robot, SafetyController, safety
from beambots.errors import CommandRejected, Failed, SafetyError
from beambots.journal import Journal
from beambots.pubsub import Transition
from beambots.spec import load_spec

SPEC = load_spec(Path(__file__).resolve().parents[2] / "spec" / "safety.toml")
CELLS = [(s, e) for s in SPEC.state_names for e in SPEC.event_names]


class Work(CommandHandler):
    """A command that runs until cancelled (so cancel_commands is observable)."""

    def run(self, goal, ctx):
        ctx.cancelled.wait(60)
        return "cancelled" if ctx.cancelled.is_set() else "finished"


class Conf(Robot):
    # allowed wherever the spec admits commands, so a command can be running there
    commands = [Command("work", handler=Work,
                        allowed_states=["idle", *(s.name for s in SPEC.states if s.admits_commands
                                                  and s.kind == "safe")])]

    def cancel_commands(self) -> None:
        self.log.append("cancel_commands")
        super().cancel_commands()


class Callback:
    """The robot's one disarm callback: logs each call; its first call may be held
    (to keep the robot disarming) and its outcome chosen."""

    def __init__(self, log: list[str]) -> None:
        self.log = log
        self.hold = False
        self.entered = threading.Event()
        self.release = threading.Event()
        self.fail_held = False
        self._lock = threading.Lock()

    def __call__(self, opts: Any) -> object:
        with self._lock:
            held, self.hold = self.hold, False
        if held:
            self.entered.set()
            assert self.release.wait(30)
            self.log.append("run_callbacks")
            return Failed("held callback told to fail") if self.fail_held else None
        self.log.append("run_callbacks")
        return None


class Cell:
    """One robot put into ``state`` for real, ready to receive an event."""

    def __init__(self, state: str) -> None:
        self.ctl = SafetyController(install_shutdown_hooks=False)
        self.robot = Conf.start(safety_controller=self.ctl)
        self.robot.log = []
        self.log: list[str] = self.robot.log
        self.cb = Callback(self.log)
        safety.register(self.robot, ("base", "brake"), self.cb)
        self.disarm_thread: threading.Thread | None = None
        self.disarm_out: dict[str, Any] = {}
        self.command = None
        self._reach(state)
        assert safety.state(self.robot) == state, f"could not put the robot in {state!r}"
        self.sub = self.robot.subscribe(("state_machine",))
        self.log.clear()

    def _reach(self, state: str) -> None:
        kind = SPEC.state(state).kind
        r = self.robot
        if kind == "safe":
            return
        safety.arm(r)
        if kind == "operational":
            return
        if kind == "transient":
            self.cb.hold = True

            def disarm() -> None:
                try:
                    self.disarm_out["report"] = safety.disarm(r, timeout=60)
                except SafetyError as exc:
                    self.disarm_out["error"] = exc

            self.disarm_thread = threading.Thread(target=disarm)
            self.disarm_thread.start()
            assert self.cb.entered.wait(30)
            return
        self.ctl.escalate(r.name, reason="conformance")

    def start_command(self) -> None:
        self.command = self.robot.execute("work")

    def deliver(self, event: str) -> SafetyError | None:
        """Send ``event`` through the runtime's entry point for it; the caller's error."""
        r, ctl = self.robot, self.ctl
        kind = SPEC.event(event).kind
        try:
            if event == "arm":
                safety.arm(r)
            elif event == "disarm":
                safety.disarm(r)
            elif event == "force_disarm":
                safety.force_disarm(r, operator="conformance", reason="cell test")
            elif kind == "outcome" and self.disarm_thread is not None:
                # The outcome of the run under way: let the held callback finish.
                self.cb.fail_held = event == "callbacks_failed"
                self.cb.release.set()
                self.disarm_thread.join(30)
                self.disarm_thread = None
            elif event == "topology_down":
                ctl.topology_down(r.name, "conformance")
            elif event == "robot_down":
                ctl.robot_down(r.name, "conformance")
            elif kind == "routing":
                ctl.fire_routing(r.name, event, reason="conformance")
            else:
                ctl.fire(r.name, event, cause="conformance")
        except SafetyError as exc:
            return exc
        return None

    def transitions(self) -> list[tuple[str, str]]:
        return [(m.payload.from_state.value, m.payload.to_state.value) for m in self.sub.drain()
                if isinstance(m.payload, Transition)]

    def close(self) -> None:
        self.cb.release.set()
        if self.disarm_thread is not None:
            self.disarm_thread.join(30)
        self.robot.stop()


@pytest.mark.parametrize(("state", "event"), CELLS, ids=[f"{s}-{e}" for s, e in CELLS])
def test_cell(state: str, event: str) -> None:
    outcome = SPEC.outcome(state, event)
    cell = Cell(state)
    try:
        running = SPEC.state(state).admits_commands
        if running:
            cell.start_command()
        acknowledged_before = cell.ctl.last_causes(cell.robot.name)["acknowledged"]
        error = cell.deliver(event)
        # What the event did, before the held run of a transient state is let go.
        moves = cell.transitions()
        log = list(cell.log)
        if cell.disarm_thread is not None:
            cell.cb.release.set()
            cell.disarm_thread.join(30)
        if outcome.reject is not None:
            assert error is not None and error.code == outcome.reject, (error, outcome.reject)
            assert moves == [] and log == []
            return
        if event == "callbacks_failed":
            assert isinstance(cell.disarm_out.get("error"), SafetyError)
            assert cell.disarm_out["error"].code == "disarm_failed"
        else:
            assert error is None, error
        if outcome.target == state:
            assert moves == [], moves  # a self-loop changes and publishes nothing
        else:
            assert moves and moves[0] == (state, outcome.target), moves
        # The actions that happened, in the order the cell lists them. (A held run's
        # callback finishing counts only for the outcome cells it belongs to.)
        seen = [a for a in log if a in ("cancel_commands", "run_callbacks")]
        if SPEC.state(state).kind == "transient" and SPEC.event(event).kind == "outcome":
            # the held run's own callback returned: that is what the outcome reports
            assert seen == ["run_callbacks"] and list(outcome.actions) == []
        else:
            wanted = [a for a in outcome.actions if a in ("cancel_commands", "run_callbacks")]
            assert seen == wanted, (seen, outcome.actions)
        if running:
            cancelled = cell.command.cancelled.is_set()
            assert cancelled == ("cancel_commands" in outcome.actions), cancelled
        ack = cell.ctl.last_causes(cell.robot.name)["acknowledged"] if cell.robot.name in cell.ctl.robots() \
            else None
        if "acknowledge" in outcome.actions:
            assert ack is not None and ack != acknowledged_before and ack["operator"] == "conformance"
        elif cell.robot.name in cell.ctl.robots():
            assert ack == acknowledged_before
    finally:
        cell.close()


@pytest.mark.parametrize("state", SPEC.state_names)
def test_admission(state: str) -> None:
    spec_state = SPEC.state(state)
    cell = Cell(state)
    try:
        if spec_state.admits_commands:
            handle = cell.robot.execute("work")
            handle.cancel()
            assert handle.result(30) == "cancelled"
        else:
            with pytest.raises(CommandRejected) as ei:
                cell.robot.execute("work")
            assert ei.value.code == spec_state.command_reject
    finally:
        cell.close()


@pytest.mark.parametrize("state", SPEC.state_names)
def test_start_states(state: str) -> None:
    ctl = SafetyController(install_shutdown_hooks=False)
    if SPEC.state(state).start:
        ctl.add_robot("r", initial_state=state)
        assert ctl.state("r") == state
    else:
        with pytest.raises(ValueError, match="cannot start in"):
            ctl.add_robot("r", initial_state=state)
        assert ctl.robots() == []


@pytest.mark.parametrize("state", SPEC.state_names)
def test_restart_rule(state: str, tmp_path: Path) -> None:
    # A journal whose last record for the robot is `state` (the process died there).
    path = tmp_path / "journal.db"
    with Journal(path) as j:
        j.record("transition", "conf", from_state=SPEC.initial, to_state=state, event="arm", cause="conformance")

    class Restarted(Robot):
        from beambots import Settings as _Settings
        settings = _Settings(journal=str(path))

    robot = Restarted.start(safety_controller=SafetyController(install_shutdown_hooks=False), name="conf")
    try:
        assert safety.state(robot) == SPEC.state(state).restart_as
    finally:
        robot.stop()
