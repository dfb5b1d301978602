"""Write the generated files, and find drift between them and the spec.

Files are written only when their content changed, each atomically (a temporary file
in the same folder, then :func:`os.replace`), so a reader never sees half a module and
an unchanged spec leaves every mtime alone.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from beambots.spec import Spec

from ._render import FILES, REPO_ROOT, render_all, spec_label

__all__ = ["DEFAULT_OUT", "DEFAULT_SPEC", "Drift", "check_drift", "write_all"]

#: Where ``make generate`` writes: the package the runtime imports.
DEFAULT_OUT = REPO_ROOT / "src" / "beambots" / "_generated"
#: The spec ``make generate`` reads.
DEFAULT_SPEC = REPO_ROOT / "spec" / "safety.toml"

# Never generator output, never drift: Python's bytecode cache.
_IGNORED = {"__pycache__"}


def _shown(path: Path) -> str:
    """``path`` relative to the checkout when inside it (messages name repo paths)."""
    try:
        return path.resolve().relative_to(REPO_ROOT).as_posix()
    except ValueError:
        return str(path)


@dataclass(frozen=True)
class Drift:
    """One generated file that does not match what the spec generates.

    Attributes:
        file: the file name inside the output folder (``"safety_machine.py"``).
        reason: ``"missing"``, ``"differs"`` or ``"extra"`` (a file the generator
            does not produce).
        path: the file's path as shown in messages (repository-relative when inside
            the checkout).
        spec: the spec's path as the generated headers name it.
    """

    file: str
    reason: str
    path: str = ""
    spec: str = "spec/safety.toml"

    def __str__(self) -> str:
        shown = self.path or self.file
        if self.reason == "missing":
            return f"{shown} is missing ({self.spec} generates it): run `make generate`"
        if self.reason == "differs":
            return (f"{shown} differs from what {self.spec} generates "
                    "(hand edit or stale spec): run `make generate`")
        return (f"{shown} is not generated from {self.spec} (the folder holds only "
                "generator output): delete it, or add its template to the generator")


def _atomic_write(path: Path, content: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(content)
            f.flush()
            os.fsync(f.fileno())
        # mkstemp creates 0600; generated files are ordinary committed sources.
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def write_all(spec: Spec, out_dir: str | os.PathLike[str] = DEFAULT_OUT) -> list[str]:
    """Render ``spec`` and write every file whose content changed.

    Args:
        spec: the validated spec.
        out_dir: the output folder, created if missing.

    Returns:
        The names of the files actually rewritten, in generation order (empty when
        everything was already up to date).

    Raises:
        SpecError: the model cannot be rendered safely.
    """
    out = Path(out_dir)
    rendered = render_all(spec)
    out.mkdir(parents=True, exist_ok=True)
    written: list[str] = []
    for name, text in rendered.items():
        path = out / name
        content = text.encode("utf-8")
        try:
            if path.read_bytes() == content:
                continue
        except FileNotFoundError:
            pass
        _atomic_write(path, content)
        written.append(name)
    return written


def check_drift(spec: Spec, out_dir: str | os.PathLike[str] = DEFAULT_OUT) -> list[Drift]:
    """Regenerate in memory and compare with ``out_dir``; writes nothing.

    Returns:
        One :class:`Drift` per file that is missing, differs, or is extra (in the
        folder but not generated), generated files first in generation order, then
        extras sorted by name. Empty when the folder matches the spec exactly.

    Raises:
        SpecError: the model cannot be rendered safely.
    """
    out = Path(out_dir)
    rendered = render_all(spec)
    label = spec_label(spec)
    drifts: list[Drift] = []
    for name, text in rendered.items():
        path = out / name
        try:
            current = path.read_bytes()
        except FileNotFoundError:
            drifts.append(Drift(name, "missing", _shown(path), label))
            continue
        if current != text.encode("utf-8"):
            drifts.append(Drift(name, "differs", _shown(path), label))
    if out.is_dir():
        for entry in sorted(out.iterdir(), key=lambda p: p.name):
            if entry.name in _IGNORED or entry.name in FILES:
                continue
            drifts.append(Drift(entry.name, "extra", _shown(entry), label))
    return drifts
