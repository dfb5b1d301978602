"""``python -m beambots_proofs.concurrency [--old-only|--new-only]``: run the model.

Exit status 0 when the old protocol shows every known race and the new one breaks
nothing but the declared open findings (``OPEN``); 1 otherwise.
"""

from __future__ import annotations

import sys

from . import OPEN, RACES, check, explore_race
from ._claim import EXPECTED, MODES, check_claim
from ._claim import INVARIANTS as CLAIM_INVARIANTS


def main(argv: list[str]) -> int:
    ok = True
    for race in RACES:
        res = explore_race(race, new=False)
        found = race.broken & res.findings.keys()
        print(f"old protocol, race {race.name} ({' + '.join(race.kinds)} from {race.start}): "
              f"{'found' if found == race.broken else 'NOT FOUND'}: {race.summary}")
        for inv in sorted(found):
            print("  " + res.findings[inv].render().replace("\n", "\n  "))
        ok &= found == race.broken
    old = check(new=False)
    print(old.render() if "-v" in argv else old.render().split("\n")[0])
    open_ = set().union(*(f.broken for f in OPEN))
    for fast in (True, False):
        new = check(new=True, fast=fast)
        print(new.render())
        ok &= not new.findings
    lost_old = check(new=False, guardian=True)
    print(lost_old.render() if "-v" in argv else lost_old.render().split("\n")[0])
    for fast in (True, False):
        lost_new = check(new=True, guardian=True, fast=fast)
        print(lost_new.render())
        ok &= set(lost_new.findings) == open_
    for finding in OPEN:
        print(f"OPEN (not fixed by the new protocol): {finding.name}: {finding.summary}")
    # Who drives a robot's callbacks, the guardian or the robot (guardian/_claim.py): the
    # old shared-guardian protocols must show their double runs, the others nothing.
    for mode in MODES:
        res = check_claim(mode)
        expected = EXPECTED[mode]
        print(f"late disarm, {mode}: {res.states} states, {res.finals} complete interleavings; "
              f"{', '.join(sorted(res.findings)) or 'every invariant holds'} ({len(CLAIM_INVARIANTS)} checked)")
        if "-v" in argv or set(res.findings) != expected:
            for f in res.findings.values():
                print("  " + f.render().replace("\n", "\n  "))
        ok &= set(res.findings) == expected
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
