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
