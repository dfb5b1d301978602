"""Mutation score: how many catalogued mistakes the obligations catch.

A mutant is *killed* by an obligation that fails on the mutant but holds on the
unmutated spec, so a spec that already fails an obligation cannot inflate the score.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from beambots.spec import Spec

from ._obligations import DEFAULT_DEPTH, ObligationResult, check_all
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


def mutation_score(spec: Spec, *, mutants: Sequence[Mutant] = MUTANTS,
                   depth: int = DEFAULT_DEPTH) -> MutationReport:
    """Apply every mutant to ``spec`` and check which obligations catch it.

    Raises:
        SpecError: the unmutated spec names an unknown invariant.
    """
    baseline = check_all(spec, depth=depth)
    held = {r.name for r in baseline if r.holds}
    failures = [r.name for r in baseline if not r.holds]
    rows: list[MutantRow] = []
    skipped: list[tuple[str, str]] = []
    for mutant in mutants:
        try:
            mutated = mutant(spec)
        except MutantNotApplicable as exc:
            skipped.append((mutant.name, str(exc)))
            continue
        caught = [r for r in check_all(mutated, depth=depth) if not r.holds and r.name in held]
        rows.append(MutantRow(mutant.name, [r.name for r in caught], caught))
    survivors = [r.mutant for r in rows if not r.killed]
    return MutationReport(len(rows) - len(survivors), len(rows), survivors, rows, failures, skipped)
