"""Suite-wide hook: under CI (``CI=true``) a skipped test fails the run.

A skip in CI hides a regression as surely as a missing test does (an enrolment that
is not wired, a privilege check that never ran). Locally skips stay skips; in CI the
run fails and the summary lists every skipped test with its reason. A test that is
really meant not to run in CI must be deselected (``-m "not hardware"``), not skipped.
"""

from __future__ import annotations

import os

import pytest

_SKIPPED: list[tuple[str, str]] = []


def _in_ci() -> bool:
    return os.environ.get("CI", "").lower() == "true"


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    if report.skipped and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        _SKIPPED.append((report.nodeid, reason))


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if _in_ci() and _SKIPPED and exitstatus == pytest.ExitCode.OK:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter, exitstatus: int) -> None:  # noqa: ANN001 - pytest's type is private
    if _in_ci() and _SKIPPED:
        terminalreporter.section("skipped under CI=true (each fails the run)", red=True)
        for nodeid, reason in _SKIPPED:
            terminalreporter.line(f"{nodeid}: {reason}")
