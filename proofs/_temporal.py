"""The temporal obligation: on any trace, ``armed`` after ``error`` needs a ``force_disarm``.

Proved two ways (docs/proofs.md "The temporal obligation, twice"):

* bounded model checking from the initial state to a configurable depth, with a
  one-bit monitor ``tainted`` ("has been in an error state since the last
  force_disarm"): ``tainted' = error(s') or (tainted and event != force_disarm)``;
  the property is ``not (tainted and armed(s))``;
* an inductive invariant over (state, tainted), unbounded:
  ``INV(s, tainted) := tainted -> error(s)``. Initiation (it holds initially),
  consecution (every step keeps it) and safety (it excludes the bad states, since
  no state is both fault and operational) are each one z3 query. In words: the only
  way out of error is force_disarm.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import z3

from beambots.spec import Spec

from ._encoding import EdgePath, Encoding

INVARIANT = "tainted -> in an error state (tainted: in error since the last force_disarm)"


def _not_force_disarm(enc: Encoding, event: z3.ExprRef) -> z3.BoolRef:
    fd = enc.ev_or_none("force_disarm")
    # With no force_disarm event in the spec, nothing ever clears the taint.
    return enc.true() if fd is None else event != fd


def taint_next(enc: Encoding, tainted: z3.BoolRef, event: z3.ExprRef,
               s2: z3.ExprRef) -> z3.BoolRef:
    """The monitor's next value after ``event`` leads to ``s2``."""
    return z3.Or(enc.is_error(s2), z3.And(tainted, _not_force_disarm(enc, event)))


def invariant(enc: Encoding, s: z3.ExprRef, tainted: z3.BoolRef) -> z3.BoolRef:
    """``INV(s, tainted)``, see the module docstring."""
    return z3.Implies(tainted, enc.is_error(s))


def _tok(name: str, tainted: bool) -> str:
    return f"{name} [tainted]" if tainted else name


def bmc_armed_after_error(enc: Encoding, depth: int) -> tuple[list[str], str] | None:
    """Shortest trace of at most ``depth`` steps reaching armed while tainted, or None."""
    # The monitor observes only states and "is this event force_disarm", so the
    # relation projected on that observation is exact here (Encoding.edge).
    observe = frozenset({"force_disarm"})
    path = EdgePath(enc, enc.initial, tag="bmc", observe=observe)
    taint = [enc.is_error(enc.initial)]
    bad: list[z3.BoolRef] = []
    for k in range(depth):
        path.extend()
        not_fd = z3.Not(path.flags[k])
        bad.append(z3.And(taint[k], not_fd, enc.is_armed(path.states[k + 1])))
        taint.append(z3.Or(enc.is_error(path.states[k + 1]), z3.And(taint[k], not_fd)))
    # One query settles the usual case (no counterexample at any depth); only a
    # violation pays for the search of the shortest one.
    if enc.solve(path.constraints, enc.any_of(bad)) is None:
        return None
    found = path.shortest(lambda n: bad[n - 1], first=1)  # bad[k]: a violation at state k + 1
    if found is None:
        raise AssertionError("BMC: a violation within the bound has no shortest depth")
    n, model = found
    trace = path.decode(model, n)
    errs = [i for i in range(n) if enc.holds_in(model, enc.is_error(path.states[i]))]
    last_err = trace[2 * errs[-1]]
    return trace, (f"reaches armed state {trace[-1]!r} after error state {last_err!r} "
                   f"with no force_disarm in between ({n} steps)")


@dataclass(frozen=True)
class InductionReport:
    """Outcome of the inductive proof of ``armed_after_error_needs_force_disarm``.

    Attributes:
        initiation: INV holds in the initial state.
        consecution: every step from a state satisfying INV leads to one satisfying it.
        safety: INV excludes "tainted and armed".
        counterexample: for a failed check, the offending (state [tainted]) step as
            alternating tokens; empty when everything holds.
        message: one line saying what failed, or what was proved.
    """

    initiation: bool
    consecution: bool
    safety: bool
    counterexample: list[str] = field(default_factory=list)
    message: str = ""

    @property
    def holds(self) -> bool:
        return self.initiation and self.consecution and self.safety


def check_induction(spec_or_encoding: Spec | Encoding) -> InductionReport:
    """Prove INV inductive for the spec (initiation, consecution, safety) with z3."""
    enc = spec_or_encoding if isinstance(spec_or_encoding, Encoding) else Encoding(spec_or_encoding)

    t0 = enc.is_error(enc.initial)
    initiation = enc.solve(z3.Not(invariant(enc, enc.initial, t0))) is None

    s, tainted, c = enc.state_var("s"), enc.bool_var("tainted"), enc.claim_var("c")
    s2 = enc.nxt(c)
    t2 = taint_next(enc, tainted, enc.evt(c), s2)
    m = enc.solve(enc.src(c) == s, invariant(enc, s, tainted), z3.Not(invariant(enc, s2, t2)))
    consecution = m is None
    cti: list[str] = []
    if m is not None:
        cti = [_tok(enc.state_name(m, s), enc.holds_in(m, tainted)), enc.event_name(m, enc.evt(c)),
               _tok(enc.state_name(m, s2), enc.holds_in(m, t2))]

    safety = enc.solve(invariant(enc, s, tainted), tainted, enc.is_armed(s)) is None

    if not initiation:
        msg = f"the invariant fails initially: initial state {enc.spec.initial!r} is tainted but not error"
        cti = [_tok(enc.spec.initial, True)]
    elif not consecution:
        msg = (f"the invariant is not inductive: {cti[0]} -{cti[1]}-> {cti[2]} leaves an "
               f"error state without force_disarm")
    elif not safety:
        msg = "the invariant does not exclude 'tainted and armed': some state is both fault and operational"
    else:
        msg = f"inductive invariant ({INVARIANT}): holds initially, kept by every step, excludes armed"
    return InductionReport(initiation, consecution, safety, cti, msg)
