"""The journal's error paths: a write that cannot commit leaves nothing half-written,
a closed journal refuses writes by name, and the CLI says what is missing."""

from __future__ import annotations

import sqlite3

import pytest

from beambots.journal import Journal, journal_main


def _armed(j: Journal, robot: str) -> None:
    j.record("transition", robot, from_state="disarmed", to_state="armed", event="arm", cause="api")


def test_a_write_blocked_by_another_writer_commits_nothing_and_the_journal_stays_usable(tmp_path):
    path = tmp_path / "j.sqlite3"
    with Journal(path, busy_timeout=0.05) as j:
        _armed(j, "a")
        other = sqlite3.connect(path, isolation_level=None)
        try:
            other.execute("BEGIN IMMEDIATE")  # another process holds the write lock
            with pytest.raises(sqlite3.OperationalError, match="locked"):
                j.record("transition", "a", from_state="armed", to_state="disarming", event="disarm", cause="api")
        finally:
            other.execute("ROLLBACK")
            other.close()
        assert [r.fields["to_state"] for r in j.records("a")] == ["armed"]
        j.record("transition", "a", from_state="armed", to_state="disarming", event="disarm", cause="api")
        assert [r.fields["to_state"] for r in j.records("a")] == ["armed", "disarming"]
        assert j.integrity_check() == "ok"


def test_a_closed_journal_refuses_writes_by_name_and_closes_once(tmp_path):
    j = Journal(tmp_path / "j.sqlite3")
    j.close()
    j.close()  # idempotent
    assert repr(j).endswith(" closed>")
    with pytest.raises(ValueError, match=r"journal .*j\.sqlite3 is closed"):
        _armed(j, "a")


def test_summary_reports_guardian_records_and_the_cause_of_leaving_armed(tmp_path):
    with Journal(tmp_path / "j.sqlite3") as j:
        _armed(j, "a")
        j.record("guardian", "a", event="robot_lost", reason="heartbeat_lost", state="armed", pid=1,
                 process_gone=False)
        j.record("transition", "a", from_state="armed", to_state="error", event="guardian", cause="guardian")
        s = j.summary()["a"]
    assert (s["state"], s["arm_cause"], s["disarm_cause"]) == ("error", "api", "guardian")
    assert s["guardian"]["reason"] == "heartbeat_lost"
    assert s["startup_state"] == ("error", "guardian")


def test_the_journal_command_without_a_journal_names_the_missing_option(monkeypatch, capsys):
    monkeypatch.delenv("BEAMBOTS_JOURNAL", raising=False)
    assert journal_main([]) == 2
    assert "no journal given: pass --journal PATH or set BEAMBOTS_JOURNAL" in capsys.readouterr().err
