"""Fixtures: real robot processes (shared with the console tests) and the MCP server over stdio."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "console"))

from robots import RobotProcess, environment  # noqa: E402


@pytest.fixture
def runtime(tmp_path, monkeypatch) -> Path:
    d = tmp_path / "run"
    monkeypatch.setenv("BEAMBOTS_RUNTIME_DIR", str(d))
    monkeypatch.delenv("BEAMBOTS_JOURNAL", raising=False)
    return d


@pytest.fixture
def env(runtime) -> dict[str, str]:
    return environment(runtime)


@pytest.fixture
def spawn(tmp_path, env):
    procs: list[RobotProcess] = []

    def _spawn(*names: str, journal: Path | None = None) -> RobotProcess:
        control = tmp_path / f"control{len(procs)}"
        control.mkdir()
        e = dict(env, **({"BB_TEST_JOURNAL": str(journal)} if journal else {}))
        p = RobotProcess(control, names, e)
        procs.append(p)
        return p

    yield _spawn
    for p in procs:
        p.stop()
