"""The safety journal: every safety-relevant record of every robot, in SQLite.

Issue 7: "a crash at any point leaves a readable database with every committed
record". How that is kept:

* stdlib ``sqlite3`` in WAL mode; every record is its own ``BEGIN IMMEDIATE`` /
  ``INSERT`` / ``COMMIT`` transaction, so a ``kill -9`` between two records loses
  nothing committed and a ``kill -9`` inside one rolls it back on the next open (the
  WAL frame without a commit marker is ignored). Nothing is ever half-written.
* safety records (transitions, disarm runs, force-disarms, clean stops, guardian
  actions) commit with ``synchronous=FULL`` (the WAL is fsynced before ``COMMIT``
  returns); bookkeeping records (registrations, hardware errors) with ``NORMAL``,
  which is still atomic and crash-consistent, only not fsynced per row.
* ``data`` holds the record's fields as a JSON object, checked by SQLite itself
  (``CHECK (json_valid(data))``), so an unreadable row cannot be committed.

Writers: the guardian process when it runs (``Settings(guardian=True)``), the safety
controller otherwise (it calls :meth:`Journal.record` synchronously before it
publishes a transition; docs/internals.md "Journal protocol").
"""

from __future__ import annotations

import argparse
import datetime as _dt
import enum
import json
import math
import os
import sqlite3
import sys
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["Journal", "Record", "KINDS", "SAFETY_KINDS", "jsonable", "journal_main", "parse_since"]

#: Records whose loss would hide a live robot: committed with ``synchronous=FULL``.
SAFETY_KINDS = frozenset({"transition", "disarm_run", "force_disarm", "clean_stop", "guardian"})
#: Every record kind the journal accepts (issue 7 "The journal").
KINDS = SAFETY_KINDS | frozenset({"registration", "deregistration", "hardware_error"})

_STATES = ("disarmed", "armed", "disarming", "error")
_LIVE = ("armed", "disarming")
SCHEMA_VERSION = 1

_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS records (
    id       INTEGER PRIMARY KEY AUTOINCREMENT,
    wall     REAL    NOT NULL,
    robot    TEXT    NOT NULL,
    kind     TEXT    NOT NULL CHECK (kind IN ({", ".join(repr(k) for k in sorted(KINDS))})),
    to_state TEXT    CHECK (to_state IS NULL OR to_state IN ({", ".join(repr(s) for s in _STATES)})),
    cause    TEXT,
    data     TEXT    NOT NULL CHECK (json_valid(data))
);
CREATE INDEX IF NOT EXISTS records_by_robot ON records (robot, id);
"""


def jsonable(value: Any) -> Any:
    """``value`` as plain JSON data: tuples become lists, enums their value, others ``repr``.

    Journal fields come from the controller (paths are tuples, states are str enums,
    a force-disarm reason may be any object); the journal must record them, never
    refuse them, so anything JSON cannot hold is kept as its ``repr``.
    """
    if isinstance(value, enum.Enum):
        return jsonable(value.value)
    if value is None or isinstance(value, bool | int | str):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else repr(value)
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    return repr(value)


@dataclass(frozen=True, slots=True)
class Record:
    """One journal row.

    Attributes:
        id: its row id (1, 2, 3, ... in commit order; never reused).
        wall: ``time.time()`` when it was recorded.
        robot: the robot's name.
        kind: one of :data:`KINDS`.
        fields: the record's fields (a dict of JSON values).
    """

    id: int
    wall: float
    robot: str
    kind: str
    fields: dict[str, Any]

    def format(self) -> str:
        """One human-readable line: ``<iso time> #id robot kind key=value ...``."""
        ts = _dt.datetime.fromtimestamp(self.wall).astimezone().isoformat(timespec="milliseconds")
        body = " ".join(f"{k}={json.dumps(v, separators=(',', ':'))}" for k, v in self.fields.items())
        return f"{ts} #{self.id} {self.robot} {self.kind} {body}".rstrip()


class Journal:
    """An open safety journal (one SQLite file). Thread-safe.

    Args:
        path: the database file; created (with its directory's permissions) if absent.
        busy_timeout: seconds a writer waits for another process's write lock.

    Raises:
        sqlite3.DatabaseError: the file exists but is not a journal (wrong schema version
            or not SQLite), named in the message.
    """

    def __init__(self, path: str | os.PathLike[str], *, busy_timeout: float = 10.0) -> None:
        self.path = os.fspath(path)
        self._lock = threading.Lock()
        # isolation_level=None: we issue BEGIN/COMMIT ourselves, one transaction per record.
        self._conn = sqlite3.connect(self.path, timeout=busy_timeout, isolation_level=None,
                                     check_same_thread=False)
        try:
            self._conn.execute("PRAGMA journal_mode=WAL")
            self._conn.execute("PRAGMA synchronous=FULL")
            version = self._conn.execute("PRAGMA user_version").fetchone()[0]
            if version not in (0, SCHEMA_VERSION):
                raise sqlite3.DatabaseError(f"{self.path}: journal schema version {version}, this beambots "
                                            f"reads version {SCHEMA_VERSION}")
            self._conn.executescript(f"BEGIN IMMEDIATE; {_SCHEMA} PRAGMA user_version={SCHEMA_VERSION}; COMMIT;")
        except BaseException:
            self._conn.close()
            raise
        self._sync = "FULL"
        self._closed = False

    # ------------------------------------------------------------------ writing
    def record(self, kind: str, robot: str, /, **fields: Any) -> int:
        """Commit one record in its own transaction; returns its id.

        The journal protocol (docs/internals.md): the safety controller calls this
        synchronously, under the robot's write lock, before it publishes a transition;
        the guardian calls it for the records it receives and for its own actions.

        Args:
            kind: one of :data:`KINDS`.
            robot: the robot's name.
            **fields: the record's fields (see docs/guardian.md "Journal records");
                converted with :func:`jsonable`. ``wall`` overrides the timestamp.

        Raises:
            ValueError: unknown kind or empty robot name.
            sqlite3.Error: the write failed (nothing of this record was committed).
        """
        if kind not in KINDS:
            raise ValueError(f"journal: unknown record kind {kind!r}; expected one of {sorted(KINDS)}")
        if not isinstance(robot, str) or not robot:
            raise ValueError(f"journal: robot must be a non-empty str, got {robot!r}")
        wall = fields.pop("wall", None)
        wall = time.time() if wall is None else float(wall)
        data = jsonable(fields)
        to_state = None
        if kind == "transition":
            to_state = data.get("to_state")
        cause = data.get("cause") if isinstance(data.get("cause"), str) else None
        text = json.dumps(data, separators=(",", ":"), allow_nan=False)
        sync = "FULL" if kind in SAFETY_KINDS else "NORMAL"
        with self._lock:
            if self._closed:
                raise ValueError(f"journal {self.path} is closed")
            if sync != self._sync:
                self._conn.execute(f"PRAGMA synchronous={sync}")
                self._sync = sync
            cur = self._conn.cursor()
            try:
                cur.execute("BEGIN IMMEDIATE")
                cur.execute("INSERT INTO records (wall, robot, kind, to_state, cause, data) VALUES (?, ?, ?, ?, ?, ?)",
                            (wall, robot, kind, to_state, cause, text))
                rowid = cur.lastrowid
                cur.execute("COMMIT")
            except BaseException:
                if self._conn.in_transaction:
                    self._conn.execute("ROLLBACK")
                raise
            finally:
                cur.close()
        assert rowid is not None
        return rowid

    # ------------------------------------------------------------------ reading
    def records(self, robot: str | None = None, since: float | _dt.datetime | None = None, *,
                kinds: Iterable[str] | None = None) -> list[Record]:
        """Committed records, oldest first.

        Args:
            robot: only this robot's records.
            since: only records at or after this wall time (epoch seconds or an aware
                or naive-local ``datetime``).
            kinds: only these kinds.
        """
        sql = "SELECT id, wall, robot, kind, data FROM records"
        where: list[str] = []
        args: list[Any] = []
        if robot is not None:
            where.append("robot = ?")
            args.append(robot)
        if since is not None:
            where.append("wall >= ?")
            args.append(since.timestamp() if isinstance(since, _dt.datetime) else float(since))
        if kinds is not None:
            ks = list(kinds)
            bad = [k for k in ks if k not in KINDS]
            if bad:
                raise ValueError(f"journal: unknown record kinds {bad}; expected some of {sorted(KINDS)}")
            where.append(f"kind IN ({', '.join('?' for _ in ks)})")
            args.extend(ks)
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += " ORDER BY id"
        with self._lock:
            rows = self._conn.execute(sql, args).fetchall()
        return [Record(i, w, r, k, json.loads(d)) for i, w, r, k, d in rows]

    def startup_state(self, robot: str) -> tuple[str | None, str | None]:
        """The state a restarted robot must start in, from its last journalled state.

        Issue 7 "Restart":

        * no transition recorded: ``(None, None)`` (start as the spec says);
        * last state ``armed`` or ``disarming`` and no ``clean_stop`` after it: the
          process died with hardware possibly live and nobody made it safe:
          ``("error", "unclean_shutdown")``, so an operator must ``force_disarm``;
        * last state ``armed``/``disarming`` followed by a clean stop:
          ``("disarmed", "clean_stop")``;
        * last state ``disarmed`` (a clean stop, or a guardian disarm whose callbacks
          all succeeded): ``("disarmed", cause)``;
        * last state ``error``: ``("error", cause)``: an error is never cleared by a
          restart, only acknowledged with ``force_disarm``.
        """
        with self._lock:
            row = self._conn.execute(
                "SELECT id, to_state, cause FROM records WHERE robot = ? AND kind = 'transition' "
                "ORDER BY id DESC LIMIT 1", (robot,)).fetchone()
            if row is None:
                return None, None
            rid, state, cause = row
            if state in _LIVE:
                clean = self._conn.execute(
                    "SELECT 1 FROM records WHERE robot = ? AND kind = 'clean_stop' AND id > ? LIMIT 1",
                    (robot, rid)).fetchone()
                return ("disarmed", "clean_stop") if clean else ("error", "unclean_shutdown")
        return state, cause

    def summary(self) -> dict[str, dict[str, Any]]:
        """Per robot: last state and its cause, last arm cause, last disarm cause, last
        guardian record (for ``beambots status``)."""
        out: dict[str, dict[str, Any]] = {}
        for rec in self.records(kinds=("transition", "guardian", "clean_stop")):
            s = out.setdefault(rec.robot, {"state": None, "cause": None, "arm_cause": None,
                                           "disarm_cause": None, "guardian": None, "wall": None})
            s["wall"] = rec.wall
            if rec.kind == "transition":
                s["state"], s["cause"] = rec.fields.get("to_state"), rec.fields.get("cause")
                if s["state"] == "armed":
                    s["arm_cause"] = s["cause"]
                elif rec.fields.get("from_state") == "armed":
                    s["disarm_cause"] = s["cause"]
            elif rec.kind == "guardian":
                s["guardian"] = rec.fields
        for robot, s in out.items():
            s["startup_state"] = self.startup_state(robot)
        return out

    def integrity_check(self) -> str:
        """``PRAGMA integrity_check``: ``"ok"`` for a sound database."""
        with self._lock:
            return str(self._conn.execute("PRAGMA integrity_check").fetchone()[0])

    def close(self) -> None:
        """Close the database (idempotent). Committed records are already durable."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._conn.close()

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<Journal {self.path}{' closed' if self._closed else ''}>"


# ----------------------------------------------------------------------- CLI
def parse_since(text: str, *, now: float | None = None) -> float:
    """``--since`` as epoch seconds: an ISO 8601 time, or a number of seconds ago.

    Raises:
        ValueError: neither form, with both expected forms in the message.
    """
    try:
        seconds = float(text)
    except ValueError:
        pass
    else:
        if not math.isfinite(seconds) or seconds < 0:
            raise ValueError(f"--since {text!r}: seconds ago must be a finite number >= 0")
        return (time.time() if now is None else now) - seconds
    try:
        when = _dt.datetime.fromisoformat(text)
    except ValueError:
        raise ValueError(f"--since {text!r}: expected an ISO 8601 time (2024-05-01T12:00:00) or a number "
                         "of seconds ago (600)") from None
    return when.timestamp()


def journal_main(argv: Sequence[str] | None = None) -> int:
    """``beambots journal [--journal PATH] [--robot NAME] [--since ISO|SECONDS] [--json]``.

    Prints the journal's records, oldest first, one per line. The path comes from
    ``--journal`` or the ``BEAMBOTS_JOURNAL`` environment variable.

    Returns:
        0, or 2 for bad arguments or a missing journal file.
    """
    p = argparse.ArgumentParser(prog="beambots journal", description="Print safety journal records.")
    p.add_argument("--journal", default=os.environ.get("BEAMBOTS_JOURNAL"),
                   help="journal file (default: $BEAMBOTS_JOURNAL)")
    p.add_argument("--robot", help="only this robot's records")
    p.add_argument("--since", help="only records since an ISO 8601 time or this many seconds ago")
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    args = p.parse_args(argv)
    if not args.journal:
        print("beambots journal: no journal given: pass --journal PATH or set BEAMBOTS_JOURNAL", file=sys.stderr)
        return 2
    if not os.path.exists(args.journal):
        print(f"beambots journal: {args.journal}: no such journal file", file=sys.stderr)
        return 2
    try:
        since = parse_since(args.since) if args.since is not None else None
    except ValueError as exc:
        print(f"beambots journal: {exc}", file=sys.stderr)
        return 2
    with Journal(args.journal) as j:
        for rec in j.records(robot=args.robot, since=since):
            if args.json:
                print(json.dumps({"id": rec.id, "wall": rec.wall, "robot": rec.robot, "kind": rec.kind,
                                  "fields": rec.fields}, separators=(",", ":")))
            else:
                print(rec.format())
    return 0
