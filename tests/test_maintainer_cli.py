"""The maintainer commands through the ``beambots`` entry point."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from beambots.cli import main

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def checkout(tmp_path):
    """A copy of the spec (with the reviewed list beside it) and the generated folder,
    laid out as in the repo."""
    (tmp_path / "spec").mkdir()
    for f in (ROOT / "spec").glob("*.toml"):
        shutil.copy(f, tmp_path / "spec" / f.name)
    shutil.copytree(ROOT / "src/beambots/_generated", tmp_path / "src/beambots/_generated",
                    ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path


def test_verify_passes_on_the_real_spec(capsys):
    assert main(["verify"]) == 0
    out = capsys.readouterr().out
    m = re.search(r"systematic mutation: (\d+)/(\d+) killed, (\d+) equivalent", out)
    assert m, out
    killed, total, equivalent = map(int, m.groups())
    assert killed + equivalent == total and killed > 300
    assert "UNLISTED" not in out
    assert "holds  no_arm_from_error" in out and "no drift" in out


def test_hand_edit_of_a_generated_file_fails_verify_naming_it(checkout, capsys):
    f = checkout / "src/beambots/_generated/safety_machine.py"
    f.write_text(f.read_text().replace('Step(_S.ARMED, (), None)', 'Step(_S.ARMED, (), None) ', 1))
    assert main(["verify", str(checkout / "spec/safety.toml")]) == 1
    out = capsys.readouterr().out
    assert "safety_machine.py differs" in out and "make generate" in out


def test_spec_edit_without_regeneration_fails_verify(checkout, capsys):
    spec = checkout / "spec/safety.toml"
    spec.write_text(spec.read_text().replace('doc = "Per-robot safety state', 'doc = "Per robot safety state'))
    assert main(["verify", str(spec)]) == 1
    out = capsys.readouterr().out
    assert "drifted" in out and "safety_machine.py" in out
    assert main(["generate", str(spec)]) == 0
    assert main(["verify", str(spec)]) == 0


def test_bad_spec_exits_2_naming_file_and_key(checkout, capsys):
    spec = checkout / "spec/safety.toml"
    spec.write_text(spec.read_text().replace('arm = { to = "armed" }', 'arm = { to = "flying" }'))
    assert main(["verify", str(spec)]) == 2
    err = capsys.readouterr().err
    assert "safety.toml:" in err and "on.disarmed.arm.to" in err and "'flying'" in err


def test_proof_failure_exits_1_with_a_trace(checkout, capsys):
    spec = checkout / "spec/safety.toml"
    spec.write_text(spec.read_text().replace('arm = { reject = "in_error" }', 'arm = { to = "armed" }'))
    assert main(["verify", "--no-drift", str(spec)]) == 1
    out = capsys.readouterr().out
    assert "FAILS" in out and "no_arm_from_error" in out and "-arm-> armed" in out


def test_diagram_prints_mermaid(capsys):
    assert main(["diagram"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("%% Generated from spec/safety.toml") and "stateDiagram-v2" in out


def test_console_script_runs():
    exe = Path(sys.executable).with_name("beambots")
    r = subprocess.run([str(exe), "diagram"], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 0 and "disarmed --> armed : arm" in r.stdout
