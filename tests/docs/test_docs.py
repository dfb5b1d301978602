"""The docs' state diagram is the generated one, and the README leads with the two commands."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_concepts_links_the_generated_machine_instead_of_copying_it():
    doc = (ROOT / "docs/concepts.md").read_text()
    # A hand copy drifts on the next spec change; the page links the generated files.
    assert "```mermaid" not in doc and "stateDiagram" not in doc
    for name in ("safety_table.md", "safety.mmd"):
        link = f"](../src/beambots/_generated/{name})"
        assert link in doc, f"docs/concepts.md must link {name}"
        assert (ROOT / "src/beambots/_generated" / name).is_file()


def test_readme_starts_with_the_two_commands():
    head = "\n".join((ROOT / "README.md").read_text().splitlines()[:15])
    assert "make verify" in head and "make test" in head
