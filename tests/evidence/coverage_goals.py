"""Per-module coverage of the runtime against its goals, from ``coverage json``.

Prints lines and branches covered for each area of the runtime (``safety/``,
``robot/``, ``supervision/``, ``guardian/``, ``journal.py``) and for each of their
files, against the goals (95 % of lines, 90 % of branches), then every line excluded
with ``# pragma: no cover`` and the reason written beside it.

Usage: ``python tests/evidence/coverage_goals.py build/coverage.json [--strict]``. Without
``--strict`` it only reports (CI reads it; the tests are CI's verdict); with it, it
exits 1 when an area misses a goal or an exclusion has no reason.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections import defaultdict
from pathlib import Path

AREAS = ("safety/", "robot/", "supervision/", "guardian/", "journal.py")
LINE_GOAL, BRANCH_GOAL = 95.0, 90.0
PRAGMA = re.compile(r"#\s*pragma:\s*no\s*(?:cover|branch)\b(?:\s*--\s*(?P<reason>.+))?")
SRC = Path(__file__).resolve().parents[2] / "src" / "beambots"


def area_of(path: str) -> str | None:
    rel = path.replace("\\", "/").split("beambots/", 1)[-1]
    for a in AREAS:
        if rel == a or (a.endswith("/") and rel.startswith(a)):
            return a
    return None


def pct(hit: int, total: int) -> float:
    return 100.0 * hit / total if total else 100.0


def exclusions() -> list[tuple[str, int, str | None]]:
    out = []
    for a in AREAS:
        files = [SRC / a] if a.endswith(".py") else sorted((SRC / a).rglob("*.py"))
        for f in files:
            for n, line in enumerate(f.read_text(encoding="utf-8").splitlines(), 1):
                m = PRAGMA.search(line)
                if m:
                    reason = m.group("reason")
                    if reason is None and "TYPE_CHECKING" in line:
                        reason = "imports for type checkers only; never run"
                    out.append((f"{f.relative_to(SRC.parent)}", n, reason))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("report", type=Path, help="output of `coverage json`")
    ap.add_argument("--strict", action="store_true", help="exit 1 when a goal is missed")
    args = ap.parse_args(argv)
    data = json.loads(args.report.read_text(encoding="utf-8"))
    per: dict[str, list[int]] = defaultdict(lambda: [0, 0, 0, 0])
    rows = []
    for path, f in sorted(data["files"].items()):
        a = area_of(path)
        if a is None:
            continue
        s = f["summary"]
        got = (s["covered_lines"], s["num_statements"], s["covered_branches"], s["num_branches"])
        for i, v in enumerate(got):
            per[a][i] += v
        rows.append((path.split("beambots/", 1)[-1], *got))
    missed = []
    print(f"{'area / file':<36} {'lines':>16} {'branches':>16}")
    for a in AREAS:
        ln, lt, bn, bt = per[a]
        ok = pct(ln, lt) >= LINE_GOAL and pct(bn, bt) >= BRANCH_GOAL
        if not ok:
            missed.append(a)
        print(f"{a:<36} {pct(ln, lt):>6.1f} % {ln:>4}/{lt:<4} {pct(bn, bt):>6.1f} % {bn:>4}/{bt:<4}"
              f" {'ok' if ok else 'below goal'}")
        for name, fl, ft, fb, fbt in rows:
            if area_of(name) == a and a.endswith("/"):
                print(f"  {name:<34} {pct(fl, ft):>6.1f} % {fl:>4}/{ft:<4} {pct(fb, fbt):>6.1f} % {fb:>4}/{fbt:<4}")
    ex = exclusions()
    print(f"\nexcluded lines ({len(ex)}):")
    for path, n, reason in ex:
        print(f"  {path}:{n}: {reason or 'NO REASON GIVEN'}")
    unexplained = [e for e in ex if not e[2]]
    print(f"\ngoals: {LINE_GOAL:.0f} % lines, {BRANCH_GOAL:.0f} % branches per area; "
          f"{'all met' if not missed else 'missed by ' + ', '.join(missed)}")
    return 1 if args.strict and (missed or unexplained) else 0


if __name__ == "__main__":
    sys.exit(main())
