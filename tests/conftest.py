"""Suite-wide fixtures and hooks.

* Every test gets its own private runtime folder. Robots open a real operator socket
  when they start (``beambots status`` finds it there). Without this, tests would open
  theirs in the user's own runtime folder, beside the sockets of robots the user is
  running, and a test run could be seen by (or see) them. The folder is short-named
  under /tmp: a Unix socket path must fit in 108 bytes.
* Under CI (``CI=true``) a skipped test fails the run. A skip in CI hides a
  regression as surely as a missing test does (an enrolment that is not wired, a
  privilege check that never ran). Locally skips stay skips; in CI the summary lists
  every skipped test with its reason. A test really meant not to run in CI must be
  deselected (``-m "not hardware"``), not skipped.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

# Under mutmut only: functions that run in a spawned guardian get the tests that reach them.
pytest_plugins = ["tests._mutation_support"]

_LEFT: list[str] = []
_SKIPPED: list[tuple[str, str]] = []


def _in_use(folder: str) -> bool:
    # A robot that outlived its test keeps this process's operator server (and its
    # socket) in the folder; the server goes when the last robot stops.
    from beambots import operator

    sock = operator.server_socket()
    return sock is not None and Path(sock).parent == Path(folder)


@pytest.fixture
def controller():
    """An isolated safety controller (no process-wide shutdown hooks), shut down after."""
    from beambots import SafetyController

    ctl = SafetyController(install_shutdown_hooks=False)
    yield ctl
    ctl.shutdown()


@pytest.fixture
def start(controller):
    """``start(RobotClass, **kw)`` on the test's controller; every robot is stopped after."""
    robots = []

    def _start(cls, **kw):
        r = cls.start(safety_controller=controller, **kw)
        robots.append(r)
        return r

    yield _start
    for r in reversed(robots):
        r.stop()


@pytest.fixture(autouse=True)
def _private_runtime_dir(monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    folder = tempfile.mkdtemp(prefix="bb-rt-")
    os.chmod(folder, 0o700)
    monkeypatch.setenv("BEAMBOTS_RUNTIME_DIR", folder)
    yield folder
    if _in_use(folder):
        _LEFT.append(folder)
    else:
        shutil.rmtree(folder, ignore_errors=True)


def _in_ci() -> bool:
    return os.environ.get("CI", "").lower() == "true"


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    if report.skipped and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        _SKIPPED.append((report.nodeid, reason))


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    for folder in _LEFT:
        shutil.rmtree(folder, ignore_errors=True)
    if _in_ci() and _SKIPPED and exitstatus == pytest.ExitCode.OK:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter, exitstatus: int) -> None:  # noqa: ANN001 - pytest's type is private
    if _in_ci() and _SKIPPED:
        terminalreporter.section("skipped under CI=true (each fails the run)", red=True)
        for nodeid, reason in _SKIPPED:
            terminalreporter.line(f"{nodeid}: {reason}")
