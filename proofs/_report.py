"""Plain-text report printed by ``make verify`` / ``python -m beambots_proofs``."""

from __future__ import annotations

from collections.abc import Sequence

from ._equivalents import Gate
from ._mutation import MutationReport
from ._obligations import ObligationResult


def format_report(results: Sequence[ObligationResult], mutation: MutationReport | None = None) -> str:
    """One line per obligation (with its non-vacuity witness), its counterexample under a
    failure, then the catalogue score.

    Example::

          holds  no_arm_from_error  (2.0 ms)  witness: disarmed -topology_down-> error
          FAILS  no_command_while_disarming  (2.0 ms)
                 why:   vacuous: no run from 'disarmed' reaches a transient (disarming) state ...
        obligations: 33/34 hold
        catalogue: 35/35 named mistakes refused
    """
    lines = []
    for r in results:
        head = f"  {'holds' if r.holds else 'FAILS'}  {r.name}  ({r.seconds * 1000:.1f} ms)"
        lines.append(head + (f"  witness: {r.witness_text}" if r.holds and r.witness else ""))
        if not r.holds:
            if r.trace:
                lines.append(f"         trace: {r.trace_text}")
            lines.append(f"         why:   {r.message}")
    failed = [r.name for r in results if not r.holds]
    vacuous = [r.name for r in results if r.vacuous]
    lines.append(f"obligations: {len(results) - len(failed)}/{len(results)} hold"
                 + (f" ({len(vacuous)} vacuous: {', '.join(vacuous)})" if vacuous else ""))
    if mutation is not None:
        if mutation.baseline_failures:
            lines.append("the unmutated spec fails: " + ", ".join(mutation.baseline_failures)
                         + " (kills are counted only by obligations it passes)")
        line = f"catalogue: {mutation.killed}/{mutation.total} named mistakes refused"
        if mutation.survivors:
            line += " (survivors: " + ", ".join(mutation.survivors) + ")"
        lines.append(line)
        for name, why in mutation.skipped:
            lines.append(f"  skipped mutant {name}: {why}")
    return "\n".join(lines)


def format_systematic(gate: Gate, listed_in: str) -> str:
    """The systematic score line, then every unlisted survivor and every stale entry.

    Example::

        systematic mutation: 327/348 killed, 21 equivalent (11.7 s)
    """
    score = gate.score
    if score.baseline_failures:
        return (f"systematic mutation: not run: the spec fails {len(score.baseline_failures)} obligation(s) "
                f"({', '.join(score.baseline_failures)}); a spec that fails its proofs has no score")
    when = "cached" if score.cached else f"{score.seconds:.1f} s"
    lines = [f"systematic mutation: {score.killed}/{score.total} killed, {len(gate.equivalent)} equivalent ({when})"]
    for k in gate.unlisted:
        lines.append(f"  UNLISTED SURVIVOR  {k.id}: {k.description}")
    if gate.unlisted:
        lines.append(f"  no obligation refuses {len(gate.unlisted)} edit(s): add an obligation that does, or list "
                     f"each in {listed_in} with a reviewed reason (`beambots verify --list-survivors` prints "
                     "candidate entries)")
    for m, why in gate.stale:
        lines.append(f"  stale entry in {listed_in}: {m}: {why}")
    return "\n".join(lines)
