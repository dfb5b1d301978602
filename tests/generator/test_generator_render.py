"""render_all: determinism, headers, and the identifier / escaping defences."""

from __future__ import annotations

import dataclasses
import json
import re
import xml.etree.ElementTree as ET

import pytest

from beambots.errors import SpecError
from beambots.spec import load_spec, loads_spec
from beambots_generator import FILES, render_all, spec_label

HEADER = re.compile(r"Generated from (\S+) sha256:([0-9a-f]{64}) — do not edit")


def test_render_covers_every_file_in_order(spec):
    assert list(render_all(spec)) == list(FILES)


def test_render_is_deterministic(spec):
    first = render_all(spec)
    second = render_all(load_spec(spec.source))
    assert first == second
    assert all(text.endswith("\n") for text in first.values())


def test_copy_at_another_path_renders_the_same_bytes(spec, spec_text, tmp_path):
    elsewhere = tmp_path / "deep" / "copy"
    elsewhere.mkdir(parents=True)
    copy = elsewhere / "safety.toml"
    copy.write_text(spec_text, encoding="utf-8")
    rendered = render_all(load_spec(copy))
    # Nothing in the output may depend on where the file or the checkout lives.
    assert rendered == render_all(spec)
    for text in rendered.values():
        assert str(tmp_path) not in text
        assert str(spec_label(spec)) in text


def test_relative_and_absolute_spec_paths_render_alike(spec, monkeypatch):
    from beambots_generator import DEFAULT_SPEC

    monkeypatch.chdir(DEFAULT_SPEC.parent.parent)
    assert render_all(load_spec("spec/safety.toml")) == render_all(load_spec(DEFAULT_SPEC))


def test_every_header_names_the_spec_and_its_sha256(spec):
    for name, text in render_all(spec).items():
        head = "\n".join(text.splitlines()[:2])
        match = HEADER.search(head)
        assert match, f"{name} has no generated header"
        assert match.group(1) == "spec/safety.toml"
        assert match.group(2) == spec.sha256
    machine = render_all(spec)["safety_machine.py"]
    assert machine.splitlines()[0] == (
        f"# Generated from spec/safety.toml sha256:{spec.sha256} — do not edit")
    assert f'SPEC_SHA256 = "{spec.sha256}"' in machine


def test_sha256_changes_with_the_spec_bytes(spec, spec_text):
    edited = loads_spec(spec_text + "\n# a trailing comment changes the bytes\n",
                        source="spec/safety.toml")
    assert edited.sha256 != spec.sha256
    assert f"sha256:{edited.sha256}" in render_all(edited)["safety_machine.py"]


@pytest.mark.parametrize("bad", ["Armed", "arm-ed", "class", "x; import os", ""])
def test_a_state_name_unfit_for_code_is_refused(spec, bad):
    states = (dataclasses.replace(spec.states[0], name=bad), *spec.states[1:])
    old = spec.states[0].name
    outcomes = {((bad if s == old else s), e): dataclasses.replace(
                    o, source=bad if o.source == old else o.source,
                    target=bad if o.target == old else o.target)
                for (s, e), o in spec.outcomes.items()}
    hacked = dataclasses.replace(spec, states=states, outcomes=outcomes,
                                 initial=bad if spec.initial == old else spec.initial)
    with pytest.raises(SpecError, match=re.escape(repr(bad))):
        render_all(hacked)


def test_an_event_name_that_is_a_python_keyword_is_refused(spec_text):
    # The loader admits it ([a-z][a-z0-9_]*), the oracle could not declare it.
    text = spec_text.replace("[events.escalate]", "[events.pass]").replace(
        "escalate = {", "pass = {")
    with pytest.raises(SpecError, match="'pass'.*Python keyword"):
        render_all(loads_spec(text, source="spec/safety.toml"))


def test_a_hand_built_spec_without_sha256_is_refused(spec):
    with pytest.raises(SpecError, match="sha256"):
        render_all(dataclasses.replace(spec, sha256=""))


def _with_machine_doc(spec_text: str, doc: str) -> dict[str, str]:
    anchor = 'doc = "Per-robot safety state: whether hardware may move."'
    assert spec_text.count(anchor) == 1
    # A JSON string of ASCII text is a valid TOML basic string.
    text = spec_text.replace(anchor, f"doc = {json.dumps(doc)}")
    return render_all(loads_spec(text, source="spec/safety.toml"))


def test_free_text_is_escaped_in_xml_and_markdown(spec_text):
    nasty = 'a <b> & "c" -- d | e'
    rendered = _with_machine_doc(spec_text, nasty)
    scxml = rendered["safety.scxml"]
    ET.fromstring(scxml.encode("utf-8"))  # still well-formed XML
    assert "&lt;b&gt; &amp;" in scxml and "<b>" not in scxml and "-- d" not in scxml
    assert r'a \<b\> & "c" -- d \| e' in rendered["safety_table.md"]


def test_free_text_cannot_break_out_of_a_python_docstring(spec_text, run_source):
    nasty = 'ends here """; import os; x = """ and a trailing backslash \\'
    module = run_source(_with_machine_doc(spec_text, nasty)["safety_machine.py"], "nasty")
    assert not hasattr(module, "os") and not hasattr(module, "x")
    assert " ".join(nasty.split()) in " ".join(module.__doc__.split())


def test_oracle_reserved_names_cover_python_statemachine():
    # The loader refuses these as state/event names; a new python-statemachine attribute
    # missing from the list would let a spec break the oracle again.
    from statemachine import State, StateMachine

    from beambots.spec import ORACLE_RESERVED

    class Probe(StateMachine):
        validate_disconnected_states = False
        validate_trap_states = False
        a = State(initial=True)
        b = State(final=True)
        go = a.to(b)

    probe = Probe()
    public = {n for n in {*dir(Probe), *dir(probe), *vars(probe)} if n[:1].islower()} - {"a", "b", "go"}
    assert public <= ORACLE_RESERVED, sorted(public - ORACLE_RESERVED)


def test_every_state_kind_renders_even_when_empty(mutate, run_source):
    # No transient state: the per-kind set is empty, and the module still imports.
    mutated = mutate(('kind = "transient"', 'kind = "fault"'))
    module = run_source(render_all(mutated)["safety_machine.py"], "no_transient")
    assert module.TRANSIENT_STATES == frozenset()
    assert module.SafetyState.DISARMING in module.FAULT_STATES
