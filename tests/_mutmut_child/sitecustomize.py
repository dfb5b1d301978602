"""Under a mutmut stats run, a process a test started reports which mutated functions it ran.

mutmut learns which tests reach a function by recording, in its own process, every
call of a mutated function while each test runs; it then runs only those tests
against that function's mutants. A guardian is a separate process (the robot spawns
it with the parent's ``sys.path``, so it imports the mutated copy, and it inherits
``MUTANT_UNDER_TEST``, so a mutant is switched on in it too), but its calls are
recorded in the guardian's memory, which mutmut never sees: every function that only
runs there would read "no tests". This module is found first on such a child's path
(``tests/_mutation_support.py`` puts its folder there, only under mutmut) and appends
each function the child runs, once, to the file ``MUTMUT_CHILD_HITS`` names; the
test process adds them to the running test's record. Written at once, line by
line, because a guardian is often killed rather than left to exit.
"""

from __future__ import annotations

import os

_HITS = os.environ.get("MUTMUT_CHILD_HITS")

if _HITS and os.environ.get("MUTANT_UNDER_TEST") == "stats":
    try:
        from mutmut.mutation import trampoline as _trampoline
    except ImportError:  # mutmut is not installed where this child runs: nothing to record
        pass
    else:
        _record = _trampoline.record_trampoline_hit
        _seen: set[str] = set()

        def _record_and_report(name: str, caller: str | None = None) -> None:
            if name not in _seen:
                _seen.add(name)
                fd = os.open(_HITS, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o600)
                try:
                    os.write(fd, (name + "\n").encode())  # one short write: appends do not interleave
                finally:
                    os.close(fd)
            _record(name, caller)

        _trampoline.record_trampoline_hit = _record_and_report
