"""The docs' state diagram is the generated one, and the README leads with the two commands."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_concepts_diagram_is_the_generated_mermaid():
    mmd = (ROOT / "src/beambots/_generated/safety.mmd").read_text()
    doc = (ROOT / "docs/concepts.md").read_text()
    assert f"```mermaid\n{mmd}```" in doc, (
        "docs/concepts.md's diagram differs from src/beambots/_generated/safety.mmd: copy the generated "
        "file into the ```mermaid block")


def test_readme_starts_with_the_two_commands():
    head = "\n".join((ROOT / "README.md").read_text().splitlines()[:15])
    assert "make verify" in head and "make test" in head
