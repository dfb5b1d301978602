"""Arm gates: anything outside the controller that must be able to refuse an arm.

A guardian that is down, a fleet e-stop hold, a journal that cannot record: each
registers an :class:`ArmGate` with :meth:`SafetyController.add_arm_gate` instead of
patching the controller. Every arm asks every gate (before routing, and again under
the robot's write lock at the flip, so a gate that closes while an arm command works
still stops the flip); the first :class:`Blocker` refuses the arm with its code.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from beambots._generated import RejectCode

__all__ = ["ArmGate", "Blocker"]


@dataclass(frozen=True)
class Blocker:
    """One reason an arm is refused now.

    Attributes:
        code: the code the refused caller gets (``guardian_unavailable``,
            ``fleet_estop``, ...); a :class:`RejectCode`.
        reason: a sentence for people (status, logs, ``safety.arm_blockers``).

    Raises:
        ValueError: ``code`` is not a code the spec declares.
        TypeError: ``reason`` is not a str.
    """

    code: RejectCode
    reason: str

    def __post_init__(self) -> None:
        try:
            code = RejectCode(self.code)
        except ValueError:
            raise ValueError(f"Blocker code {self.code!r} is not a code of the spec "
                             f"(declare it under [codes] in spec/safety.toml)") from None
        if not isinstance(self.reason, str):
            raise TypeError(f"Blocker reason must be a str, got {self.reason!r}")
        object.__setattr__(self, "code", code)


@runtime_checkable
class ArmGate(Protocol):
    """Something that may refuse an arm.

    ``arm_blockers`` is called on every arm, possibly under the robot's write lock, on
    the arming thread: it must be fast and must never block or call back into the
    controller. An exception counts as a blocker (an arm is refused when in doubt).
    """

    def arm_blockers(self) -> Sequence[Blocker]:
        """Every reason this gate refuses an arm now (empty: no objection)."""
        ...
