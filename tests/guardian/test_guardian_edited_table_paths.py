"""A guardian following an edited ``process_lost`` row where the row says what the guardian
cannot do: reject the event (the robot is left where it was, after the step it had
announced), or list an action that has no meaning in the guardian (named in the log,
not run). The machine is generated from a copy of the spec with the row edited
(``beambots generate``), as in the conformance test; the robots are raw control
connections, so the test decides what each reported before it is lost.
"""

from __future__ import annotations

import socket
import subprocess
from pathlib import Path

from ghelpers import PY, WAIT, StandaloneGuardian, read_journal, send_control_hello

from beambots.guardian import _protocol as P
from beambots.guardian._decide import load_machine

ROOT = Path(__file__).resolve().parents[2]
ARMED_ROW = 'process_lost = { to = "disarming", actions = ["cancel_commands", "run_callbacks"] }'
DISARMED_ROW = 'process_lost = { to = "disarmed" }'


def _edited_machine(tmp_path: Path) -> str:
    spec = (ROOT / "spec" / "safety.toml").read_text(encoding="utf-8")
    for row in (ARMED_ROW, DISARMED_ROW):
        assert spec.count(row) == 1, f"the spec no longer has {row!r}: update this test's edit"
    spec = spec.replace(ARMED_ROW, 'process_lost = { reject = "already_armed" }')
    spec = spec.replace(DISARMED_ROW, 'process_lost = { to = "disarmed", actions = ["acknowledge"] }')
    copy = tmp_path / "edited.toml"
    copy.write_text(spec, encoding="utf-8")
    out = tmp_path / "edited_generated"
    res = subprocess.run([str(Path(PY).parent / "beambots"), "generate", str(copy), "--out", str(out), "--force"],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    return str(out)


def _control(path: str, robot: str, *lines: dict) -> socket.socket:
    """A robot's control connection that reports ``lines`` after its hello was welcomed."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(WAIT)
    s.connect(path)
    send_control_hello(s, P.encode({"type": "hello", "v": P.VERSION, "role": "control", "robot": robot,
                                    "window": 30.0}))
    welcome = P.LineReader(s).read_line()
    assert welcome is not None and P.decode(welcome, {"welcome"})
    for msg in lines:
        s.sendall(P.encode(msg))
    return s


def test_a_rejected_row_and_a_meaningless_action_are_logged_and_the_announced_step_still_counts(tmp_path, rundir,
                                                                                                journal_path):
    machine = _edited_machine(tmp_path)
    plan = load_machine(machine).lost("armed")
    assert plan.target is None and plan.rejected == "already_armed" and not plan.acts
    g = StandaloneGuardian(rundir / "guardian.sock", journal_path, window=30.0, extra=["--machine", machine])
    try:
        g.wait_log(r"deciding lost robots with the machine of .*edited_generated")
        # r1, disarmed: the row's action is one only a robot's own controller can perform.
        _control(g.socket, "r1", {"type": "state", "state": "disarmed", "cause": None}).close()
        g.wait_log(r"robot 'r1': action acknowledge of the process_lost cell has no meaning in the guardian")
        # r2 announced its arm and was lost before committing it: the step counts, and
        # from armed the edited row rejects the loss, so it stays armed.
        _control(g.socket, "r2", {"type": "state", "state": "disarmed", "cause": None},
                 {"type": "pending", "from_state": "disarmed", "to_state": "armed", "event": "arm",
                  "cause": "api"}).close()
        g.wait_log(r"robot 'r2' lost during its step disarmed -> armed \(arm\): committing it")
        g.wait_log(r"robot 'r2' lost while armed \(channel_closed\): the machine rejects process_lost there "
                   r"\(already_armed\)")
    finally:
        assert g.stop() == 0
    steps = [(r.robot, r.fields.get("from_state"), r.fields.get("to_state"), r.fields.get("event"))
             for r in read_journal(journal_path) if r.kind == "transition"]
    assert steps == [("r2", "disarmed", "armed", "arm")]
