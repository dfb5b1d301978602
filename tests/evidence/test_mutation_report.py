"""The mutation report's sample and interval arithmetic (``mutation_report.py --sample``).

docs/testing.md gives the guardian's score from a random sample of its mutants with a
95 % interval; these check the two pieces that figure rests on.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mutation_report import load_sample, main, module_of, wilson

NAME = "beambots.guardian._server.xǁGuardianǁ_act__mutmut_7"


def test_wilson_matches_the_textbook_interval() -> None:
    # 90 of 100: the Wilson 95 % interval is 82.6-94.5 % (z = 1.96).
    lo, hi = wilson(90, 100)
    assert (round(lo, 3), round(hi, 3)) == (0.826, 0.945)
    lo, hi = wilson(100, 100)
    assert hi == pytest.approx(1.0) and round(lo, 3) == 0.963  # never the point estimate's false certainty
    assert wilson(0, 0) == (0.0, 1.0)  # nothing measured: nothing known


def test_a_sample_file_is_read_as_json_or_lines(tmp_path: Path) -> None:
    other = "beambots.guardian._client.xǁGuardianClientǁunregister__mutmut_1"
    as_json = tmp_path / "s.json"
    as_json.write_text(json.dumps([NAME, other]), encoding="utf-8")
    as_lines = tmp_path / "s.txt"
    as_lines.write_text(f"{NAME}\n{other}\n", encoding="utf-8")
    assert load_sample(as_json) == load_sample(as_lines) == {NAME, other}
    assert module_of(NAME) == "beambots.guardian._server"


@pytest.mark.parametrize("text", ["[]", "[1, 2]", "", "not-a-mutant-name"])
def test_a_sample_file_without_mutant_names_is_refused(tmp_path: Path, text: str) -> None:
    bad = tmp_path / "bad.txt"
    bad.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError):
        load_sample(bad)


@pytest.mark.parametrize(("text", "words"), [
    ("[not json", "not a JSON list"),
    ("[1, 2]", "expected mutant names"),
    (None, "No such file"),
])
def test_a_bad_sample_file_is_one_line_naming_it_before_mutmut_runs(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                                    text: str | None, words: str) -> None:
    bad = tmp_path / "bad.txt"
    if text is not None:
        bad.write_text(text, encoding="utf-8")
    assert main(["--sample", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mutation_report: --sample: ") and str(bad) in err and words in err
    assert "\n" not in err  # one line, no traceback
