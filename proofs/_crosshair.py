"""Running CrossHair on the code-level contracts (``beambots_proofs.contracts``) with a time bound.

CrossHair runs in a subprocess (``python -m crosshair check``) so that ``verify`` can
run it while the systematic mutation works, and so that a symbolic execution that
hangs is stopped by the time bound instead of hanging ``verify``. A run that does not
finish in time, or that CrossHair cannot complete, fails: it never counts as a pass.
"""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
import time
from dataclasses import dataclass, field

TARGET = "beambots_proofs.contracts"
# CrossHair stops a function after this many iterations in a row that cover nothing
# new. The step and fire rows have four paths each (one per state) and are confirmed
# over all of them well within it; ``classify`` takes any object, so it is searched,
# not exhausted.
ITERATIONS = 20
TIME_BOUND = 120.0

_LINE = re.compile(r"^(?P<file>.+?):(?P<line>\d+): (?P<level>error|info): (?P<text>.*)$")


@dataclass(frozen=True)
class ContractReport:
    """What CrossHair said.

    Attributes:
        confirmed: conditions confirmed over all paths.
        searched: conditions searched without a counterexample, not exhausted.
        counterexamples: one line per broken condition (``file:line: error: ...``).
        seconds: wall time.
        problem: why the run itself failed (not installed, timed out, crashed), or "".
    """

    confirmed: int = 0
    searched: int = 0
    counterexamples: tuple[str, ...] = ()
    seconds: float = 0.0
    problem: str = ""

    @property
    def ok(self) -> bool:
        return not self.problem and not self.counterexamples and self.confirmed + self.searched > 0


@dataclass
class ContractRun:
    """A CrossHair run in progress; :meth:`result` waits for it (within the time bound)."""

    target: str = TARGET
    time_bound: float = TIME_BOUND
    _proc: subprocess.Popen[str] | None = field(default=None, repr=False)
    _started: float = 0.0
    _problem: str = ""

    def start(self) -> ContractRun:
        self._started = time.perf_counter()
        if importlib.util.find_spec("crosshair") is None:
            self._problem = "crosshair-tool is not installed (pip install 'beambots[proofs]')"
            return self
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "crosshair", "check", "--analysis_kind=PEP316", "--report_all",
             f"--max_uninteresting_iterations={ITERATIONS}", self.target],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        return self

    def result(self) -> ContractReport:
        if self._proc is None:
            return ContractReport(problem=self._problem or "not started")
        left = max(self.time_bound - (time.perf_counter() - self._started), 0.1)
        try:
            out, err = self._proc.communicate(timeout=left)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.communicate()
            return ContractReport(seconds=time.perf_counter() - self._started,
                                  problem=f"CrossHair did not finish within {self.time_bound:.0f} s")
        seconds = time.perf_counter() - self._started
        confirmed = searched = 0
        errors: list[str] = []
        for line in out.splitlines():
            m = _LINE.match(line)
            if m is None:
                continue
            if m["level"] == "error":
                errors.append(line)
            elif m["text"].startswith("Confirmed over all paths"):
                confirmed += 1
            else:
                searched += 1
        problem = ""
        if self._proc.returncode not in (0, 1) or (self._proc.returncode == 1 and not errors):
            tail = (err.strip().splitlines() or ["no output"])[-1]
            problem = f"CrossHair exited with status {self._proc.returncode}: {tail}"
        elif confirmed + searched == 0 and not errors:
            problem = f"CrossHair checked no condition in {self.target}"
        return ContractReport(confirmed, searched, tuple(errors), seconds, problem)


def format_contracts(report: ContractReport) -> str:
    """The report line(s) ``verify`` prints."""
    if report.problem:
        return f"code contracts (CrossHair): FAILED: {report.problem}"
    total = report.confirmed + report.searched + len(report.counterexamples)
    head = (f"code contracts (CrossHair): {total} conditions: {report.confirmed} confirmed over all paths, "
            f"{report.searched} searched without a counterexample, {len(report.counterexamples)} "
            f"counterexample(s) ({report.seconds:.1f} s)")
    return "\n".join([head, *(f"  {line}" for line in report.counterexamples)])
