"""Plain-text report printed by ``make verify`` / ``python -m beambots_proofs``."""

from __future__ import annotations

from collections.abc import Sequence

from ._mutation import MutationReport
from ._obligations import ObligationResult


def format_report(results: Sequence[ObligationResult], mutation: MutationReport | None = None) -> str:
    """One line per obligation, its counterexample under a failure, then the score.

    Example::

          holds  totality  (3.1 ms)
          FAILS  no_arm_from_error  (2.0 ms)
                 trace: disarmed -topology_down-> error -arm-> armed
                 why:   (error, arm) is a transition to 'armed' ...
        mutation score: 35/35
    """
    lines = []
    for r in results:
        lines.append(f"  {'holds' if r.holds else 'FAILS'}  {r.name}  ({r.seconds * 1000:.1f} ms)")
        if not r.holds:
            if r.trace:
                lines.append(f"         trace: {r.trace_text}")
            lines.append(f"         why:   {r.message}")
    failed = [r.name for r in results if not r.holds]
    lines.append(f"obligations: {len(results) - len(failed)}/{len(results)} hold")
    if mutation is not None:
        if mutation.baseline_failures:
            lines.append("the unmutated spec fails: " + ", ".join(mutation.baseline_failures)
                         + " (kills are counted only by obligations it passes)")
        line = f"mutation score: {mutation.killed}/{mutation.total}"
        if mutation.survivors:
            line += " (survivors: " + ", ".join(mutation.survivors) + ")"
        lines.append(line)
        for name, why in mutation.skipped:
            lines.append(f"  skipped mutant {name}: {why}")
    return "\n".join(lines)
