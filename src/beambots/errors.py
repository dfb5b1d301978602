"""The beambots error hierarchy.

One root, :class:`BeambotsError`, with narrow branches. Every error that a caller
may want to branch on carries a stable ``code`` string.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from ._generated import RejectCode

__all__ = [
    "BeambotsError",
    "SafetyError",
    "DisarmFailed",
    "CommandRejected",
    "DefinitionError",
    "SpecError",
    "ProofFailed",
    "RegistrationError",
    "DriverError",
    "Failed",
]


class BeambotsError(Exception):
    """Root of every error raised by beambots."""


class SafetyError(BeambotsError):
    """A safety request was refused or failed.

    Attributes:
        code: stable machine-readable reason, e.g. ``"already_armed"``.
        robot: name of the robot concerned, when known.
        reason: underlying reason (for routed commands), when known.
    """

    def __init__(self, code: str, message: str | None = None, *, robot: str | None = None,
                 reason: object = None) -> None:
        self.code = code
        self.robot = robot
        self.reason = reason
        super().__init__(message or (f"{code}" if robot is None else f"{robot}: {code}"))


class DisarmFailed(SafetyError):
    """One or more disarm callbacks failed; the robot is now in ``error``.

    Attributes:
        failures: list of ``(path, kind, detail)``; kind is ``"returned_error"``,
            ``"exception"`` or ``"timeout"``.
    """

    def __init__(self, failures: Sequence[tuple[tuple[str, ...], str, str]], *,
                 robot: str | None = None) -> None:
        self.failures = list(failures)
        listed = "; ".join(f"{'/'.join(p)}: {k} ({d})" for p, k, d in self.failures)
        who = f"{robot}: " if robot else ""
        super().__init__(RejectCode.DISARM_FAILED, f"{who}disarm failed, robot is in error: {listed}",
                         robot=robot)


class CommandRejected(BeambotsError):
    """A command was refused at admission.

    Attributes:
        code: ``"not_allowed"``, ``"disarming"``, ``"safety_error"``,
            ``"unknown_command"`` or ``"busy"``.
        command: the command's name.
    """

    def __init__(self, code: str, message: str, *, command: str | None = None) -> None:
        self.code = code
        self.command = command
        super().__init__(message)


class DefinitionError(BeambotsError):
    """A robot definition breaks a rule; raised when the class is created."""


class SpecError(BeambotsError):
    """The safety spec is malformed.

    Attributes:
        path: the spec file.
        key: dotted key path of the offending entry (``"on.armed.arm"``).
        line: 1-based line in the file, when it could be located.
    """

    def __init__(self, message: str, *, path: str | None = None, key: str | None = None,
                 line: int | None = None) -> None:
        self.path = path
        self.key = key
        self.line = line
        where = path or "<spec>"
        if line is not None:
            where += f":{line}"
        if key:
            where += f": {key}"
        super().__init__(f"{where}: {message}")


class ProofFailed(BeambotsError):
    """A proof obligation does not hold.

    Attributes:
        obligation: name of the obligation.
        trace: counterexample as a list of alternating states and events.
    """

    def __init__(self, obligation: str, trace: Iterable[str], message: str = "") -> None:
        self.obligation = obligation
        self.trace = list(trace)
        super().__init__(f"{obligation} fails: {message} {' '.join(self.trace)}".strip())


class RegistrationError(SafetyError):
    """A disarm registration was refused (bad path, callback or opts)."""

    def __init__(self, message: str, *, robot: str | None = None) -> None:
        super().__init__(RejectCode.INVALID_REGISTRATION, message, robot=robot)


class DriverError(OSError, BeambotsError):
    """A hardware driver could not talk to its device."""


class Failed:
    """Return value of a disarm callback that failed without raising.

    ``return Failed("bus did not acknowledge")`` counts as a failure of kind
    ``returned_error`` with that reason as its detail.
    """

    __slots__ = ("reason",)

    def __init__(self, reason: object) -> None:
        self.reason = reason

    def __repr__(self) -> str:
        return f"Failed({self.reason!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Failed) and other.reason == self.reason

    def __hash__(self) -> int:
        return hash(("Failed", repr(self.reason)))
