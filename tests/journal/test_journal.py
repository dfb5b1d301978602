"""The safety journal: records, reads, restart states, the CLI, and surviving kill -9."""

from __future__ import annotations

import datetime as dt
import json
import os
import select
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from beambots.journal import KINDS, Journal, journal_main, jsonable, parse_since

HERE = Path(__file__).resolve().parent


@pytest.fixture
def journal(tmp_path):
    j = Journal(tmp_path / "journal.db")
    yield j
    j.close()


def _t(j, robot, src, dst, cause="api", event="arm"):
    return j.record("transition", robot, from_state=src, to_state=dst, event=event, cause=cause)


def test_records_round_trip_in_commit_order(journal):
    ids = [
        _t(journal, "a", "disarmed", "armed"),
        journal.record("registration", "a", path=("base", "servo"), replaced=False, disarm="Servo.disarm"),
        journal.record("force_disarm", "b", operator="ada", reason="checked the arm"),
        journal.record("hardware_error", "a", path=("base",), error=OSError(5, "EIO")),
    ]
    assert ids == [1, 2, 3, 4]
    recs = journal.records()
    assert [r.kind for r in recs] == ["transition", "registration", "force_disarm", "hardware_error"]
    assert recs[1].fields["path"] == ["base", "servo"]
    assert recs[3].fields["error"] == repr(OSError(5, "EIO"))
    assert [r.id for r in journal.records(robot="a")] == [1, 2, 4]
    assert [r.kind for r in journal.records(kinds=["force_disarm"])] == ["force_disarm"]


def test_since_filters_by_wall_time(journal):
    journal.record("clean_stop", "a", wall=1000.0)
    journal.record("clean_stop", "a", wall=2000.0)
    assert [r.wall for r in journal.records(since=1500.0)] == [2000.0]
    assert [r.wall for r in journal.records(since=dt.datetime.fromtimestamp(999.0))] == [1000.0, 2000.0]


def test_unknown_kind_and_bad_robot_are_refused(journal):
    with pytest.raises(ValueError, match="unknown record kind 'transitoin'"):
        journal.record("transitoin", "a")
    with pytest.raises(ValueError, match="robot must be a non-empty str"):
        journal.record("clean_stop", "")
    with pytest.raises(ValueError, match="unknown record kinds"):
        journal.records(kinds=["nope"])
    assert journal.records() == []
    assert "transition" in KINDS and "guardian" in KINDS


def test_jsonable_keeps_what_json_cannot_hold_as_repr():
    from beambots.safety import SafetyState

    assert jsonable({"s": SafetyState.ARMED, "p": ("a", "b"), "x": float("inf"), 1: {2}}) == {
        "s": "armed", "p": ["a", "b"], "x": "inf", "1": "{2}"}


@pytest.mark.parametrize("history, expected", [
    ([], (None, None)),
    ([("disarmed", "armed")], ("error", "unclean_shutdown")),
    ([("disarmed", "armed"), ("armed", "disarming")], ("error", "unclean_shutdown")),
    ([("disarmed", "armed"), "clean_stop"], ("disarmed", "clean_stop")),
    ([("disarmed", "armed"), ("armed", "disarming"), ("disarming", "disarmed")], ("disarmed", "api")),
    ([("disarmed", "armed"), ("armed", "error")], ("error", "api")),
    ([("disarmed", "armed"), ("armed", "error"), "clean_stop"], ("error", "api")),
    (["clean_stop", ("disarmed", "armed")], ("error", "unclean_shutdown")),
], ids=["empty", "armed", "disarming", "armed-clean-stop", "disarmed", "error", "error-clean-stop",
        "stop-before-arm"])
def test_startup_state(journal, history, expected):
    for item in history:
        if item == "clean_stop":
            journal.record("clean_stop", "r")
        else:
            _t(journal, "r", *item)
    _t(journal, "other", "disarmed", "armed")  # another robot's records never count
    assert journal.startup_state("r") == expected


def test_reopen_refuses_a_newer_schema(tmp_path):
    path = tmp_path / "j.db"
    Journal(path).close()
    con = sqlite3.connect(path)
    con.execute("PRAGMA user_version=7")
    con.close()
    with pytest.raises(sqlite3.DatabaseError, match="schema version 7"):
        Journal(path)


def test_wal_mode_and_summary(journal):
    _t(journal, "a", "disarmed", "armed", cause="command")
    _t(journal, "a", "armed", "error", cause="guardian", event="guardian")
    journal.record("guardian", "a", event="robot_lost", reason="heartbeat_lost")
    con = sqlite3.connect(journal.path)
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    con.close()
    s = journal.summary()["a"]
    assert (s["state"], s["cause"], s["arm_cause"], s["disarm_cause"]) == ("error", "guardian", "command", "guardian")
    assert s["guardian"]["reason"] == "heartbeat_lost" and s["startup_state"] == ("error", "guardian")


def test_journal_cli(tmp_path, capsys, monkeypatch):
    path = tmp_path / "j.db"
    with Journal(path) as j:
        j.record("clean_stop", "a", wall=time.time() - 3600)
        _t(j, "b", "disarmed", "armed")
    assert journal_main(["--journal", str(path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2 and " a clean_stop" in lines[0] and 'to_state="armed"' in lines[1]
    monkeypatch.setenv("BEAMBOTS_JOURNAL", str(path))
    assert journal_main(["--since", "600", "--json"]) == 0
    (line,) = capsys.readouterr().out.splitlines()
    assert json.loads(line)["robot"] == "b"
    assert journal_main(["--robot", "a"]) == 0
    assert "clean_stop" in capsys.readouterr().out
    assert journal_main(["--since", "yesterday"]) == 2
    assert "ISO 8601" in capsys.readouterr().err
    assert journal_main(["--journal", str(tmp_path / "missing.db")]) == 2
    assert "no such journal file" in capsys.readouterr().err


def test_parse_since():
    assert parse_since("60", now=1000.0) == 940.0
    assert parse_since("1970-01-01T00:16:40+00:00") == 1000.0
    with pytest.raises(ValueError, match="seconds ago must be"):
        parse_since("-5")


@pytest.mark.slow
def test_journal_survives_kill9_during_writes(tmp_path):
    path = tmp_path / "crash.db"
    Journal(path).close()  # created before the writer starts, so the kill can land anywhere after
    proc = subprocess.Popen([sys.executable, str(HERE / "journal_writer.py"), str(path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    committed = 0
    buf = b""
    try:
        fd = proc.stdout.fileno()
        deadline = time.monotonic() + 120
        while committed < 300 and time.monotonic() < deadline:
            r, _, _ = select.select([fd], [], [], deadline - time.monotonic())
            if r:
                chunk = os.read(fd, 4096)
                if not chunk:
                    break
                buf += chunk
                *done, buf = buf.split(b"\n")
                if done:
                    committed = int(done[-1])
        os.kill(proc.pid, signal.SIGKILL)  # mid-way through its next record
        proc.wait()
        rest = proc.stdout.read()
        for line in (buf + rest).split(b"\n"):
            if line.strip():
                committed = int(line)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        err = proc.stderr.read()
        proc.stderr.close()
    assert committed >= 300, f"writer stopped early: {err.decode()}"
    with Journal(path) as j:
        assert j.integrity_check() == "ok"
        recs = j.records()
    ids = [r.id for r in recs]
    # Every printed id was committed; at most the one in flight committed without being printed.
    assert ids == list(range(1, len(ids) + 1))
    assert committed <= len(ids) <= committed + 1
    for r in recs:
        assert r.fields["seq"] == r.id and r.robot == "writer"
        assert r.fields["payload"] == "x" * (r.id % 200)
        assert len(r.fields["results"]) == r.id % 7


class _Servo:
    @staticmethod
    def disarm(opts):
        return None


def test_a_registration_is_journaled_with_the_callbacks_module(tmp_path):
    """A reader of the journal must find the code that ran: ``module:qualname``."""
    from beambots.journal import JournalRecorder
    from beambots.safety import SafetyController

    ctl = SafetyController(install_shutdown_hooks=False)
    with Journal(tmp_path / "j.db") as j:
        ctl.add_robot("r", recorder=JournalRecorder(j))
        try:
            ctl.register("r", ("base", "servo"), _Servo.disarm)
            assert j.flush(30)
            recs = [r for r in j.records(robot="r") if r.kind == "registration"]
            assert [r.fields["disarm"] for r in recs] == [f"{__name__}:_Servo.disarm"]
        finally:
            ctl.remove_robot("r")
