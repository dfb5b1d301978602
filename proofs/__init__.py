"""z3 proofs of the safety spec (DESIGN.md "Proof obligations").

Layout: ``_encoding`` (the spec's relation in z3: sorts, claims, BMC unrolling,
trace decoding; reused by robot-level checkers), ``_temporal`` (the bounded and
inductive proof of "armed after error needs force_disarm"), ``_obligations`` (every
obligation and :func:`check_all`), ``mutants`` (the mutation catalogue),
``_mutation`` (the score), ``_report`` (what ``make verify`` prints), ``__main__``.
"""

from ._encoding import NO_OUTCOME as NO_OUTCOME
from ._encoding import Claim as Claim
from ._encoding import EdgePath as EdgePath
from ._encoding import Encoding as Encoding
from ._encoding import Path as Path
from ._encoding import format_trace as format_trace
from ._mutation import MutantRow as MutantRow
from ._mutation import MutationReport as MutationReport
from ._mutation import mutation_score as mutation_score
from ._obligations import DEFAULT_DEPTH as DEFAULT_DEPTH
from ._obligations import OBLIGATIONS as OBLIGATIONS
from ._obligations import Obligation as Obligation
from ._obligations import ObligationResult as ObligationResult
from ._obligations import check_all as check_all
from ._obligations import named_obligations as named_obligations
from ._report import format_report as format_report
from ._temporal import INVARIANT as INVARIANT
from ._temporal import InductionReport as InductionReport
from ._temporal import check_induction as check_induction
from .mutants import MUTANTS as MUTANTS
from .mutants import Mutant as Mutant
from .mutants import MutantNotApplicable as MutantNotApplicable

__all__ = [
    "NO_OUTCOME", "Claim", "EdgePath", "Encoding", "Path", "format_trace",
    "MutantRow", "MutationReport", "mutation_score",
    "DEFAULT_DEPTH", "OBLIGATIONS", "Obligation", "ObligationResult", "check_all", "named_obligations",
    "format_report", "INVARIANT", "InductionReport", "check_induction",
    "MUTANTS", "Mutant", "MutantNotApplicable",
]
