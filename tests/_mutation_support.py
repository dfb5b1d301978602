"""Mutation testing support: functions that run in child processes get their tests.

Loaded by ``tests/conftest.py``; it does nothing unless the suite runs inside
mutmut (``make mutate``), from mutmut's copy of the tree (``mutants/``). Then it
puts ``tests/_mutmut_child`` first on ``sys.path``, which a spawned guardian
inherits as its ``PYTHONPATH`` (``guardian/_spawn.py`` passes the parent's path on),
so the child's ``sitecustomize`` reports the mutated functions it runs to a file,
and before mutmut files each test's record (its own ``pytest_runtest_teardown``) the
hook below adds what the children ran to it. Without this the guardian server's
functions read "no tests" although ``tests/guardian`` drives every one of them.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

_CHILD_PATH = Path(__file__).with_name("_mutmut_child")


def _under_mutmut() -> bool:
    return "mutmut" in sys.modules and Path.cwd().name == "mutants"


HITS: Path | None = None
if _under_mutmut():
    HITS = Path.cwd() / "mutmut-child-hits"
    os.environ["MUTMUT_CHILD_HITS"] = str(HITS)
    if str(_CHILD_PATH) not in sys.path:
        sys.path.insert(0, str(_CHILD_PATH))


def _take_hits() -> list[str]:
    if HITS is None:
        return []
    try:
        names = HITS.read_text(encoding="utf-8").split()
    except FileNotFoundError:
        return []
    HITS.unlink(missing_ok=True)
    return names


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_logstart(nodeid: str, location: object) -> None:
    _take_hits()  # what a previous test's lingering child ran is not this test's


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_teardown(item: pytest.Item, nextitem: pytest.Item | None) -> None:
    names = _take_hits()
    if names and os.environ.get("MUTANT_UNDER_TEST") == "stats":
        from mutmut.state import state

        state()._stats.update(names)
