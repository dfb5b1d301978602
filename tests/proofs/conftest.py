"""Shared fixtures for the proof tests: the real spec, its results, its mutation score.

Computed once per session: the whole proof run (22 obligations on the spec and on
every mutant) is a few seconds, and most tests only read it.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from beambots.spec import Spec, load_spec
from beambots_proofs import MutationReport, ObligationResult, check_all, mutation_score

REPO = Path(__file__).resolve().parents[2]
SPEC_PATH = REPO / "spec" / "safety.toml"


@pytest.fixture(scope="session", autouse=True)
def _systematic_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """One systematic-mutation cache for the session, never the user's: the first run on
    the real spec's semantics pays, every other (harmless edits included) reads it."""
    folder = tmp_path_factory.mktemp("systematic-cache")
    old = os.environ.get("BEAMBOTS_CACHE_DIR")
    os.environ["BEAMBOTS_CACHE_DIR"] = str(folder)
    yield folder
    if old is None:
        os.environ.pop("BEAMBOTS_CACHE_DIR", None)
    else:
        os.environ["BEAMBOTS_CACHE_DIR"] = old


@pytest.fixture(scope="session")
def spec() -> Spec:
    return load_spec(SPEC_PATH)


@pytest.fixture(scope="session")
def results(spec: Spec) -> dict[str, ObligationResult]:
    return {r.name: r for r in check_all(spec)}


@pytest.fixture(scope="session")
def mutation(spec: Spec) -> MutationReport:
    return mutation_score(spec)
