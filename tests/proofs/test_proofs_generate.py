"""``generate`` refuses a spec that fails its proofs (``--force`` writes it, loudly), and
``verify`` never advises regenerating from a spec that just failed them."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from beambots import cli

REPO = Path(__file__).resolve().parents[2]
SPEC_PATH = REPO / "spec" / "safety.toml"
UNSAFE = ('arm = { reject = "in_error" }', 'arm = { to = "armed" }')


def _tree(tmp_path: Path, edit: tuple[str, str] | None) -> Path:
    """A maintainer's tree: the spec (edited), its reviewed list, the generated folder."""
    (tmp_path / "spec").mkdir()
    text = SPEC_PATH.read_text(encoding="utf-8")
    if edit is not None:
        assert text.count(edit[0]) == 1
        text = text.replace(*edit)
    (tmp_path / "spec" / "safety.toml").write_text(text, encoding="utf-8")
    shutil.copy(REPO / "spec" / "equivalent-mutants.toml", tmp_path / "spec")
    shutil.copytree(REPO / "src" / "beambots" / "_generated", tmp_path / "src" / "beambots" / "_generated",
                    ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path / "spec" / "safety.toml"


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def test_generate_refuses_an_unproven_spec_and_writes_nothing(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    spec = _tree(tmp_path, UNSAFE)
    out = tmp_path / "src" / "beambots" / "_generated"
    before = _snapshot(out)
    assert cli.main(["generate", str(spec)]) == 1
    err = capsys.readouterr().err
    assert "fails 3 proof obligation(s)" in err
    assert "FAILS  no_arm_from_error: (error, arm) is a transition to 'armed'" in err
    assert "trace: disarmed -topology_down-> error -arm-> armed" in err
    assert f"generate: refused: nothing written to {out}" in err
    assert _snapshot(out) == before
    # An empty output folder stays empty too.
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    assert cli.main(["generate", str(spec), "--out", str(fresh)]) == 1
    assert list(fresh.iterdir()) == []


def test_force_writes_an_unproven_spec_loudly(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = _tree(tmp_path, UNSAFE)
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    assert cli.main(["generate", str(spec), "--out", str(fresh), "--force"]) == 0
    captured = capsys.readouterr()
    assert "WARNING: --force: writing code generated from a spec that FAILS its proofs" in captured.err
    assert "wrote" in captured.out
    machine = (fresh / "safety_machine.py").read_text()
    assert "_E.ARM:" in machine and "Step(_S.ARMED" in machine


def test_a_proved_spec_is_generated(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = _tree(tmp_path, None)
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    assert cli.main(["generate", str(spec), "--out", str(fresh)]) == 0
    captured = capsys.readouterr()
    assert "refused" not in captured.err and "WARNING" not in captured.err
    assert (fresh / "safety_machine.py").is_file()


def test_verify_never_advises_regenerating_a_spec_that_failed(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    spec = _tree(tmp_path, UNSAFE)
    assert cli.main(["verify", str(spec)]) == 1
    out = capsys.readouterr().out
    assert "generated code drifted" in out
    assert "make generate` refuses it until then" in out and "do not regenerate" in out
    assert "run `make generate`" not in out


def test_verify_advises_regenerating_a_proved_spec_that_drifted(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    spec = _tree(tmp_path, ('doc = "Routing escalates the robot to error."',
                            'doc = "Routing escalates the robot to the error state."'))
    assert cli.main(["verify", str(spec)]) == 1
    out = capsys.readouterr().out
    assert "run `make generate`" in out and "do not regenerate" not in out
