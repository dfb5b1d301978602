"""Shared fixtures for the generator tests: the real spec, mutated copies, and a way
to run a freshly rendered module without writing it anywhere."""

from __future__ import annotations

import types
from collections.abc import Callable
from pathlib import Path

import pytest

from beambots.spec import Spec, load_spec, loads_spec
from beambots_generator import DEFAULT_OUT, DEFAULT_SPEC


@pytest.fixture(scope="session")
def spec() -> Spec:
    return load_spec(DEFAULT_SPEC)


@pytest.fixture(scope="session")
def spec_text() -> str:
    return DEFAULT_SPEC.read_text(encoding="utf-8")


@pytest.fixture(scope="session")
def generated_dir() -> Path:
    return DEFAULT_OUT


def exec_source(source: str, name: str) -> types.ModuleType:
    """Execute generated Python source as a fresh module (never put in sys.modules)."""
    module = types.ModuleType(name)
    exec(compile(source, f"<generated {name}>", "exec"), module.__dict__)
    return module


@pytest.fixture
def run_source() -> Callable[[str, str], types.ModuleType]:
    return exec_source


def _mutate(text: str, *edits: tuple[str, str]) -> Spec:
    """The spec text with each ``(old, new)`` replaced; each ``old`` must occur once."""
    for old, new in edits:
        assert text.count(old) == 1, f"mutation anchor {old!r} must occur exactly once"
        text = text.replace(old, new)
    return loads_spec(text, source="spec/safety.toml")


@pytest.fixture
def mutate(spec_text: str) -> Callable[..., Spec]:
    """``mutate((old, new), ...)``: the real spec with those exact edits, loaded."""
    return lambda *edits: _mutate(spec_text, *edits)
