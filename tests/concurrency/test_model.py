"""The concurrency model (proofs/concurrency/): finds the old races, holds on the new protocol.

Each race of the old protocol is asserted found, from its requests alone, and its
shortest interleaving printed as a readable trace (``pytest -s`` shows it; a miss
puts it in the failure message). The new protocol is checked over every
combination of up to three requests. Removing any one safeguard from the new
protocol must break the invariant it protects, so no invariant is vacuous.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from beambots_proofs.concurrency import (
    GUARDIAN,
    INVARIANTS,
    KINDS,
    OPEN,
    RACES,
    SAFEGUARDS,
    Protocol,
    check,
    combinations,
    explore,
    explore_race,
)
from beambots_proofs.concurrency._claim import INVARIANTS as CLAIM_INVARIANTS
from beambots_proofs.concurrency._claim import ClaimModel, check_claim


def assert_found(race, *, new: bool, hint: str) -> None:
    """Every invariant ``race`` names is broken on that protocol; print each trace."""
    res = explore_race(race, new=new)
    for inv in sorted(race.broken):
        assert inv in res.findings, f"{race.name}: {inv} not broken ({hint})"
        print(f"\n{race.name}: {race.summary}\n{res.findings[inv].render()}")


@pytest.mark.parametrize("race", RACES, ids=lambda r: r.name)
def test_the_model_finds_each_race_of_the_old_protocol(race):
    assert_found(race, new=False, hint=race.summary)


@pytest.mark.parametrize("race", RACES, ids=lambda r: r.name)
def test_the_new_protocol_closes_each_race(race):
    assert explore_race(race, new=True).findings == {}


@pytest.mark.parametrize("fast", [True, False], ids=["disarm-flips-on-the-caller-thread", "disarm-works-first"])
def test_the_new_protocol_holds_for_every_interleaving_of_up_to_three_requests(fast):
    # fast: the built-in Disarm's fast path (N5); not fast: a handler that works
    # before its flip keeps the command-thread order. Both must hold.
    report = check(new=True, fast=fast)
    print("\n" + report.render())
    assert report.combinations == len(combinations(3)) == 8 + 36 + 120
    assert report.findings == {}, report.render()
    assert report.interleavings > 1000  # it really explored: thousands of complete runs


def test_the_fast_routed_disarm_flips_on_the_callers_thread_before_any_command_thread():
    # The routed disarm alone, to its end: the flip's steps run on the caller's
    # thread (tid == pid), the command thread starts only after the flip committed.
    proto = Protocol(("routed_disarm",), new=True, starts=("armed",))
    g = next(iter(proto.initial()))
    seen = []
    while True:
        moves = list(proto.successors(g))
        if not moves:
            break
        label, g = moves[0]
        p = g[1][0]
        seen.append((label, p.thread, g[0].state))
    labels = [label for label, _, _ in seen]
    flip = next(i for i, label in enumerate(labels) if "run 1 starts" in label)
    started = next(i for i, label in enumerate(labels) if "the command thread starts" in label)
    assert flip < started, labels
    assert all(thread == "main" for _, thread, _ in seen[:started]), seen
    assert g[1][0].code == "ok" and g[0].state == "disarmed"
    slow = Protocol(("routed_disarm",), new=True, fast=False, starts=("armed",))
    g = next(iter(slow.initial()))
    labels = []
    while (moves := list(slow.successors(g))):
        label, g = moves[0]
        labels.append((label, g[1][0].thread))
    # Without the fast path the flip is made on the command thread.
    assert any("run 1 starts" in label and thread == "cmd" for label, thread in labels), labels


def test_the_old_protocol_breaks_exactly_the_invariants_of_its_known_races():
    report = check(new=False)
    print("\n" + report.render().split("\n")[0])
    concurrent = [r for r in RACES if GUARDIAN not in r.kinds]
    assert set(report.findings) == set().union(*(r.broken for r in concurrent)), report.render()


def test_when_the_robot_process_is_lost_the_new_protocol_breaks_only_the_open_findings():
    # An open finding (OPEN) is asserted found here; once fixed it moves to RACES.
    old = check(new=False, guardian=True)
    assert "commits_follow_the_table" in old.findings
    for fast in (True, False):
        new = check(new=True, guardian=True, fast=fast)
        print("\n" + old.render().split("\n")[0] + "\n" + new.render())
        assert set(new.findings) == set().union(*(f.broken for f in OPEN)), new.render()


@pytest.mark.parametrize("safeguard", sorted(SAFEGUARDS))
def test_every_invariant_can_fail_without_its_safeguard(safeguard):
    inv = SAFEGUARDS[safeguard]
    hits = [kinds for kinds in combinations(2) + combinations(2, guardian=True)
            if inv in explore(Protocol(kinds, new=True, without={safeguard})).findings]
    assert hits, f"removing {safeguard} should break {inv}"


def test_every_invariant_is_shown_breakable_by_a_race_or_a_removed_safeguard():
    shown = set(SAFEGUARDS.values()).union(*(r.broken for r in RACES))
    assert shown == set(INVARIANTS)


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="unknown request kind"):
        Protocol(("arm", "dance"), new=True)
    with pytest.raises(ValueError, match="unknown safeguard"):
        Protocol(("arm",), new=True, without={"seatbelt"})
    with pytest.raises(ValueError, match="fast path"):
        Protocol(("routed_disarm",), new=False, fast=True)
    assert len(KINDS) == 8


def test_the_snippet_in_docs_concurrency_runs():
    doc = (Path(__file__).resolve().parents[2] / "docs" / "concurrency.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", doc, flags=re.S)
    assert blocks, "docs/concurrency.md should carry a runnable python snippet"
    for block in blocks:
        exec(compile(block, "docs/concurrency.md", "exec"), {})


# ------------------------------------------------------------------ a late disarm's two runners
def test_the_old_shared_guardian_protocol_let_two_runners_drive_one_disarm():
    """The gap the claim closes: a shared guardian that accepts between the robot's
    kernel deadline and its close runs the callbacks while the robot runs them too."""
    res = check_claim("shared_old")
    assert set(res.findings) == {"never_two_runners_at_once", "twice_only_after_a_death"}
    trace = res.findings["never_two_runners_at_once"].trace
    print("\n" + res.findings["never_two_runners_at_once"].render())
    assert trace == ["guardian reads the request", "guardian sends accepted", "robot's acknowledgement deadline passes",
                     "robot closes the connection, runs them in-process"]


def test_the_claim_alone_let_the_guardians_own_run_go_beside_the_robots():
    """What the first claim protocol missed (an attacker session found it on the real
    code): the guardian's run for a robot it found lost, beside the robot's in-process
    run of a request it took back. The drive lock closes it."""
    res = check_claim("shared_claim")
    assert set(res.findings) == {"never_two_runners_at_once"}
    print("\n" + res.findings["never_two_runners_at_once"].render())
    assert "guardian runs the callbacks for the lost robot" in res.findings["never_two_runners_at_once"].trace


@pytest.mark.parametrize("mode", ["spawned", "shared_lock"])
def test_a_late_disarm_has_one_runner_at_a_time_and_always_ends(mode):
    res = check_claim(mode)
    assert res.findings == {}
    assert res.finals > 5  # not vacuous: several ways to end (reported, run in-process, failed)


def test_each_claim_invariant_can_fail():
    """No invariant of the late-disarm model is vacuous: each is broken by a protocol
    that leaves out one step of the claim."""

    class AcceptsBeforeTaking(ClaimModel):  # the guardian says accepted without the byte
        def _guardian(self, s):
            if s.g == "pending":
                yield "guardian reads the request (takes no claim)", s._replace(g="took")
            else:
                yield from super()._guardian(s)

    class ReportsWithoutWaiting(ClaimModel):  # the robot takes a result that never came
        def _robot(self, s):
            if s.r == "wait_taken":
                yield "robot takes a result it never read", s._replace(r="done_guardian")
            else:
                yield from super()._robot(s)

    class WaitsForever(ClaimModel):  # no answer deadline once the claim is lost
        def _robot(self, s):
            for label, t in super()._robot(s):
                if not label.startswith("robot's answer deadline passes: every callback failed"):
                    yield label, t

    broken = set()
    for model in (AcceptsBeforeTaking("shared_lock"), ReportsWithoutWaiting("shared_lock"),
                  WaitsForever("shared_lock")):
        broken |= set(explore(model).findings)
    assert broken == set(CLAIM_INVARIANTS)


def test_a_claim_model_of_an_unknown_mode_is_refused_by_name():
    with pytest.raises(ValueError, match="unknown mode 'shared'; expected one of"):
        ClaimModel("shared")
