"""Shared fixtures for the proof tests: the real spec, its results, its mutation score.

Computed once per session: the whole proof run (22 obligations on the spec and on
every mutant) is a few seconds, and most tests only read it.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from beambots.spec import Spec, load_spec
from beambots_proofs import MutationReport, ObligationResult, check_all, mutation_score

REPO = Path(__file__).resolve().parents[2]
SPEC_PATH = REPO / "spec" / "safety.toml"


@pytest.fixture(scope="session")
def spec() -> Spec:
    return load_spec(SPEC_PATH)


@pytest.fixture(scope="session")
def results(spec: Spec) -> dict[str, ObligationResult]:
    return {r.name: r for r in check_all(spec)}


@pytest.fixture(scope="session")
def mutation(spec: Spec) -> MutationReport:
    return mutation_score(spec)
