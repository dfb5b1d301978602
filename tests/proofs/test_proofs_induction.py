"""The temporal obligation proved two ways: bounded (BMC) and by an inductive invariant."""

from __future__ import annotations

import pytest

from beambots.spec import Spec
from beambots_proofs import INVARIANT, MUTANTS, OBLIGATIONS, Encoding, check_induction
from beambots_proofs._temporal import bmc_armed_after_error

TEMPORAL = "armed_after_error_needs_force_disarm"


def _mutant(name: str):
    return next(m for m in MUTANTS if m.name == name)


def test_real_spec_invariant_is_inductive(spec: Spec) -> None:
    report = check_induction(spec)
    assert report.initiation and report.consecution and report.safety
    assert report.holds
    assert report.counterexample == []
    assert INVARIANT in report.message


def test_real_spec_has_no_bounded_counterexample(spec: Spec) -> None:
    assert bmc_armed_after_error(Encoding(spec), 12) is None
    assert bmc_armed_after_error(Encoding(spec), 20) is None


@pytest.mark.parametrize("name", ["escalate_error_to_armed", "escalate_error_to_disarmed",
                                  "callbacks_ok_clears_error", "arm_from_error"])
def test_mutant_breaks_consecution(spec: Spec, name: str) -> None:
    report = check_induction(_mutant(name)(spec))
    assert report.initiation and report.safety
    assert not report.consecution and not report.holds
    before, event, after = report.counterexample
    assert before == "error [tainted]"
    assert after.endswith("[tainted]") and not after.startswith("error")
    assert event != "force_disarm"
    assert "not inductive" in report.message


@pytest.mark.parametrize("mutant", MUTANTS, ids=lambda m: m.name)
def test_induction_is_sound_against_bmc(spec: Spec, mutant) -> None:
    # If the invariant is inductive, no trace of any length violates the property,
    # so BMC (well past the product's 2 x |states| diameter) must find nothing.
    enc = Encoding(mutant(spec))
    if check_induction(enc).holds:
        assert bmc_armed_after_error(enc, 12) is None


def test_force_disarm_into_armed_is_not_a_temporal_violation(spec: Spec) -> None:
    # error -force_disarm-> armed has the force_disarm "in between": other obligations
    # (force_disarm_lands_disarmed, only_arm_enters_armed) catch it, not this one.
    mutated = _mutant("force_disarm_lands_armed")(spec)
    assert OBLIGATIONS[TEMPORAL](mutated).holds


def test_shallow_bound_still_fails_by_induction(spec: Spec) -> None:
    # The counterexample needs 3 steps; at depth 2 BMC misses it but induction does not.
    mutated = _mutant("escalate_error_to_disarmed")(spec)
    shallow = OBLIGATIONS[TEMPORAL](mutated, depth=2)
    assert not shallow.holds
    assert "no counterexample within 2 steps" in shallow.message and "not inductive" in shallow.message
    assert shallow.trace == ["error [tainted]", "escalate", "disarmed [tainted]"]
    deep = OBLIGATIONS[TEMPORAL](mutated, depth=3)
    assert deep.trace[-1] == "armed" and "3 steps" in deep.message


def test_holding_message_reports_depth_and_invariant(spec: Spec) -> None:
    r = OBLIGATIONS[TEMPORAL](spec, depth=15)
    assert r.holds
    assert "within 15 steps" in r.message and "inductive invariant" in r.message
