"""Guardian error paths, on a real in-process :class:`beambots.guardian.Guardian`:
a stale socket left by a dead guardian, a second guardian on the same socket, and a
disarm whose callback can no longer be resolved."""

from __future__ import annotations

import socket
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from evidence_helpers import WAIT
from evidence_internals import RawGuardianSession, RawRunner

from beambots.guardian import Guardian


@pytest.fixture
def serve() -> Iterator[Callable[[Guardian], None]]:
    """``serve(g)`` runs a bound guardian's accept loop on a thread; stopped and joined after."""
    running: list[tuple[Guardian, threading.Thread]] = []

    def _serve(g: Guardian) -> None:
        t = threading.Thread(target=g.serve, name="test-guardian-serve")
        t.start()
        running.append((g, t))

    yield _serve
    for g, _ in running:
        g.stop_async()
    for _, t in running:
        t.join(WAIT)
        assert not t.is_alive()


def _stale_socket(path: Path) -> None:
    """What a guardian killed with SIGKILL leaves: a socket file nobody listens on."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(str(path))
    s.close()
    assert path.exists()


def test_a_stale_socket_of_a_dead_guardian_is_replaced(tmp_path, serve):
    sock = tmp_path / "g.sock"
    _stale_socket(sock)
    g = Guardian(str(sock))
    g.bind()
    serve(g)
    with RawGuardianSession(str(sock), "after_stale", window=5.0) as s:
        assert s.session  # welcomed: the new guardian listens on the old path


def test_a_second_guardian_on_a_live_socket_is_refused(tmp_path, serve):
    sock = tmp_path / "g.sock"
    first = Guardian(str(sock))
    first.bind()
    serve(first)
    second = Guardian(str(sock))
    with pytest.raises(FileExistsError, match="another guardian is listening on"):
        second.bind()


def test_a_callback_that_cannot_be_resolved_at_disarm_time_fails_by_name_and_the_others_run(tmp_path, serve):
    sock = tmp_path / "g.sock"
    g = Guardian(str(sock))
    g.bind()
    serve(g)
    with RawGuardianSession(str(sock), "unresolved", window=5.0) as s:
        runner = RawRunner(str(sock), "unresolved", s.session)
        try:
            reply = runner.disarm(1, 5.0, [
                {"path": ["base", "gone"], "callback": "beambots_no_such_module:disarm", "opts": {}},
                {"path": ["base", "fine"], "callback": "evidence_helpers:noop", "opts": {}},
            ])
        finally:
            runner.close()
    assert reply["type"] == "result" and reply["id"] == 1
    gone, fine = reply["results"]
    assert (gone["path"], gone["ok"], gone["kind"]) == (["base", "gone"], False, "exception")
    assert gone["detail"].startswith("guardian: ") and "beambots_no_such_module" in gone["detail"]
    assert (fine["path"], fine["ok"]) == (["base", "fine"], True)
