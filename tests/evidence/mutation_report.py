"""Mutation score per module from mutmut's results (run by ``make mutate``).

Reads ``mutmut results --all true`` from the working directory, subtracts the mutants
listed as equivalent in ``tests/evidence/equivalent_mutants.toml`` (each with its
reason) and prints, per module: mutants generated, mutants run, killed (a test
failed), timeout (the tests ran past mutmut's timeout: a hang the mutant caused, or a
slow machine), survived (the tests passed: a gap, or an equivalent mutant not yet
listed), no tests (no selected test reaches the function), equivalent, and two scores
over the mutants run: ``(killed + timeout) / (run - equivalent)`` (mutmut's convention)
and the strict ``killed / (run - equivalent)``. Survivors are listed after the table.

Usage: ``python tests/evidence/mutation_report.py [--markdown] [--sample FILE]``; exits 1
when a module of the safety core scores below the goal, 2 when there are no results to read.

``--sample FILE`` (one mutant name a line, or a JSON list) counts only those mutants: a
uniform random sample of an area too large for one pass (docs/testing.md says which).
The total line then also gives the 95 % Wilson interval of the whole area's score.
"""

from __future__ import annotations

import argparse
import json
import math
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


def load_sample(path: Path) -> set[str]:
    """The mutant names of a sample file: a JSON list, or one name a line."""
    text = path.read_text(encoding="utf-8")
    try:
        names = json.loads(text) if text.lstrip().startswith("[") else text.split()
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not a JSON list: {exc}") from None
    if not names or not all(isinstance(n, str) for n in names):
        raise ValueError(f"{path}: expected mutant names (a JSON list of strings, or one a line)")
    for n in names:
        module_of(n)  # a name that is not a mutant's is refused by name
    return set(names)


def wilson(hits: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a proportion ``hits / n``."""
    if n == 0:
        return (0.0, 1.0)
    p = hits / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    ap.add_argument("--sample", type=Path, help="count only the mutants this file names (a random sample)")
    args = ap.parse_args(argv)
    sample: set[str] | None = None
    if args.sample is not None:
        try:
            sample = load_sample(args.sample)  # a bad file is refused before mutmut runs
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            print(f"mutation_report: --sample: {exc}", file=sys.stderr)
            return 2
    mutmut = Path(sys.executable).with_name("mutmut")
    run = subprocess.run([str(mutmut), "results", "--all", "true"], capture_output=True, text=True)
    statuses = parse(run.stdout)
    if not statuses:
        print("no mutmut results here: run `make mutate` first", file=sys.stderr)
        return 2
    if sample is not None:
        unknown = sorted(sample - statuses.keys())
        if unknown:
            print(f"{args.sample}: {len(unknown)} names are not mutants of this tree, e.g. {unknown[0]}",
                  file=sys.stderr)
            return 2
        statuses = {k: v for k, v in statuses.items() if k in sample}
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
    total = Counter[str]()
    for c in per.values():
        total.update(c)
    denom = total["run"] - total["equivalent"]
    caught = total["killed"] + total["timeout"]
    line = (f"\nall: {total['run']} of {total['generated']} run, {caught} of {denom} killed or timed out"
            f" ({100 * caught / denom:.1f} %), {total['killed']} killed outright"
            f" ({100 * total['killed'] / denom:.1f} %)"
            if denom else "\nall: nothing run")
    if args.sample is not None and denom:
        lo, hi = wilson(caught, denom)
        line += f"; 95 % interval of the area's score: {100 * lo:.1f}-{100 * hi:.1f} %"
    print(line)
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
