"""``import beambots`` starts nothing: no atexit or at-fork hooks, no threads, no files.

Hooks belong to first use (a robot starting, a journal opening), so a program that
imports beambots for its definitions alone is not changed by it. Checked in a fresh
interpreter: the test process itself has long imported everything.
"""

from __future__ import annotations

import json
import subprocess
import sys

PROBE = r"""
import atexit, json, os, sys, threading
hooks = []
real_atexit, real_fork = atexit.register, os.register_at_fork
def on_exit(fn, *a, **k):
    hooks.append(("atexit", getattr(fn, "__module__", "?")))
    return real_atexit(fn, *a, **k)
def on_fork(**kw):
    hooks.extend(("at_fork", getattr(fn, "__module__", "?")) for fn in kw.values())
    return real_fork(**kw)
atexit.register, os.register_at_fork = on_exit, on_fork
import beambots
from beambots import Robot, Command, Settings, safety  # the public surface, as a user imports it
import beambots.robot, beambots.errors, beambots.pubsub, beambots.spec, beambots.supervision
import beambots.operator, beambots.journal, beambots.guardian  # services: hooks at first use, not import
print(json.dumps({"hooks": sorted({h for h in hooks if h[1].startswith("beambots")}),
                  "threads": [t.name for t in threading.enumerate() if t is not threading.main_thread()],
}))
"""


def test_importing_beambots_registers_no_hooks_and_starts_no_threads(tmp_path):
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, cwd=tmp_path,
                         timeout=120, check=True).stdout
    seen = json.loads(out.strip().splitlines()[-1])
    assert seen == {"hooks": [], "threads": []}, seen
