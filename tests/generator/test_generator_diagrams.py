"""The documents: SCXML, Mermaid and the Markdown table each carry the whole spec."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

from beambots_generator import render_all

SCXML_NS = "{http://www.w3.org/2005/07/scxml}"


def test_scxml_has_one_transition_per_accepted_pair(spec):
    root = ET.fromstring(render_all(spec)["safety.scxml"].encode("utf-8"))
    assert root.tag == f"{SCXML_NS}scxml"
    assert root.get("initial") == spec.initial and root.get("name") == spec.name
    states = root.findall(f"{SCXML_NS}state")
    assert [s.get("id") for s in states] == list(spec.state_names)
    found = [(s.get("id"), t.get("event"), t.get("target"))
             for s in states for t in s.findall(f"{SCXML_NS}transition")]
    want = [(o.source, o.event, o.target) for o in spec.transitions()]
    assert found == want
    assert len(found) == sum(1 for o in spec.outcomes.values() if o.reject is None)


def test_mermaid_draws_every_transition_and_marks_self_loops(spec):
    lines = [line.strip() for line in render_all(spec)["safety.mmd"].splitlines()]
    assert lines[2] == "stateDiagram-v2"
    assert f"[*] --> {spec.initial}" in lines
    notes = {}
    for i, line in enumerate(lines):
        if line.startswith("note right of "):
            notes[line.removeprefix("note right of ")] = lines[i + 1]
    for o in spec.transitions():
        label = o.event + (f" / {', '.join(o.actions)}" if o.actions else "")
        if o.target == o.source:
            assert label in notes[o.source].removeprefix("stays on: ").split("; "), o
        else:
            assert f"{o.source} --> {o.target} : {label}" in lines, o
    edges = [line for line in lines if re.match(r"[a-z_]+ --> [a-z_]+ : ", line)]
    assert len(edges) == sum(1 for o in spec.transitions() if o.target != o.source)


def test_markdown_table_has_every_cell_admission_and_invariant(spec):
    table = render_all(spec)["safety_table.md"]
    rows = {}
    for line in table.splitlines():
        m = re.match(r"\| `([a-z_]+)` \| ([a-z]+) \| (yes|no) \|(.*)\|$", line)
        if m:
            rows[m.group(1)] = (m.group(2), m.group(3), [c.strip() for c in m.group(4).split("|")])
    assert list(rows) == list(spec.state_names)
    header = next(line for line in table.splitlines() if line.startswith("| state |"))
    assert [c.strip() for c in header.strip("|").split("|")][3:] == list(spec.event_names)
    for s in spec.states:
        kind, admits, cells = rows[s.name]
        assert (kind, admits) == (s.kind, "yes" if s.admits_commands else "no")
        for e, cell in zip(spec.event_names, cells, strict=True):
            o = spec.outcome(s.name, e)
            if o.reject:
                assert cell == f"✗ `{o.reject}`"
            else:
                actions = f" [{', '.join(o.actions)}]" if o.actions else ""
                assert cell == f"→ `{o.target}`{actions}"
    for inv in spec.invariants:
        assert f"- `{inv.name}`: {inv.rationale}" in table
