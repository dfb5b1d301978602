"""Causes, operator acknowledgement, journal hook and logging levels."""

from __future__ import annotations

import logging
import threading

import pytest

from beambots.errors import DisarmFailed, Failed
from beambots.safety import SafetyController


class ListJournal:
    def __init__(self, ctl: SafetyController | None = None, robot: str | None = None) -> None:
        self.records: list[tuple[str, str, dict]] = []
        self.published_before: list[int] = []
        self.ctl = ctl
        self.robot = robot

    def record(self, kind: str, robot: str, **fields) -> None:
        if self.ctl is not None:
            # Called before the publication: count what was published.
            self.published_before.append(self.ctl.pubsub(robot).published)
        self.records.append((kind, robot, fields))

    def record_durably(self, kind: str, robot: str, **fields) -> None:
        self.record(kind, robot, **fields)
        self.durable = getattr(self, "durable", 0) + 1


def test_last_causes(ctl: SafetyController) -> None:
    assert ctl.last_causes("r") == {"arm": None, "disarm": None, "state": None,
                                    "acknowledged": None}
    ctl.arm("r", cause="command")
    ctl.disarm("r", cause="api")
    causes = ctl.last_causes("r")
    assert (causes["arm"], causes["disarm"], causes["state"]) == ("command", "api", "callbacks")
    ctl.arm("r")
    ctl.topology_down("r", "budget")
    assert ctl.last_causes("r")["disarm"] == "topology_failure"


def test_force_disarm_records_operator_and_reason(ctl: SafetyController) -> None:
    ctl.arm("r")
    ctl.escalate("r")
    ctl.force_disarm("r", operator="grace", reason="reseated the connector")
    ack = ctl.last_causes("r")["acknowledged"]
    assert (ack["operator"], ack["reason"]) == ("grace", "reseated the connector")


def test_causes_are_free_words_but_checked(ctl: SafetyController) -> None:
    for bad in ("Because", "two words", "", "x" * 65, 3):
        with pytest.raises(ValueError, match="cause must be a short"):
            ctl.arm("r", cause=bad)
    ctl.arm("r", cause="fleet_release")
    ctl.disarm("r", cause="guardian_lost")
    causes = ctl.last_causes("r")
    assert (causes["arm"], causes["disarm"]) == ("fleet_release", "guardian_lost")


def test_recorder_is_called_before_each_publication() -> None:
    ctl = SafetyController(install_shutdown_hooks=False)
    journal = ListJournal(ctl)
    ctl.add_robot("j", recorder=journal)
    ctl.register("j", ("servo",), lambda o: Failed("stuck"))
    ctl.arm("j")
    with pytest.raises(DisarmFailed):
        ctl.disarm("j")
    ctl.force_disarm("j", operator="op", reason="fixed")
    ctl.report_error("j", ("servo",), "overheat")
    ctl.unregister("j", ("servo",))
    kinds = [k for k, _, _ in journal.records]
    # The arm is recorded durably first ("arming"), then as a transition like the rest.
    assert kinds == ["registration", "arming", "transition", "transition", "disarm_run", "transition",
                     "force_disarm", "transition", "hardware_error", "deregistration"]
    assert journal.durable == 1
    transition = journal.records[2][2]
    assert transition["from_state"] == "disarmed" and transition["to_state"] == "armed"
    run = journal.records[4][2]
    assert run["ok"] is False and run["results"][0][:3] == (("servo",), False, "returned_error")
    # the arm transition was recorded when 0 messages had been published, and so on.
    assert journal.published_before[2] == 0 and journal.published_before[3] == 1


def test_error_and_abandoned_threads_log_critical(ctl: SafetyController, caplog) -> None:
    caplog.set_level(logging.INFO, logger="beambots")
    ctl.arm("r")
    ctl.escalate("r", reason="command failed")
    crit = [r for r in caplog.records if r.levelno == logging.CRITICAL]
    assert crit and crit[0].name == "beambots.safety" and "may not be safe" in crit[0].getMessage()
    caplog.clear()
    ctl.force_disarm("r", operator="op")
    release = threading.Event()
    ctl.register("r", ("servo",), lambda opts: release.wait())
    ctl.arm("r")
    with pytest.raises(DisarmFailed):
        ctl.disarm("r", timeout=0.05)
    release.set()
    abandoned = [r for r in caplog.records if r.levelno == logging.CRITICAL
                 and r.name == "beambots.safety.executor"]
    assert abandoned and "servo" in abandoned[0].getMessage()
