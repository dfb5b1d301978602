"""``beambots journal`` on files that are not (good) journals: named, exit 2, untouched."""

from __future__ import annotations

import hashlib
import sqlite3

import pytest

from beambots.cli import main
from beambots.journal import Journal


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_foreign_sqlite_file_is_refused_and_not_converted(tmp_path, capsys):
    foreign = tmp_path / "photos.db"
    with sqlite3.connect(foreign) as c:
        c.execute("CREATE TABLE photos (id INTEGER PRIMARY KEY, name TEXT)")
        c.execute("INSERT INTO photos (name) VALUES ('cat')")
    c.close()
    before = _digest(foreign)
    assert main(["journal", "--journal", str(foreign)]) == 2
    err = capsys.readouterr().err
    assert str(foreign) in err and "not a readable beambots journal" in err and "Traceback" not in err
    assert _digest(foreign) == before
    with sqlite3.connect(foreign) as c:
        assert c.execute("PRAGMA journal_mode").fetchone()[0] == "delete"  # never made WAL
    c.close()
    assert not (tmp_path / "photos.db-wal").exists()


@pytest.mark.parametrize("content", [b"this is not a database at all\n" * 100, b"SQLite format 3\x00" + b"\xff" * 4000])
def test_corrupt_file_is_named_and_exit_2(tmp_path, capsys, content):
    bad = tmp_path / "journal.db"
    bad.write_bytes(content)
    assert main(["journal", "--journal", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "Traceback" not in err
    assert bad.read_bytes() == content


def test_a_real_journal_is_read_without_being_written(tmp_path, capsys):
    path = tmp_path / "j.db"
    with Journal(path) as j:
        j.record("transition", "arm", from_state="disarmed", to_state="armed", event="arm", cause="api")
    before = _digest(path)
    assert main(["journal", "--journal", str(path)]) == 0
    out = capsys.readouterr().out
    assert "arm transition" in out and 'to_state="armed"' in out
    assert _digest(path) == before


def test_guardian_with_a_corrupt_journal_refuses_to_start_naming_it(tmp_path):
    import subprocess
    import sys

    bad = tmp_path / "journal.db"
    bad.write_bytes(b"garbage" * 500)
    run = tmp_path / "run"
    run.mkdir(mode=0o700)
    done = subprocess.run([sys.executable, "-m", "beambots.guardian", "--socket", str(run / "g.sock"),
                           "--journal", str(bad)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert f"journal {bad}: file is not a database" in done.stderr and "Traceback" not in done.stderr
    assert bad.read_bytes() == b"garbage" * 500


def test_robot_with_a_corrupt_journal_refuses_to_start_naming_it(tmp_path):
    from beambots import Link, Robot, SafetyController, Settings

    bad = tmp_path / "journal.db"
    bad.write_bytes(b"garbage" * 500)

    class R(Robot):
        settings = Settings(journal=str(bad))
        topology = Link("base")

    ctl = SafetyController(install_shutdown_hooks=False)
    try:
        with pytest.raises(sqlite3.DatabaseError, match=f"journal {bad}: file is not a database"):
            R.start(safety_controller=ctl)
    finally:
        ctl.shutdown()
    assert bad.read_bytes() == b"garbage" * 500
