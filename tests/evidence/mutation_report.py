"""Mutation score per module from mutmut's results (run by ``make mutate``).

Reads ``mutmut results --all true`` from the working directory, subtracts the mutants
listed as equivalent in ``tests/evidence/equivalent_mutants.toml`` (each with its
reason) and prints, per module: mutants generated, mutants run, killed (a test
failed), timeout (the tests ran past mutmut's timeout: a hang the mutant caused, or a
slow machine), survived (the tests passed: a gap, or an equivalent mutant not yet
listed), no tests (no selected test reaches the function), equivalent, and two scores
over the mutants run: ``(killed + timeout) / (run - equivalent)`` (mutmut's convention)
and the strict ``killed / (run - equivalent)``. Survivors are listed after the table.

Usage: ``python tests/evidence/mutation_report.py [--markdown]``; exits 1 when a module
of the safety core scores below the goal, 2 when there are no results to read.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tomllib
from collections import Counter, defaultdict
from pathlib import Path

EQUIVALENT = Path(__file__).with_name("equivalent_mutants.toml")
GOAL = 0.90
SAFETY_CORE = ("beambots.safety.",)
LINE = re.compile(r"^\s*(?P<name>[\w.]+?)\.x(?:ǁ\w+ǁ)?\w*__mutmut_\d+: (?P<status>.+)$")


def module_of(mutant: str) -> str:
    """``beambots.safety._controller.xǁSafetyControllerǁarm__mutmut_3`` → ``beambots.safety._controller``."""
    m = LINE.match(f"{mutant}: x")
    if m is None:
        raise ValueError(f"not a mutmut mutant name: {mutant!r}")
    return m.group("name")


def load_equivalent(path: Path = EQUIVALENT) -> dict[str, str]:
    if not path.exists():
        return {}
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    out: dict[str, str] = {}
    for name, entry in data.get("mutant", {}).items():
        reason = entry.get("reason") if isinstance(entry, dict) else None
        if not isinstance(reason, str) or not reason.strip():
            raise ValueError(f"{path}: [mutant.{name!r}] needs a non-empty reason")
        out[name] = reason
    return out


def parse(results: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for line in results.splitlines():
        m = LINE.match(line)
        if m:
            out[line.split(":")[0].strip()] = m.group("status").strip()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    args = ap.parse_args(argv)
    mutmut = Path(sys.executable).with_name("mutmut")
    run = subprocess.run([str(mutmut), "results", "--all", "true"], capture_output=True, text=True)
    statuses = parse(run.stdout)
    if not statuses:
        print("no mutmut results here: run `make mutate` first", file=sys.stderr)
        return 2
    equivalent = load_equivalent()
    per: dict[str, Counter[str]] = defaultdict(Counter)
    survivors: list[str] = []
    for name, status in sorted(statuses.items()):
        c = per[module_of(name)]
        c["generated"] += 1
        if status == "not checked":
            continue
        c["run"] += 1
        if name in equivalent:
            c["equivalent"] += 1
        elif status == "killed":
            c["killed"] += 1
        elif status == "timeout":
            c["timeout"] += 1
        elif status == "no tests":
            c["no tests"] += 1
            survivors.append(f"{name} (no tests)")
        else:
            c["survived"] += 1
            survivors.append(f"{name} ({status})")
    below = []
    header = ("module", "generated", "run", "killed", "timeout", "survived", "no tests", "equivalent",
              "score", "strict")
    rows = []
    for module, c in sorted(per.items()):
        if not c["run"]:
            continue  # generated but not run in this pass
        denom = c["run"] - c["equivalent"]
        score = (c["killed"] + c["timeout"]) / denom if denom else 1.0
        strict = c["killed"] / denom if denom else 1.0
        if module.startswith(SAFETY_CORE) and score < GOAL:
            below.append(module)
        rows.append((module, c["generated"], c["run"], c["killed"], c["timeout"], c["survived"], c["no tests"],
                     c["equivalent"], f"{100 * score:.1f} %", f"{100 * strict:.1f} %"))
    if args.markdown:
        print("| " + " | ".join(header) + " |")
        print("|" + "---|" * len(header))
        for r in rows:
            print("| " + " | ".join(str(x) for x in r) + " |")
    else:
        for r in [header, *rows]:
            print(f"{r[0]:<34} " + " ".join(f"{str(x):>9}" for x in r[1:]))
    not_run = sorted(m for m, c in per.items() if not c["run"])
    if not_run:
        print(f"\nnot measured in this pass: {', '.join(not_run)}")
    if survivors:
        print(f"\n{len(survivors)} surviving mutants (kill them with a test or list them in {EQUIVALENT.name}):")
        for s in survivors:
            print(f"  {s}")
    if below:
        print(f"\nbelow the {GOAL:.0%} goal: {', '.join(below)}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
