"""README's "Changing the safety spec" works in the order it is written.

A copy of the checkout's spec and generated folder stands in for a maintainer's tree:
edit the spec (here: a comment and a doc line, which change its hash), `generate`,
`verify`. The drift check must pass after step 2, and fail before it (so step 3 really
checks something).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _beambots(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "beambots.cli", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=600)


def test_edit_generate_verify_in_the_documented_order(tmp_path):
    tree = tmp_path / "tree"
    (tree / "spec").mkdir(parents=True)
    shutil.copy(ROOT / "spec" / "safety.toml", tree / "spec" / "safety.toml")
    shutil.copytree(ROOT / "src" / "beambots" / "_generated", tree / "src" / "beambots" / "_generated",
                    ignore=shutil.ignore_patterns("__pycache__"))
    for extra in (ROOT / "spec").glob("*.toml"):
        if extra.name != "safety.toml":  # files the proofs read beside the spec
            shutil.copy(extra, tree / "spec" / extra.name)
    spec = tree / "spec" / "safety.toml"
    # 1. Edit: a comment and a doc string, nothing semantic.
    text = spec.read_text(encoding="utf-8")
    text = "# reviewed by the maintainer\n" + text.replace(
        'doc = "Robot is ready to operate; actuators may move."',
        'doc = "Robot is ready to operate; actuators may move when commanded."', 1)
    spec.write_text(text, encoding="utf-8")

    before = _beambots("verify", str(spec), cwd=tree)
    assert before.returncode == 1 and "drifted" in before.stdout, before.stdout[-2000:]

    # 2. Generate.
    gen = _beambots("generate", str(spec), cwd=tree)
    assert gen.returncode == 0, gen.stdout[-2000:] + gen.stderr[-2000:]
    assert "wrote" in gen.stdout

    # 3. Verify.
    after = _beambots("verify", str(spec), cwd=tree)
    assert after.returncode == 0, after.stdout[-3000:] + after.stderr[-2000:]
    assert "generated code matches the spec (no drift)" in after.stdout
    assert "when commanded" in (tree / "src" / "beambots" / "_generated" / "safety_machine.py").read_text()
