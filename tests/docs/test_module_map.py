"""The map in ``beambots/__init__.py`` names every module of the package."""

from __future__ import annotations

import pkgutil

import beambots


def test_the_package_docstring_names_every_top_level_module():
    modules = {m.name for m in pkgutil.iter_modules(beambots.__path__)} - {"__main__"}
    missing = sorted(m for m in modules if f"``beambots.{m}``" not in beambots.__doc__)
    assert not missing, f"beambots/__init__.py's map does not name: {', '.join(missing)}"
