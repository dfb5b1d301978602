"""Every Python block in the README and in docs/ is kept working.

A ```python block runs as it is (in a fresh interpreter, from the repository root),
unless the line before it declares otherwise:

- ``<!-- fragment -->``: a piece that leans on names from the prose around it (a
  robot class shown without its imports, a callback calling your hardware); it must
  still compile;
- ``<!-- signatures -->``: an outline of an API (signatures and types, not statements);
  it is not Python to run or compile, and says so.

So a snippet that stops working fails here, and a reader can tell at a glance which
blocks are complete programs.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
_FENCE = re.compile(r"^```python\s*$")
_MARK = re.compile(r"^<!--\s*(fragment|signatures)\s*-->\s*$")


def _blocks() -> list[tuple[str, int, str, str]]:
    """(file, line, mode, source) for every ```python block; mode run | fragment | signatures."""
    out = []
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]:
        lines = path.read_text(encoding="utf-8").splitlines()
        i = 0
        while i < len(lines):
            if _FENCE.match(lines[i]):
                start = i
                prev = lines[i - 1].strip() if i else ""
                m = _MARK.match(prev)
                i += 1
                body = []
                while i < len(lines) and lines[i].rstrip() != "```":
                    body.append(lines[i])
                    i += 1
                out.append((str(path.relative_to(ROOT)), start + 1, m.group(1) if m else "run",
                            "\n".join(body) + "\n"))
            i += 1
    return out


BLOCKS = _blocks()


def test_there_are_runnable_snippets():
    assert any(mode == "run" for _, _, mode, _ in BLOCKS)


@pytest.mark.parametrize("where,line,source", [(f, n, s) for f, n, m, s in BLOCKS if m == "run"],
                         ids=[f"{f}:{n}" for f, n, m, _ in BLOCKS if m == "run"])
def test_snippet_runs(where, line, source):
    res = subprocess.run([sys.executable, "-c", source], cwd=ROOT, capture_output=True, text=True,
                         timeout=300, env=dict(os.environ, BEAMBOTS_OPERATOR="off"))
    assert res.returncode == 0, f"{where}:{line}: the snippet failed:\n{res.stdout[-2000:]}\n{res.stderr[-3000:]}"


@pytest.mark.parametrize("where,line,source", [(f, n, s) for f, n, m, s in BLOCKS if m == "fragment"],
                         ids=[f"{f}:{n}" for f, n, m, _ in BLOCKS if m == "fragment"])
def test_fragment_compiles(where, line, source):
    compile(source, f"{where}:{line}", "exec")
