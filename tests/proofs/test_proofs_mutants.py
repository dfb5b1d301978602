"""The mutation catalogue: every mutant is caught, by the obligations we expect, with a
trace that starts at the initial state and ends with the violating step."""

from __future__ import annotations

import dataclasses

import pytest

from beambots.spec import Spec
from beambots_proofs import MUTANTS, NO_OUTCOME, MutationReport, ObligationResult, check_all, mutation_score
from beambots_proofs.mutants import Mutant, MutantNotApplicable

# mutant -> obligations that must (at least) catch it.
EXPECTED: dict[str, set[str]] = {
    "arm_from_error": {"no_arm_from_error", "armed_after_error_needs_force_disarm"},
    "arm_in_error_is_noop": {"no_arm_from_error"},
    "callbacks_failed_to_disarmed": {"failed_callbacks_end_in_error"},
    "callbacks_failed_rejected": {"failed_callbacks_end_in_error"},
    "disarming_admits_commands": {"no_command_while_disarming"},
    "error_admits_commands": {"no_command_in_error"},
    "missing_pair": {"totality"},
    "duplicated_pair": {"totality", "determinism"},
    "ambiguous_pair": {"determinism", "no_arm_from_error"},
    "force_disarm_from_armed": {"force_disarm_only_from_error"},
    "force_disarm_lands_armed": {"force_disarm_lands_disarmed", "only_arm_enters_armed"},
    "force_disarm_rejected_in_error": {"force_disarm_lands_disarmed", "disarmed_reachable_from_every_state"},
    "topology_down_to_disarmed": {"topology_down_ends_in_error", "failed_callbacks_end_in_error"},
    "topology_down_without_callbacks": {"topology_down_ends_in_error"},
    "topology_down_rejected_in_disarmed": {"topology_down_ends_in_error"},
    "escalate_armed_to_disarmed": {"escalate_ends_in_error", "disarmed_only_after_callbacks_or_acknowledge"},
    "escalate_error_to_armed": {"armed_after_error_needs_force_disarm", "only_arm_enters_armed"},
    "escalate_disarming_to_disarmed": {"escalate_ends_in_error"},
    "escalate_error_to_disarmed": {"armed_after_error_needs_force_disarm"},
    "arm_command_failed_to_error": {"routing_arm_failure_unchanged"},
    "disarm_command_failed_to_disarmed": {"routing_disarm_failure_escalates"},
    "command_failed_after_flip_to_disarmed": {"routing_failure_after_flip_preserves"},
    "disarm_from_disarming_to_armed": {"only_arm_enters_armed"},
    "arm_from_disarming": {"no_arm_while_disarming"},
    "callbacks_ok_to_armed": {"only_arm_enters_armed"},
    "callbacks_ok_clears_error": {"armed_after_error_needs_force_disarm",
                                  "disarmed_only_after_callbacks_or_acknowledge"},
    "disarmed_unreachable": {"disarmed_reachable_from_every_state"},
    "disarming_unreachable": {"all_states_reachable"},
    "arm_rejected_in_disarmed": {"all_states_reachable"},
    "disarm_skips_callbacks": {"disarming_runs_callbacks"},
    "disarm_straight_to_disarmed": {"failed_callbacks_end_in_error"},
    "disarm_rejected_in_armed": {"armed_stops_run_callbacks"},
    "shutdown_leaves_armed": {"armed_stops_run_callbacks"},
    "robot_down_to_disarmed": {"failed_callbacks_end_in_error"},
    "initial_armed": {"initial_is_safe"},
}

# Obligations whose failure has no trace: nothing reaches the missing state.
NO_TRACE = {"all_states_reachable"}
# Obligations about declarations, not runs: their failure names the declaration.
DECLARATIONS = {"closed_vocabulary", "start_states_are_safe_or_fault", "unclean_stop_restarts_in_error"}


def _failures(mutation: MutationReport, name: str) -> dict[str, ObligationResult]:
    row = next(r for r in mutation.rows if r.mutant == name)
    return {r.name: r for r in row.failures}


def test_catalogue_is_large_and_named_uniquely() -> None:
    names = [m.name for m in MUTANTS]
    assert len(names) >= 24
    assert len(set(names)) == len(names)
    assert set(names) == set(EXPECTED)
    assert all(isinstance(m, Mutant) and m.doc for m in MUTANTS)


def test_mutation_score_is_perfect(mutation: MutationReport) -> None:
    assert mutation.baseline_failures == []
    assert mutation.skipped == []
    assert mutation.total == len(MUTANTS)
    assert mutation.killed == mutation.total, mutation.survivors
    assert mutation.survivors == []
    assert mutation.perfect


@pytest.mark.parametrize("name", list(EXPECTED))
def test_mutant_is_caught_by_the_expected_obligations(mutation: MutationReport, name: str) -> None:
    failed = _failures(mutation, name)
    assert EXPECTED[name] <= set(failed), f"{name} caught only by {sorted(failed)}"


@pytest.mark.parametrize("name", list(EXPECTED))
def test_counterexample_starts_at_initial_and_explains(spec: Spec, mutation: MutationReport, name: str) -> None:
    mutant = next(m for m in MUTANTS if m.name == name)
    initial = mutant(spec).initial
    for r in _failures(mutation, name).values():
        assert r.message, r.name
        if r.name in NO_TRACE or r.vacuous:
            assert r.trace == []
            continue
        if r.name in DECLARATIONS:
            continue
        assert r.trace[0] == initial, (r.name, r.trace)
        assert len(r.trace) % 2 == 1, (r.name, r.trace)
        assert r.trace_text.startswith(initial)


def _last_step(r: ObligationResult) -> tuple[str, str, str]:
    return r.trace[-3], r.trace[-2], r.trace[-1]


@pytest.mark.parametrize(("mutant", "obligation", "step"), [
    ("arm_from_error", "no_arm_from_error", ("error", "arm", "armed")),
    ("arm_in_error_is_noop", "no_arm_from_error", ("error", "arm", "error")),
    ("callbacks_failed_to_disarmed", "failed_callbacks_end_in_error",
     ("disarming", "callbacks_failed", "disarmed")),
    ("callbacks_failed_rejected", "failed_callbacks_end_in_error",
     ("disarming", "callbacks_failed", "rejected:no_disarm_in_progress")),
    ("disarming_admits_commands", "no_command_while_disarming", ("disarming", "command", "admitted")),
    ("missing_pair", "totality", ("armed", "escalate", NO_OUTCOME)),
    ("duplicated_pair", "totality", ("armed", "arm", NO_OUTCOME)),
    ("duplicated_pair", "determinism", ("armed", "disarm", "disarming | disarming")),
    ("force_disarm_from_armed", "force_disarm_only_from_error", ("armed", "force_disarm", "disarmed")),
    ("force_disarm_lands_armed", "force_disarm_lands_disarmed", ("error", "force_disarm", "armed")),
    ("topology_down_to_disarmed", "topology_down_ends_in_error", ("armed", "topology_down", "disarmed")),
    ("topology_down_without_callbacks", "topology_down_ends_in_error", ("armed", "topology_down", "error")),
    ("arm_command_failed_to_error", "routing_arm_failure_unchanged",
     ("disarmed", "arm_command_failed", "error")),
    ("disarm_command_failed_to_disarmed", "routing_disarm_failure_escalates",
     ("armed", "disarm_command_failed", "disarmed")),
    ("command_failed_after_flip_to_disarmed", "routing_failure_after_flip_preserves",
     ("armed", "command_failed_after_flip", "disarmed")),
    ("disarm_from_disarming_to_armed", "only_arm_enters_armed", ("disarming", "disarm", "armed")),
    ("arm_from_disarming", "no_arm_while_disarming", ("disarming", "arm", "armed")),
    ("escalate_armed_to_disarmed", "escalate_ends_in_error", ("armed", "escalate", "disarmed")),
    ("disarm_rejected_in_armed", "armed_stops_run_callbacks", ("armed", "disarm", "rejected:already_armed")),
])
def test_last_step_shows_the_violation(mutation: MutationReport, mutant: str, obligation: str,
                                       step: tuple[str, str, str]) -> None:
    r = _failures(mutation, mutant)[obligation]
    assert _last_step(r) == step, r.trace_text
    assert step[0] in r.message and step[1] in r.message


@pytest.mark.parametrize("mutant", ["arm_from_error", "escalate_error_to_armed", "escalate_error_to_disarmed",
                                    "callbacks_ok_clears_error"])
def test_temporal_trace_is_armed_after_error_without_force_disarm(mutation: MutationReport, mutant: str) -> None:
    r = _failures(mutation, mutant)["armed_after_error_needs_force_disarm"]
    states, events = r.trace[0::2], r.trace[1::2]
    assert states[-1] == "armed"
    first_err = states.index("error")
    assert "force_disarm" not in events[first_err:]
    assert "no force_disarm" in r.message


def test_escalate_error_to_disarmed_needs_three_steps(mutation: MutationReport) -> None:
    # The shortest counterexample goes the long way round: error -> disarmed -> armed.
    r = _failures(mutation, "escalate_error_to_disarmed")["armed_after_error_needs_force_disarm"]
    assert r.trace == ["disarmed", "topology_down", "error", "escalate", "disarmed", "arm", "armed"]


def test_unreachable_state_is_named(mutation: MutationReport) -> None:
    r = _failures(mutation, "disarming_unreachable")["all_states_reachable"]
    assert "reaches disarming" in r.message and "reachable: disarmed, armed, error" in r.message


def test_stuck_state_has_a_trace_to_it(mutation: MutationReport) -> None:
    r = _failures(mutation, "disarmed_unreachable")["disarmed_reachable_from_every_state"]
    assert r.trace == ["disarmed", "arm", "armed"]
    assert "from 'armed'" in r.message and "stuck: armed, disarming, error" in r.message


def test_mutants_do_not_touch_the_original(spec: Spec) -> None:
    before = dict(spec.outcomes), spec.states, spec.initial
    for m in MUTANTS:
        mutated = m(spec)
        assert mutated is not spec
    assert (dict(spec.outcomes), spec.states, spec.initial) == before


def test_every_mutant_differs_from_the_spec(spec: Spec) -> None:
    for m in MUTANTS:
        mutated = m(spec)
        assert (mutated.outcomes, mutated.states, mutated.initial) != (spec.outcomes, spec.states, spec.initial), m.name


def test_a_failing_baseline_is_reported_first_and_does_not_count(spec: Spec) -> None:
    broken = next(m for m in MUTANTS if m.name == "arm_from_error")(spec)
    report = mutation_score(broken, mutants=[m for m in MUTANTS if m.name in {"arm_in_error_is_noop",
                                                                            "missing_pair"}])
    assert set(report.baseline_failures) == {"no_arm_from_error", "armed_after_error_needs_force_disarm",
                                             "public_rejection_codes"}
    assert not report.perfect
    rows = {r.mutant: r.killed_by for r in report.rows}
    # no_arm_from_error already fails on the baseline, so it kills nothing here.
    assert "no_arm_from_error" not in rows["arm_in_error_is_noop"]
    assert "totality" in rows["missing_pair"]


def test_a_mutant_that_does_not_apply_is_skipped(spec: Spec) -> None:
    events = tuple(e for e in spec.events if e.name != "robot_down")
    outcomes = {k: v for k, v in spec.outcomes.items() if k[1] != "robot_down"}
    smaller = dataclasses.replace(spec, events=events, outcomes=outcomes)
    only = [m for m in MUTANTS if m.name in {"robot_down_to_disarmed", "arm_from_error"}]
    report = mutation_score(smaller, mutants=only)
    assert [name for name, _ in report.skipped] == ["robot_down_to_disarmed"]
    assert report.total == 1 and report.killed == 1
    robot_down = next(m for m in only if m.name == "robot_down_to_disarmed")
    with pytest.raises(MutantNotApplicable, match="robot_down"):
        robot_down(smaller)


def test_mutant_results_agree_with_check_all(spec: Spec, mutation: MutationReport) -> None:
    # The report's rows are exactly what check_all says on the mutated spec.
    m = next(m for m in MUTANTS if m.name == "duplicated_pair")
    direct = {r.name for r in check_all(m(spec)) if not r.holds}
    assert set(_failures(mutation, "duplicated_pair")) == direct
