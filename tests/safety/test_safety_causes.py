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
            # Called synchronously BEFORE the publication: count what was published.
            self.published_before.append(self.ctl.pubsub(robot).published)
        self.records.append((kind, robot, fields))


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


def test_unknown_cause_is_refused(ctl: SafetyController) -> None:
    with pytest.raises(ValueError, match="unknown cause 'because'"):
        ctl.arm("r", cause="because")


def test_journal_is_called_before_each_publication() -> None:
    ctl = SafetyController(install_shutdown_hooks=False)
    journal = ListJournal(ctl)
    ctl.add_robot("j", journal=journal)
    ctl.register("j", ("servo",), lambda o: Failed("stuck"))
    ctl.arm("j")
    with pytest.raises(DisarmFailed):
        ctl.disarm("j")
    ctl.force_disarm("j", operator="op", reason="fixed")
    ctl.report_error("j", ("servo",), "overheat")
    ctl.unregister("j", ("servo",))
    kinds = [k for k, _, _ in journal.records]
    assert kinds == ["registration", "transition", "transition", "disarm_run", "transition",
                     "force_disarm", "transition", "hardware_error", "deregistration"]
    transition = journal.records[1][2]
    assert transition["from_state"] == "disarmed" and transition["to_state"] == "armed"
    run = journal.records[3][2]
    assert run["ok"] is False and run["results"][0][:3] == (("servo",), False, "returned_error")
    # transition #1 was journalled when 0 messages had been published, and so on.
    assert journal.published_before[1] == 0 and journal.published_before[2] == 1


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
