"""The reviewed list of harmless mutants (``spec/equivalent-mutants.toml``) and the
gate that compares it with a systematic score.

The file lives beside the spec; each entry groups mutant ids under one reason a
reviewer wrote::

    [[equivalent]]
    reason = "error admits no command, so there is nothing to cancel."
    mutants = ["on.error.escalate:+cancel_commands", "on.error.topology_down:+cancel_commands"]

A survivor of the systematic mutation that the file does not list fails ``verify``; a
listed id that is now killed (or no longer generated) is reported as *stale*. An empty
reason, or one still starting with ``TODO``, is refused: the candidates that
``beambots verify --list-survivors`` prints carry such a placeholder, so they cannot
be committed without review.
"""

from __future__ import annotations

import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from beambots.errors import SpecError

from ._systematic import Kill, SystematicScore

FILE_NAME = "equivalent-mutants.toml"
PLACEHOLDER = "TODO: say why this edit cannot make the robot less safe, or add an obligation that kills it"


def equivalents_path(spec_path: str | Path) -> Path:
    """The reviewed list beside ``spec_path``."""
    return Path(spec_path).resolve().parent / FILE_NAME


@dataclass(frozen=True)
class Equivalents:
    """Mutant id → its reviewed reason.

    Attributes:
        path: the file read (None: no file, nothing listed).
        reasons: every listed id with the reason of its entry.
    """

    path: Path | None
    reasons: dict[str, str] = field(default_factory=dict)


def _line_of(text: str, needle: str) -> int | None:
    for i, line in enumerate(text.splitlines(), 1):
        if needle in line:
            return i
    return None


def load_equivalents(path: str | Path) -> Equivalents:
    """Read and check the reviewed list; a missing file lists nothing.

    Raises:
        SpecError: not TOML, an unknown key, an entry without a real reason or without
            mutants, or an id listed twice (the message names file, key and line).
    """
    p = Path(path)
    if not p.is_file():
        return Equivalents(None, {})
    text = p.read_text(encoding="utf-8")
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"not valid TOML: {exc}", path=str(p)) from exc
    unknown = sorted(set(doc) - {"equivalent"})
    if unknown:
        raise SpecError(f"unknown key {unknown[0]!r} (expected [[equivalent]] entries)", path=str(p),
                        key=unknown[0], line=_line_of(text, unknown[0]))
    entries = doc.get("equivalent", [])
    if not isinstance(entries, list):
        raise SpecError("'equivalent' must be an array of tables ([[equivalent]])", path=str(p), key="equivalent")
    reasons: dict[str, str] = {}
    for i, entry in enumerate(entries):
        key = f"equivalent[{i}]"
        if not isinstance(entry, dict) or set(entry) != {"reason", "mutants"}:
            raise SpecError("each [[equivalent]] entry has exactly the keys 'reason' and 'mutants'",
                            path=str(p), key=key)
        reason, mutants = entry["reason"], entry["mutants"]
        if not isinstance(reason, str) or not reason.strip() or reason.strip().upper().startswith("TODO"):
            raise SpecError("reason is not a reviewed sentence: say why these edits cannot make the robot "
                            "less safe", path=str(p), key=f"{key}.reason",
                            line=_line_of(text, reason) if isinstance(reason, str) and reason else None)
        if not isinstance(mutants, list) or not mutants or not all(isinstance(m, str) for m in mutants):
            raise SpecError("mutants must be a non-empty list of mutant ids", path=str(p), key=f"{key}.mutants")
        for m in mutants:
            if m in reasons:
                raise SpecError(f"mutant {m!r} is listed twice", path=str(p), key=f"{key}.mutants",
                                line=_line_of(text, f'"{m}"'))
            reasons[m] = reason.strip()
    return Equivalents(p, reasons)


@dataclass(frozen=True)
class Gate:
    """A systematic score judged against the reviewed list.

    Attributes:
        score: the systematic score.
        equivalent: survivors the list explains.
        unlisted: survivors the list does not explain (each fails ``verify``).
        stale: ``(id, why)`` for listed ids that are killed now or not generated.
    """

    score: SystematicScore
    equivalent: list[Kill]
    unlisted: list[Kill]
    stale: list[tuple[str, str]]

    @property
    def ok(self) -> bool:
        """Every obligation held on the spec and every survivor is explained."""
        return not self.score.baseline_failures and not self.unlisted


def judge(score: SystematicScore, listed: Equivalents) -> Gate:
    """Compare the survivors of ``score`` with the reviewed list."""
    by_id = {k.id: k for k in score.kills}
    survivors = score.survivors
    equivalent = [k for k in survivors if k.id in listed.reasons]
    unlisted = [k for k in survivors if k.id not in listed.reasons]
    stale: list[tuple[str, str]] = []
    if not score.baseline_failures:
        for m in listed.reasons:
            k = by_id.get(m)
            if k is None:
                stale.append((m, "no longer generated (the cell or state it edits is gone or changed shape)"))
            elif k.killed_by is not None:
                stale.append((m, f"now killed by {k.killed_by}"))
    return Gate(score, equivalent, unlisted, stale)


def candidates(survivors: Sequence[Kill]) -> str:
    """TOML entries for ``survivors``, one each, with the placeholder reason that
    :func:`load_equivalents` refuses until a reviewer replaces it."""
    out = []
    for k in survivors:
        out += ["[[equivalent]]", f"# {k.description}", f'reason = "{PLACEHOLDER}"', f'mutants = ["{k.id}"]', ""]
    return "\n".join(out)
