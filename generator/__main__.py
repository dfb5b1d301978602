"""``python -m beambots_generator [--check] [--out DIR] [SPEC]``.

Without ``--check``: render SPEC (default ``spec/safety.toml``) and write the files
that changed. With ``--check``: render in memory, write nothing, exit 1 listing every
drifted file and the fix. Exit 2 when the spec is invalid.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from beambots.errors import SpecError
from beambots.spec import load_spec

from ._write import DEFAULT_OUT, DEFAULT_SPEC, _shown, check_drift, write_all


def main(argv: Sequence[str] | None = None) -> int:
    """Run the generator command line; returns the exit status."""
    parser = argparse.ArgumentParser(
        prog="python -m beambots_generator",
        description="Generate src/beambots/_generated/ from the safety spec.")
    parser.add_argument("spec", nargs="?", default=str(DEFAULT_SPEC),
                        help="spec file (default: spec/safety.toml of this checkout)")
    parser.add_argument("--check", action="store_true",
                        help="write nothing; exit 1 if any generated file drifted")
    parser.add_argument("--out", default=str(DEFAULT_OUT),
                        help="output folder (default: src/beambots/_generated)")
    args = parser.parse_args(argv)
    try:
        spec = load_spec(args.spec)
        if args.check:
            drifts = check_drift(spec, args.out)
            for drift in drifts:
                print(drift, file=sys.stderr)
            if drifts:
                return 1
            print(f"{_shown_dir(args.out)} is up to date with {_shown_dir(args.spec)}")
            return 0
        written = write_all(spec, args.out)
    except SpecError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for name in written:
        print(f"wrote {_shown_dir(args.out)}/{name}")
    if not written:
        print(f"{_shown_dir(args.out)} already up to date")
    return 0


def _shown_dir(out: str) -> str:
    return _shown(Path(out))


if __name__ == "__main__":
    sys.exit(main())
