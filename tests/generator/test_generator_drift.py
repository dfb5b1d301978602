"""write_all / check_drift / the command line: atomic writes and drift detection."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from beambots.spec import load_spec
from beambots_generator import DEFAULT_OUT, FILES, Drift, check_drift, render_all, write_all


@pytest.fixture
def gen_copy(generated_dir: Path, tmp_path: Path) -> Path:
    """A copy of the committed generated folder (tests edit it, never the real one)."""
    out = tmp_path / "generated"
    shutil.copytree(generated_dir, out, ignore=shutil.ignore_patterns("__pycache__"))
    return out


@pytest.fixture
def spec_copy(spec_text: str, tmp_path: Path) -> Path:
    path = tmp_path / "spec" / "safety.toml"
    path.parent.mkdir()
    path.write_text(spec_text, encoding="utf-8")
    return path


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "beambots_generator", *args],
                          capture_output=True, text=True, timeout=120)


def test_committed_files_match_the_spec(spec, generated_dir):
    # What `make verify` checks: nobody hand-edited _generated/ or forgot to regenerate.
    assert check_drift(spec, generated_dir) == []
    assert DEFAULT_OUT == generated_dir


def test_write_all_writes_everything_then_nothing(spec, tmp_path):
    out = tmp_path / "fresh" / "out"
    assert write_all(spec, out) == list(FILES)
    assert sorted(p.name for p in out.iterdir()) == sorted(FILES)
    for name, text in render_all(spec).items():
        assert (out / name).read_bytes() == text.encode("utf-8")
        assert (out / name).stat().st_mode & 0o777 == 0o644
    before = {name: (out / name).stat().st_mtime_ns for name in FILES}
    assert write_all(spec, out) == []
    assert {name: (out / name).stat().st_mtime_ns for name in FILES} == before
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]


def test_write_all_rewrites_only_what_changed(spec, gen_copy):
    target = gen_copy / "safety.mmd"
    target.write_text("stale\n", encoding="utf-8")
    inode = target.stat().st_ino
    assert write_all(spec, gen_copy) == ["safety.mmd"]
    assert target.read_text(encoding="utf-8") == render_all(spec)["safety.mmd"]
    assert target.stat().st_ino != inode  # replaced by os.replace, not written in place


def test_check_drift_finds_a_hand_edit(spec, gen_copy):
    target = gen_copy / "safety_machine.py"
    data = bytearray(target.read_bytes())
    at = data.index(b'"already_armed"')
    data[at + 1:at + 2] = b"A"  # one byte
    target.write_bytes(bytes(data))
    drifts = check_drift(spec, gen_copy)
    assert drifts == [Drift("safety_machine.py", "differs", str(target), "spec/safety.toml")]
    message = str(drifts[0])
    assert "safety_machine.py differs from what spec/safety.toml generates" in message
    assert "run `make generate`" in message


def test_check_drift_finds_a_stale_spec(spec_copy, gen_copy):
    text = spec_copy.read_text(encoding="utf-8")
    spec_copy.write_text(text.replace('escalate = { to = "error", actions = ["cancel_commands"] }',
                                      'escalate = { to = "error" }'), encoding="utf-8")
    stale = load_spec(spec_copy)
    drifts = check_drift(stale, gen_copy)
    # The sha256 in every header moved, so every file is stale.
    assert [(d.file, d.reason) for d in drifts] == [(name, "differs") for name in FILES]
    assert write_all(stale, gen_copy) == list(FILES)
    assert check_drift(stale, gen_copy) == []


def test_check_drift_finds_missing_and_extra_files(spec, gen_copy):
    (gen_copy / "safety.scxml").unlink()
    (gen_copy / "notes.txt").write_text("hand-made\n", encoding="utf-8")
    (gen_copy / "__pycache__").mkdir(exist_ok=True)  # never drift
    drifts = check_drift(spec, gen_copy)
    assert [(d.file, d.reason) for d in drifts] == [("safety.scxml", "missing"),
                                                    ("notes.txt", "extra")]
    assert "safety.scxml is missing" in str(drifts[0]) and "make generate" in str(drifts[0])
    assert "notes.txt is not generated from spec/safety.toml" in str(drifts[1])


def test_messages_name_repo_paths_inside_the_checkout(spec):
    drift = Drift("safety_machine.py", "differs", "src/beambots/_generated/safety_machine.py")
    assert str(drift) == (
        "src/beambots/_generated/safety_machine.py differs from what spec/safety.toml "
        "generates (hand edit or stale spec): run `make generate`")


def test_cli_check_passes_then_fails_with_the_fix(spec_copy, gen_copy):
    ok = run_cli("--check", "--out", str(gen_copy), str(spec_copy))
    assert ok.returncode == 0, ok.stderr
    edited = gen_copy / "safety_table.md"
    edited.write_text(edited.read_text(encoding="utf-8") + "hand edit\n", encoding="utf-8")
    bad = run_cli("--check", "--out", str(gen_copy), str(spec_copy))
    assert bad.returncode == 1
    assert f"{edited} differs from what spec/safety.toml generates" in bad.stderr
    assert "run `make generate`" in bad.stderr
    assert edited.read_text(encoding="utf-8").endswith("hand edit\n")  # --check writes nothing


def test_cli_writes_then_reports_up_to_date(spec_copy, tmp_path):
    out = tmp_path / "out"
    first = run_cli("--out", str(out), str(spec_copy))
    assert first.returncode == 0, first.stderr
    assert first.stdout.count("wrote ") == len(FILES)
    again = run_cli("--out", str(out), str(spec_copy))
    assert again.returncode == 0 and "already up to date" in again.stdout


def test_cli_exits_2_on_a_bad_spec(spec_copy, tmp_path):
    text = spec_copy.read_text(encoding="utf-8")
    spec_copy.write_text(text.replace('arm = { to = "armed" }', 'arm = { to = "flying" }'),
                         encoding="utf-8")
    result = run_cli("--check", "--out", str(tmp_path), str(spec_copy))
    assert result.returncode == 2
    assert "on.disarmed.arm.to" in result.stderr and "'flying'" in result.stderr
    assert not any(tmp_path.glob("*.py"))


def test_default_out_is_the_package_the_runtime_imports():
    import beambots._generated

    assert Path(beambots._generated.__file__).parent.resolve() == DEFAULT_OUT.resolve()
    assert os.path.isfile(DEFAULT_OUT / "safety_machine.py")
