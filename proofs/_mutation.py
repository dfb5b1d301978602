"""The named catalogue's score: which obligation refuses each catalogued mistake.

A mutant is *killed* by an obligation that fails on the mutant but holds on the
unmutated spec, so a spec that already fails an obligation cannot inflate the score.
The catalogue tells stories (one plausible mistake each, with the obligation that
catches it); the gate is the systematic mutation of ``_systematic``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from beambots.spec import Spec

from ._obligations import DEFAULT_DEPTH, ObligationResult, check_all
from ._systematic import first_kill, kill_order
from .mutants import MUTANTS, Mutant, MutantNotApplicable


@dataclass(frozen=True)
class MutantRow:
    """One mutant's outcome.

    Attributes:
        mutant: the mutant's name.
        killed_by: names of the obligations that caught it (empty: it survived).
        failures: the :class:`ObligationResult` of each obligation in ``killed_by``,
            with its counterexample trace.
    """

    mutant: str
    killed_by: list[str]
    failures: list[ObligationResult] = field(default_factory=list)

    @property
    def killed(self) -> bool:
        return bool(self.killed_by)


@dataclass(frozen=True)
class MutationReport:
    """The mutation score of a spec.

    Attributes:
        killed: number of mutants caught by at least one obligation.
        total: number of mutants applied.
        survivors: names of the mutants no obligation caught.
        rows: one :class:`MutantRow` per applied mutant, catalogue order.
        baseline_failures: obligations the unmutated spec already fails (reported
            first; when non-empty the score means little).
        skipped: ``(mutant, reason)`` for mutants that do not apply to this spec.
    """

    killed: int
    total: int
    survivors: list[str]
    rows: list[MutantRow]
    baseline_failures: list[str] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)

    @property
    def perfect(self) -> bool:
        """The unmutated spec holds and every mutant was killed."""
        return not self.baseline_failures and self.killed == self.total


def mutation_score(spec: Spec, *, mutants: Sequence[Mutant] = MUTANTS, depth: int = DEFAULT_DEPTH,
                   first_only: bool = False, baseline: Sequence[ObligationResult] | None = None) -> MutationReport:
    """Apply every mutant to ``spec`` and check which obligations catch it.

    With ``first_only`` each mutant is tried until one obligation refuses it (no trace
    searched): ``killed_by`` names that one and ``failures`` is empty. That is what
    ``verify`` prints; the full form (every killer, with traces) is for the tests.

    ``baseline`` is ``check_all(spec, depth=depth)`` when the caller already has it.

    Raises:
        SpecError: the unmutated spec names an unknown invariant.
    """
    if baseline is None:
        baseline = check_all(spec, depth=depth)
    held = {r.name for r in baseline if r.holds}
    failures = [r.name for r in baseline if not r.holds]
    order = [r.name for r in baseline]
    rows: list[MutantRow] = []
    skipped: list[tuple[str, str]] = []
    for mutant in mutants:
        try:
            mutated = mutant(spec)
        except MutantNotApplicable as exc:
            skipped.append((mutant.name, str(exc)))
            continue
        if first_only:
            killer, _why = first_kill(mutated, kill_order(sorted(held, key=order.index)), depth)
            rows.append(MutantRow(mutant.name, [killer] if killer else []))
            continue
        caught = [r for r in check_all(mutated, depth=depth) if not r.holds and r.name in held]
        rows.append(MutantRow(mutant.name, [r.name for r in caught], caught))
    survivors = [r.mutant for r in rows if not r.killed]
    return MutationReport(len(rows) - len(survivors), len(rows), survivors, rows, failures, skipped)
