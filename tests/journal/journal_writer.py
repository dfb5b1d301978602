"""Writes journal records in a loop and prints each committed id; killed by the test.

Usage: journal_writer.py JOURNAL
"""

from __future__ import annotations

import sys

from beambots.journal import Journal


def main() -> None:
    j = Journal(sys.argv[1])
    n = 0
    out = sys.stdout
    while True:
        n += 1
        kind = ("transition", "registration", "disarm_run")[n % 3]
        rid = j.record(kind, "writer", seq=n, to_state="armed" if n % 2 else "disarmed", cause="api",
                       payload="x" * (n % 200), results=[[["base", f"c{i}"], True, None, "", 0.001]
                                                         for i in range(n % 7)])
        out.write(f"{rid}\n")
        out.flush()


if __name__ == "__main__":
    main()
