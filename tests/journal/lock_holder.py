"""Holds the journal's SQLite write lock until told to let go (another process's lock).

Usage: lock_holder.py JOURNAL. Prints ``locked`` once it holds the lock, releases it
when a line arrives on stdin, prints ``released`` and exits.
"""

from __future__ import annotations

import sqlite3
import sys


def main() -> None:
    conn = sqlite3.connect(sys.argv[1], isolation_level=None, timeout=30)
    conn.execute("BEGIN IMMEDIATE")
    print("locked", flush=True)
    sys.stdin.readline()
    conn.execute("ROLLBACK")
    conn.close()
    print("released", flush=True)


if __name__ == "__main__":
    main()
