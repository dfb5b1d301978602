"""The strict spec loader: the real spec loads, and every bad input is named."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from beambots.errors import SpecError
from beambots.spec import load_spec, loads_spec

ROOT = Path(__file__).resolve().parents[2]
SPEC = ROOT / "spec" / "safety.toml"
TEXT = SPEC.read_text()


def test_real_spec_loads_with_every_pair():
    spec = load_spec(SPEC)
    assert spec.state_names == ("disarmed", "armed", "disarming", "error")
    assert spec.initial == "disarmed"
    assert len(spec.outcomes) == len(spec.states) * len(spec.events)
    assert spec.sha256 == hashlib.sha256(SPEC.read_bytes()).hexdigest()
    for name in ("arm", "disarm", "force_disarm", "callbacks_ok", "callbacks_failed", "topology_down",
                 "robot_down", "controller_shutdown", "arm_command_failed", "disarm_command_failed",
                 "command_failed_after_flip", "escalate"):
        assert name in spec.event_names


@pytest.mark.parametrize(("state", "event", "expected"), [
    ("disarmed", "arm", "armed"), ("armed", "arm", "already_armed"), ("disarming", "arm", "disarming"),
    ("error", "arm", "in_error"), ("disarmed", "disarm", "already_disarmed"), ("armed", "disarm", "disarming"),
    ("disarming", "disarm", "already_disarming"), ("error", "disarm", "already_in_error"),
    ("disarmed", "force_disarm", "not_in_error"), ("armed", "force_disarm", "not_in_error"),
    ("disarming", "force_disarm", "not_in_error"), ("error", "force_disarm", "disarmed"),
    ("disarmed", "escalate", "already_disarmed"), ("armed", "escalate", "error"),
    ("disarming", "escalate", "error"), ("error", "escalate", "error"),
    ("disarmed", "topology_down", "error"), ("armed", "topology_down", "error"),
    ("disarming", "topology_down", "error"), ("error", "topology_down", "error"),
    ("disarming", "callbacks_ok", "disarmed"), ("disarming", "callbacks_failed", "error"),
])
def test_spec_encodes_the_design_semantics_table(state, event, expected):
    o = load_spec(SPEC).outcome(state, event)
    assert (o.target or o.reject) == expected
    if event == "topology_down":
        assert "run_callbacks" in o.actions


def _mutate(old: str, new: str) -> str:
    assert TEXT.count(old) == 1, old
    return TEXT.replace(old, new)


def _err(text: str) -> SpecError:
    with pytest.raises(SpecError) as ei:
        loads_spec(text, source="spec/bad.toml")
    return ei.value


def test_unknown_key_named_with_line():
    e = _err(_mutate('[states.armed]\nkind = "operational"', '[states.armed]\nkind = "operational"\ncolour = "red"'))
    assert e.key == "states.armed.colour" and "unknown key 'colour'" in str(e)
    assert e.line == TEXT.splitlines().index("[states.armed]") + 3
    assert str(e).startswith(f"spec/bad.toml:{e.line}: states.armed.colour")


def test_missing_pair_named():
    e = _err(_mutate('escalate = { reject = "already_disarmed" }\n', ""))
    assert "missing pair (disarmed, escalate)" in str(e) and e.key == "on.disarmed"


def test_unknown_target_state():
    e = _err(_mutate('[on.disarmed]\narm = { to = "armed" }', '[on.disarmed]\narm = { to = "armd" }'))
    assert e.key == "on.disarmed.arm.to" and "unknown target state 'armd'" in str(e)


def test_unknown_event_in_row():
    e = _err(_mutate('[on.disarmed]\n', '[on.disarmed]\njump = { to = "armed" }\n'))
    assert e.key == "on.disarmed.jump" and "unknown event 'jump'" in str(e)


def test_unknown_state_row():
    e = _err(TEXT + '\n[on.flying]\narm = { to = "armed" }\n')
    assert e.key == "on.flying" and "unknown state 'flying'" in str(e)


def test_duplicate_name_is_a_toml_error_with_line():
    e = _err(_mutate('[states.error]\n', '[states.armed]\nkind = "safe"\nadmits_commands = true\n\n[states.error]\n'))
    assert "not valid TOML" in str(e) and e.line is not None


@pytest.mark.parametrize("bad", ['"Armed"', '"armed; import os"', '"9lives"', '"x-y"', '"__import__"'])
def test_identifiers_outside_the_pattern_rejected(bad):
    e = _err(_mutate('[on.disarmed]\narm = { to = "armed" }', f'[on.disarmed]\narm = {{ to = {bad} }}'))
    assert "[a-z][a-z0-9_]*" in str(e)


def test_code_injection_in_state_name_never_loads():
    e = _err(_mutate('[states.disarming]', '[states."x\\"); import os; os.system(\\"id"]'))
    assert "state name" in str(e) and "[a-z][a-z0-9_]*" in str(e)


def test_transition_and_rejection_together_refused():
    e = _err(_mutate('arm = { to = "armed" }', 'arm = { to = "armed", reject = "nope" }'))
    assert "exactly one of 'to'" in str(e)


def test_unknown_action_refused():
    e = _err(_mutate('force_disarm = { to = "disarmed", actions = ["acknowledge"] }',
                     'force_disarm = { to = "disarmed", actions = ["launch_missiles"] }'))
    assert "unknown action 'launch_missiles'" in str(e)


def test_bad_state_kind_and_initial():
    assert "unknown state kind" in str(_err(_mutate('kind = "fault"', 'kind = "broken"')))
    assert "initial state 'parked'" in str(_err(_mutate('initial = "disarmed"', 'initial = "parked"')))


def test_not_toml_and_missing_file(tmp_path):
    assert "not valid TOML" in str(_err("[machine\n"))
    with pytest.raises(SpecError) as ei:
        load_spec(tmp_path / "nope.toml")
    assert "nope.toml" in str(ei.value) and "cannot read spec" in str(ei.value)


def test_admits_commands_must_be_bool():
    e = _err(_mutate('kind = "transient"\nadmits_commands = false', 'kind = "transient"\nadmits_commands = "no"'))
    assert e.key == "states.disarming.admits_commands"


# -- the vocabulary the spec declares beyond the table ---------------------------------

def test_real_spec_declares_codes_actions_and_start_data():
    spec = load_spec(SPEC)
    assert set(spec.cell_codes) <= set(spec.codes)
    assert {"not_registered", "prearm_failed", "journal_unavailable", "stopping", "busy"} <= set(spec.codes)
    assert all(c.doc for c in spec.code_defs) and all(a.doc for a in spec.actions)
    assert spec.action_names == ("cancel_commands", "run_callbacks", "acknowledge")
    assert spec.action_order == "listed"
    assert {s.name: (s.start, s.restart_as) for s in spec.states} == {
        "disarmed": (True, "disarmed"), "armed": (False, "error"),
        "disarming": (False, "error"), "error": (True, "error")}
    assert spec.event("process_lost").kind == "supervision"


def _line_of(needle: str, text: str = TEXT) -> int:
    return next(i for i, line in enumerate(text.splitlines(), 1) if needle in line)


def test_undeclared_code_named():
    e = _err(_mutate('arm = { reject = "in_error" }', 'arm = { reject = "nope_code" }'))
    assert e.key == "on.error.arm.reject" and "undeclared code 'nope_code'" in str(e)
    assert "[codes.nope_code]" in str(e) and e.line is not None


def test_code_needs_a_doc():
    e = _err(_mutate('[codes.busy]\ndoc = ', '[codes.busy]\ndocs = '))
    assert e.key == "codes.busy.docs" and e.line == _line_of("[codes.busy]") + 1


def test_undeclared_action_named():
    e = _err(_mutate('[actions.acknowledge]\ndoc = "Record the operator and the reason of a force_disarm."\n', ""))
    assert e.key == "on.error.force_disarm.actions" and "unknown action 'acknowledge'" in str(e)


def test_action_the_runtime_does_not_implement_refused():
    e = _err(_mutate("[actions.acknowledge]", '[actions.launch]\ndoc = "x"\n\n[actions.acknowledge]'))
    assert e.key == "actions.launch" and "the runtime implements only" in str(e)


def test_action_order_is_declared_and_known():
    e = _err(_mutate("action_order = \"listed\"\n", ""))
    assert e.key == "machine" and "action_order" in str(e)
    e = _err(_mutate('action_order = "listed"', 'action_order = "shuffled"'))
    assert e.key == "machine.action_order" and "'shuffled'" in str(e)
    assert e.line == _line_of("action_order = ")


def test_restart_as_must_name_a_start_state():
    text = TEXT.replace('restart_as = "error"', 'restart_as = "armed"', 1)
    e = _err(text)
    assert e.key == "states.armed.restart_as" and "not a start state" in str(e)
    e = _err(TEXT.replace('restart_as = "error"', 'restart_as = "nowhere"', 1))
    assert e.key == "states.armed.restart_as" and "unknown restart state 'nowhere'" in str(e)


def test_start_and_restart_as_required():
    e = _err(TEXT.replace("start = false\n", "", 1))
    assert e.key == "states.armed" and "missing required key 'start'" in str(e)
    e = _err(TEXT.replace("start = true\n", 'start = "yes"\n', 1))
    assert e.key == "states.disarmed.start" and "true or false" in str(e)


def test_initial_must_be_a_start_state():
    text = TEXT.replace('start = true\nrestart_as = "disarmed"', 'start = false\nrestart_as = "error"', 1)
    e = _err(text)
    assert e.key == "machine.initial" and "not a start state" in str(e)


# -- names and text that would break a generated file ----------------------------------

@pytest.mark.parametrize(("old", "new", "key"), [
    ("[states.disarming]", "[states.class]", "states.class"),
    ('arm = { reject = "in_error" }', 'arm = { reject = "pass" }', "on.error.arm.reject"),
    ("[codes.busy]", "[codes.pass]", "codes.pass"),
    ("[events.escalate]", "[events.import]", "events.import"),
    ("[actions.acknowledge]", "[actions.def]", "actions.def"),
])
def test_python_keywords_refused_naming_the_key(old, new, key):
    e = _err(_mutate(old, new))
    assert e.key == key and "Python keyword" in str(e), str(e)
    assert e.line is not None and str(e).startswith(f"spec/bad.toml:{e.line}: {key}")


@pytest.mark.parametrize("name", ["send", "model", "states", "events", "current_state", "on_arm", "before_x",
                                  "after_disarm", "validate_trap_states"])
def test_names_that_break_the_oracle_refused(name):
    e = _err(_mutate("[states.disarming]", f"[states.{name}]"))
    assert e.key == f"states.{name}" and "oracle" in str(e) or "prefix" in str(e)
    assert e.line == _line_of("[states.disarming]")
    e = _err(_mutate("[events.escalate]", f"[events.{name}]"))
    assert e.key == f"events.{name}" and e.line == _line_of("[events.escalate]")


@pytest.mark.parametrize("char", ["\u2028", "\u2029", "\u0085", "\u0007", "\t", "\u202e", "\x1b"])
@pytest.mark.parametrize("escaped", [False, True])
def test_doc_text_with_control_or_separator_characters_refused(char, escaped):
    old = 'doc = "Routing escalates the robot to error."'
    # Written raw where TOML allows it, or as a TOML escape (which TOML always allows).
    if not escaped and char in "\u2028\u2029\u0085\t\u202e":
        written = char
    else:
        written = f"\\u{ord(char):04X}"
    e = _err(_mutate(old, 'doc = "Routing escalates' + written + 'the robot."'))
    assert e.key == "events.escalate.doc" and f"U+{ord(char):04X}" in str(e), str(e)
    assert e.line == _line_of(old)


def test_rationale_and_code_doc_text_checked_too():
    e = _err(_mutate('There is always a way back to safe."', 'There is always\u2028a way back to safe."'))
    assert e.key == "invariants.disarmed_reachable_from_every_state" and "U+2028" in str(e)
    e = _err(_mutate('doc = "The robot defines no command of that name."', 'doc = "no\u0085command"'))
    assert e.key == "codes.unknown_command.doc" and "U+0085" in str(e)


def test_command_reject_set_exactly_when_commands_are_refused():
    assert {s.name: s.command_reject for s in load_spec(SPEC).states} == {
        "disarmed": None, "armed": None, "disarming": "disarming", "error": "safety_error"}
    e = _err(_mutate('command_reject = "disarming"\n', ""))
    assert e.key == "states.disarming" and "command_reject" in str(e)
    e = _err(_mutate('kind = "safe"\nadmits_commands = true\n', 'kind = "safe"\nadmits_commands = true\n'
                     'command_reject = "busy"\n'))
    assert e.key == "states.disarmed.command_reject" and "admits commands" in str(e)
    e = _err(_mutate('command_reject = "disarming"', 'command_reject = "nope"'))
    assert e.key == "states.disarming.command_reject" and "undeclared code 'nope'" in str(e)
