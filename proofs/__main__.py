"""``python -m beambots_proofs [SPEC] [--depth N] [--no-mutants]``: prove the spec, print the report.

Exit status: 0 when every obligation holds, every catalogued mistake is refused and
every survivor of the systematic mutation is in the reviewed list; 1 otherwise; 2 when
the spec (or the list) cannot be loaded (the SpecError names file, key and line).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from beambots.errors import SpecError
from beambots.spec import load_spec

from ._equivalents import equivalents_path, judge, load_equivalents
from ._mutation import mutation_score
from ._obligations import DEFAULT_DEPTH, check_all
from ._report import format_report, format_systematic
from ._systematic import systematic_score


def _default_spec() -> str:
    here = Path("spec/safety.toml")
    if here.exists():
        return str(here)
    # Editable install: proofs/ sits beside spec/ in the repository.
    return str(Path(__file__).resolve().parent.parent / "spec" / "safety.toml")


def main(argv: Sequence[str] | None = None) -> int:
    """Run every obligation and the mutation score on a spec file.

    Returns:
        0 all hold and the score is N/N; 1 otherwise; 2 on a :class:`SpecError`.
    """
    parser = argparse.ArgumentParser(prog="python -m beambots_proofs",
                                     description="Prove the safety spec's obligations with z3.")
    parser.add_argument("spec", nargs="?", default=None,
                        help="spec file (default: spec/safety.toml)")
    parser.add_argument("--depth", type=int, default=DEFAULT_DEPTH,
                        help=f"BMC depth of the temporal obligation (default {DEFAULT_DEPTH})")
    parser.add_argument("--no-mutants", action="store_true",
                        help="skip the catalogue and the systematic mutation")
    args = parser.parse_args(argv)
    if args.depth < 1:
        parser.error(f"--depth must be at least 1, got {args.depth}")
    path = args.spec or _default_spec()
    try:
        spec = load_spec(path)
        results = check_all(spec, depth=args.depth)
        mutation = None if args.no_mutants else mutation_score(spec, depth=args.depth)
        listed_path = equivalents_path(path)
        gate = None if args.no_mutants else judge(systematic_score(spec, depth=args.depth),
                                                  load_equivalents(listed_path))
    except SpecError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"proving {path} (sha256 {spec.sha256[:12]}, BMC depth {args.depth})")
    print(format_report(results, mutation))
    if gate is not None:
        print(format_systematic(gate, str(listed_path)))
    ok = all(r.holds for r in results) and (mutation is None or mutation.perfect) and (gate is None or gate.ok)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
