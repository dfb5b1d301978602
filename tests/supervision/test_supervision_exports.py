"""The package re-exports every public name exactly once (STYLE: layout that shows the map)."""

from __future__ import annotations

import beambots.supervision as supervision


def test_every_public_name_is_exported_once_and_exists():
    names = supervision.__all__
    assert len(names) == len(set(names))
    for name in names:
        assert hasattr(supervision, name), name
    public = {n for n in vars(supervision) if not n.startswith("_")}
    assert public - set(names) == set(), "public names missing from __all__"
