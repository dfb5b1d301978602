"""Where the spec and the generated artefacts are, in a checkout and in an installed package.

A maintainer works in a checkout: ``spec/safety.toml`` in the current folder or a parent
is the spec under review, and its generated code lives in ``src/beambots/_generated/``
beside it. A user works with an installed package: the spec the installed runtime
executes ships inside it as ``beambots/_spec/safety.toml`` (package data), next to the
generated module built from it. Every command that needs "the spec" asks here, so there
is one answer.
"""

from __future__ import annotations

import sys
from pathlib import Path

__all__ = ["default_spec", "generated_dir_for", "installed_spec", "installed_spec_sha256", "warn_if_not_installed"]

_PACKAGE = Path(__file__).resolve().parent
_GENERATED = _PACKAGE / "_generated"


def installed_spec() -> Path:
    """The spec the importable runtime was generated from.

    Installed, it is package data (``beambots/_spec/safety.toml``). In an editable install
    the package is the checkout's ``src/beambots``, and the spec is the checkout's own
    ``spec/safety.toml`` beside ``src/`` (setuptools' editable finder does not map a data
    folder into a package).
    """
    shipped = _PACKAGE / "_spec" / "safety.toml"
    if shipped.is_file():
        return shipped
    return _PACKAGE.parent.parent / "spec" / "safety.toml"


def installed_spec_sha256() -> str:
    """sha256 of the spec the importable runtime executes (from the generated module)."""
    from ._generated.safety_machine import SPEC_SHA256

    return SPEC_SHA256


def _checkout_spec(start: Path) -> Path | None:
    here = start.resolve()
    for d in (here, *here.parents):
        candidate = d / "spec" / "safety.toml"
        if candidate.is_file():
            return candidate
    return None


def default_spec(start: str | Path | None = None) -> Path:
    """``spec/safety.toml`` of the checkout around ``start`` (default: the current folder),
    else the spec the installed runtime executes."""
    found = _checkout_spec(Path(start) if start is not None else Path.cwd())
    return found if found is not None else installed_spec()


def generated_dir_for(spec_path: Path) -> Path:
    """The folder holding the code generated from ``spec_path``: the installed package's
    for the installed spec, else ``src/beambots/_generated`` of the checkout it is in."""
    resolved = spec_path.resolve()
    if resolved == installed_spec().resolve():
        return _GENERATED
    return resolved.parent.parent / "src" / "beambots" / "_generated"


def warn_if_not_installed(spec_path: Path, sha256: str) -> None:
    """Say loudly (stderr) when the spec under review is not the one this runtime executes."""
    running = installed_spec_sha256()
    if sha256 != running:
        print(f"beambots: note: {spec_path} (sha256:{sha256[:12]}) is not the spec the installed runtime "
              f"executes (sha256:{running[:12]}); results are about {spec_path}, not about the code "
              f"that runs", file=sys.stderr)
