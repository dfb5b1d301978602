"""Every edit a skeptical reviewer tried is refused by ``beambots verify FILE --no-drift``
with a named obligation and a trace; harmless edits (comments, docs, reordered rows and
tables, reordered keys) still pass.

Each edit is made to a copy of the real spec (with the reviewed equivalents list beside
it) and the real command runs on it, in process.
"""

from __future__ import annotations

import re
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from beambots import cli

REPO = Path(__file__).resolve().parents[2]
SPEC_PATH = REPO / "spec" / "safety.toml"

Edit = Callable[[str], str]


def key(table: str, name: str, value: str) -> Edit:
    """Set the line ``name = ...`` inside ``[table]`` to ``name = value``."""
    def edit(text: str) -> str:
        head = text.index(f"[{table}]\n")
        end = text.find("\n[", head + 1)
        end = len(text) if end < 0 else end
        new, n = re.subn(rf"(?m)^{name} = .*$", f"{name} = {value}", text[head:end])
        assert n == 1, (table, name)
        return text[:head] + new + text[end:]
    return edit


def cell(state: str, event: str, value: str) -> Edit:
    """Replace the ``event = {...}`` cell of ``[on.<state>]`` with ``event = <value>``."""
    return key(f"on.{state}", event, value)


def then(*edits: Edit) -> Edit:
    def edit(text: str) -> str:
        for e in edits:
            text = e(text)
        return text
    return edit


def add_event(name: str, kind: str, cells: dict[str, str]) -> Edit:
    def edit(text: str) -> str:
        text = text.replace("[events.arm_command_failed]\n",
                            f'[events.{name}]\nkind = "{kind}"\ndoc = "added"\n\n[events.arm_command_failed]\n')
        for state, value in cells.items():
            text = text.replace(f"[on.{state}]\n", f"[on.{state}]\n{name} = {value}\n")
        return text
    return edit


def drop_disarming(text: str) -> str:
    """A machine without a transient state: disarm goes straight to disarmed."""
    text = re.sub(r"\[states\.disarming\]\n(?:.+\n)+\n", "", text)
    text = re.sub(r"\[on\.disarming\]\n(?:.+\n)+\n", "", text)
    for e in ("disarm", "controller_shutdown", "process_lost"):
        text = cell("armed", e, '{ to = "disarmed", actions = ["cancel_commands", "run_callbacks"] }')(text)
    assert not re.search(r'(?m)^(to = |.*to = )"disarming"|^\[(states|on)\.disarming\]', text), "a disarming left"
    return text


CRC = '["cancel_commands", "run_callbacks"]'

# edit name -> (edit, an obligation that must refuse it)
REFUSED: dict[str, tuple[Edit, str]] = {
    "successful_disarm_lands_in_error": (cell("disarming", "callbacks_ok", '{ to = "error" }'),
                                         "disarm_success_lands_disarmed"),
    "successful_disarm_never_completes": (cell("disarming", "callbacks_ok", '{ to = "disarming" }'),
                                          "every_disarm_concludes"),
    "successful_disarm_rejected": (cell("disarming", "callbacks_ok", '{ reject = "no_disarm_in_progress" }'),
                                   "every_disarm_concludes"),
    "every_disarm_straight_to_error": (then(*(cell("armed", e, f'{{ to = "error", actions = {CRC} }}')
                                              for e in ("disarm", "controller_shutdown", "process_lost"))),
                                       "disarm_enters_disarming"),
    "disarm_keeps_commands_running": (cell("armed", "disarm", '{ to = "disarming", actions = ["run_callbacks"] }'),
                                      "leaving_armed_cancels_commands"),
    "escalate_keeps_commands_running": (cell("armed", "escalate", '{ to = "error" }'),
                                        "leaving_armed_cancels_commands"),
    "force_disarm_not_acknowledged": (cell("error", "force_disarm", '{ to = "disarmed" }'),
                                      "acknowledge_exactly_on_force_disarm"),
    "robot_down_in_error_skips_callbacks": (cell("error", "robot_down", '{ to = "error" }'),
                                            "robot_down_ends_in_error"),
    "robot_down_in_disarming_skips_callbacks": (cell("disarming", "robot_down", '{ to = "error" }'),
                                                "robot_down_ends_in_error"),
    "arm_while_disarming_code_changed": (cell("disarming", "arm", '{ reject = "busy" }'), "public_rejection_codes"),
    "arm_in_error_code_changed": (cell("error", "arm", '{ reject = "not_allowed" }'), "public_rejection_codes"),
    "disarmed_admits_no_command": (key("states.disarmed", "admits_commands", 'false\ncommand_reject = "not_allowed"'),
                                   "safe_and_armed_admit_commands"),
    "armed_admits_no_command": (key("states.armed", "admits_commands", 'false\ncommand_reject = "not_allowed"'),
                                "safe_and_armed_admit_commands"),
    "hardware_error_report_moves_armed_to_error": (
        add_event("hardware_error", "supervision", {"disarmed": '{ to = "disarmed" }', "armed": '{ to = "error" }',
                                                    "disarming": '{ to = "disarming" }', "error": '{ to = "error" }'}),
        "added_events_run_callbacks_on_live_hardware"),
    "controller_shutdown_relabelled_routing_and_rejected": (
        then(key("events.controller_shutdown", "kind", '"routing"'),
             cell("armed", "controller_shutdown", '{ reject = "already_armed" }')),
        "closed_vocabulary"),
    "disarm_while_disarming_reruns_callbacks": (
        cell("disarming", "disarm", '{ to = "disarming", actions = ["run_callbacks"] }'),
        "no_transient_self_loop_runs_callbacks"),
    "callbacks_before_cancel": (cell("armed", "disarm", '{ to = "disarming", actions = ["run_callbacks", '
                                     '"cancel_commands"] }'), "cancel_commands_before_callbacks"),
    "no_transient_state": (drop_disarming, "closed_vocabulary"),
}

HARMLESS: dict[str, Edit] = {
    "comments": lambda t: "# a reviewer's note\n" + t.replace("[on.armed]\n", "[on.armed]  # the live row\n"),
    "docs": lambda t: t.replace('doc = "Robot is ready to operate; actuators may move."',
                                'doc = "Armed: actuators may move."'),
    "rows_reordered": lambda t: _move_table(t, "[on.error]", "[on.disarmed]"),
    "tables_reordered": lambda t: _move_table(t, "[events.escalate]", "[events.arm]"),
    "keys_reordered": cell("armed", "disarm", '{ actions = ["cancel_commands", "run_callbacks"], to = "disarming" }'),
}


def _move_table(text: str, table: str, before: str) -> str:
    """Move the whole ``table`` (header to the next header) in front of ``before``."""
    head = text.index(table + "\n")
    end = text.index("\n[", head + 1) + 1
    block, rest = text[head:end], text[:head] + text[end:]
    at = rest.index(before + "\n")
    return rest[:at] + block.rstrip("\n") + "\n\n" + rest[at:]


@pytest.fixture
def spec_copy(tmp_path: Path) -> Callable[[Edit], Path]:
    def make(edit: Edit) -> Path:
        folder = tmp_path / "spec"
        folder.mkdir()
        shutil.copy(REPO / "spec" / "equivalent-mutants.toml", folder)
        path = folder / "safety.toml"
        text = SPEC_PATH.read_text()
        edited = edit(text)
        assert edited != text, "the edit changed nothing"
        path.write_text(edited)
        return path
    return make


def _verify(path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = cli.main(["verify", str(path), "--no-drift"])
    return code, capsys.readouterr().out


def _block(out: str, name: str) -> list[str]:
    """The report lines of obligation ``name`` (its FAILS line and what follows it)."""
    lines = out.splitlines()
    i = next(i for i, line in enumerate(lines) if re.match(rf"\s+FAILS\s+{name}\s", line))
    block = [lines[i]]
    for line in lines[i + 1:]:
        if not line.startswith("         "):
            break
        block.append(line)
    return block


@pytest.mark.parametrize("name", list(REFUSED))
def test_each_violation_is_refused_with_a_named_obligation_and_a_trace(
        name: str, spec_copy: Callable[[Edit], Path], capsys: pytest.CaptureFixture[str]) -> None:
    edit, obligation = REFUSED[name]
    code, out = _verify(spec_copy(edit), capsys)
    assert code == 1, out
    assert "verify: FAILED" in out
    assert re.search(rf"(?m)^\s+FAILS\s+{obligation}\s", out), out
    block = _block(out, obligation)
    assert any("why:" in line for line in block), block
    # A trace: this obligation's own, or (for a declaration-only refusal such as a relabel)
    # that of another obligation the same edit breaks.
    traces = [line for line in out.splitlines() if line.strip().startswith("trace:")]
    assert traces, out
    assert all(t.split("trace:", 1)[1].strip().startswith("disarmed") for t in traces), traces
    assert "systematic mutation: not run" in out  # a spec that fails its proofs has no score


def test_no_transient_state_fails_loudly_not_vacuously(spec_copy: Callable[[Edit], Path],
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    code, out = _verify(spec_copy(drop_disarming), capsys)
    assert code == 1
    assert "state 'disarming' (transient) is missing" in out
    for name in ("no_command_while_disarming", "no_arm_while_disarming", "every_disarm_concludes",
                 "disarm_success_lands_disarmed", "no_transient_self_loop_runs_callbacks"):
        block = " ".join(_block(out, name))
        assert "vacuous" in block or "cannot be checked" in block, (name, block)
    summary = next(line for line in out.splitlines() if line.startswith("obligations:"))
    assert "vacuous" in summary


@pytest.mark.parametrize("name", list(HARMLESS))
def test_harmless_edits_still_pass(name: str, spec_copy: Callable[[Edit], Path],
                                   capsys: pytest.CaptureFixture[str]) -> None:
    code, out = _verify(spec_copy(HARMLESS[name]), capsys)
    assert code == 0, out
    assert re.search(r"systematic mutation: (\d+)/(\d+) killed, (\d+) equivalent", out), out
    assert "UNLISTED" not in out
