"""A small explicit-state model checker, in plain Python (no z3, no dependencies).

A *system* is a set of processes over one shared, immutable state. Each process is
a program counter plus a few locals; :class:`System.successors` says, for one
global state, every atomic step any process can take next (a blocked process
offers none). :func:`explore` enumerates every reachable global state breadth
first, so every interleaving of the processes' atomic steps is covered, and the
first violation of each invariant is reported with the shortest trace that
reaches it.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Hashable, Iterable
from dataclasses import dataclass, field
from typing import Protocol

State = Hashable


class System(Protocol):
    """What :func:`explore` needs from a model."""

    def initial(self) -> Iterable[State]:
        """Every initial global state (nondeterministic starts are several)."""

    def successors(self, state: State) -> Iterable[tuple[str, State]]:
        """Every atomic step from ``state``: ``(readable label, next state)``."""

    def violations(self, state: State) -> Iterable[str]:
        """Names of the invariants ``state`` breaks (checked on every state)."""

    def final_violations(self, state: State) -> Iterable[str]:
        """Names of the invariants a state with no successor breaks (deadlock, a
        request left without a code...)."""


@dataclass
class Finding:
    """One invariant broken, with the shortest trace that breaks it."""

    invariant: str
    trace: list[str]

    def render(self) -> str:
        steps = "\n".join(f"  {i + 1:2d}. {label}" for i, label in enumerate(self.trace))
        return f"invariant {self.invariant!r} broken after {len(self.trace)} steps:\n{steps}"


@dataclass
class Result:
    """What one exploration saw."""

    states: int = 0
    transitions: int = 0
    finals: int = 0  # complete interleavings (states where every process is done or stuck)
    findings: dict[str, Finding] = field(default_factory=dict)


def explore(system: System, *, limit: int = 2_000_000) -> Result:
    """Visit every reachable state of ``system`` (breadth first).

    Raises:
        RuntimeError: more than ``limit`` states (the model is not as small as meant).
    """
    parent: dict[State, tuple[State | None, str]] = {}
    queue: deque[State] = deque()
    res = Result()
    for s in system.initial():
        if s not in parent:
            parent[s] = (None, "")
            queue.append(s)
    while queue:
        s = queue.popleft()
        res.states += 1
        if res.states > limit:
            raise RuntimeError(f"more than {limit} states: the model is bigger than intended")
        broken = list(system.violations(s))
        nxt = list(system.successors(s))
        if not nxt:
            res.finals += 1
            broken += system.final_violations(s)
        for name in broken:
            if name not in res.findings:
                res.findings[name] = Finding(name, _trace(parent, s))
        for label, t in nxt:
            res.transitions += 1
            if t not in parent:
                parent[t] = (s, label)
                queue.append(t)
    return res


def _trace(parent: dict[State, tuple[State | None, str]], s: State) -> list[str]:
    out: list[str] = []
    cur: State | None = s
    while cur is not None:
        prev, label = parent[cur]
        if prev is not None:
            out.append(label)
        cur = prev
    out.reverse()
    return out

