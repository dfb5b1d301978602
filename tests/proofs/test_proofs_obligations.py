"""The real spec against every obligation, and how the spec's [invariants] map to them."""

from __future__ import annotations

import dataclasses

import pytest

from beambots.errors import SpecError
from beambots.spec import Invariant, Spec
from beambots_proofs import OBLIGATIONS, ObligationResult, check_all, named_obligations

# The design's obligations, as named in spec/safety.toml's [invariants].
DESIGN_OBLIGATIONS = {
    "totality", "determinism", "no_arm_from_error", "armed_after_error_needs_force_disarm",
    "failed_callbacks_end_in_error", "no_command_while_disarming", "no_arm_while_disarming",
    "no_command_in_error", "force_disarm_only_from_error", "force_disarm_lands_disarmed",
    "topology_down_ends_in_error", "only_arm_enters_armed", "routing_arm_failure_unchanged",
    "routing_disarm_failure_escalates", "routing_failure_after_flip_preserves",
    "all_states_reachable", "disarmed_reachable_from_every_state",
}


def test_every_design_obligation_exists() -> None:
    assert DESIGN_OBLIGATIONS <= set(OBLIGATIONS)


@pytest.mark.parametrize("name", list(OBLIGATIONS))
def test_real_spec_holds(results: dict[str, ObligationResult], name: str) -> None:
    r = results[name]
    assert r.holds, f"{name}: {r.message} {r.trace_text}"
    assert r.trace == []
    assert r.message
    assert r.seconds >= 0


def test_check_all_runs_every_obligation_in_order(results: dict[str, ObligationResult]) -> None:
    assert list(results) == list(OBLIGATIONS)


def test_every_invariant_named_by_the_spec_has_an_obligation(spec: Spec,
                                                            results: dict[str, ObligationResult]) -> None:
    names = [inv.name for inv in spec.invariants]
    assert set(names) == DESIGN_OBLIGATIONS
    assert named_obligations(spec) == names
    assert {n for n, r in results.items() if r.named} == set(names)


def test_obligations_the_spec_does_not_name_still_run(spec: Spec) -> None:
    only_one = dataclasses.replace(spec, invariants=(Invariant("totality", "r"),))
    out = check_all(only_one)
    assert [r.name for r in out] == list(OBLIGATIONS)
    assert [r.name for r in out if r.named] == ["totality"]
    assert all(r.holds for r in out)


def test_unknown_invariant_name_is_a_spec_error(spec: Spec) -> None:
    bad = dataclasses.replace(spec, invariants=spec.invariants + (Invariant("no_flying_pigs", "r"),))
    with pytest.raises(SpecError) as err:
        check_all(bad)
    assert err.value.key == "invariants.no_flying_pigs"
    assert err.value.path == spec.source
    assert "no_flying_pigs" in str(err.value) and "totality" in str(err.value)


def test_one_obligation_can_be_called_on_a_spec(spec: Spec) -> None:
    r = OBLIGATIONS["no_arm_from_error"](spec)
    assert isinstance(r, ObligationResult)
    assert r.name == "no_arm_from_error" and r.holds


@pytest.mark.parametrize("depth", [0, -3])
def test_depth_must_be_positive(spec: Spec, depth: int) -> None:
    with pytest.raises(ValueError, match="depth"):
        check_all(spec, depth=depth)


def test_missing_vocabulary_fails_the_obligation_with_a_reason(spec: Spec) -> None:
    # A spec without the escalate event: its obligation cannot be checked, and says so.
    events = tuple(e for e in spec.events if e.name != "escalate")
    outcomes = {k: v for k, v in spec.outcomes.items() if k[1] != "escalate"}
    smaller = dataclasses.replace(spec, events=events, outcomes=outcomes, invariants=())
    out = {r.name: r for r in check_all(smaller)}
    assert not out["escalate_ends_in_error"].holds
    assert "declares no event 'escalate'" in out["escalate_ends_in_error"].message
    assert out["totality"].holds and out["determinism"].holds


def test_undeclared_state_in_an_outcome_is_a_spec_error(spec: Spec) -> None:
    from beambots.spec import Outcome
    bad = dataclasses.replace(spec, outcomes={**spec.outcomes,
                                              ("armed", "arm"): Outcome("armed", "arm", target="flying")})
    with pytest.raises(SpecError) as err:
        check_all(bad)
    assert err.value.key == "on.armed.arm.to"
