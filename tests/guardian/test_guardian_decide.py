"""The guardian's decision seam (``beambots.guardian._decide``): the machine and its loading."""

from __future__ import annotations

import subprocess

import pytest
from ghelpers import PY, WAIT

from beambots._generated import safety_machine as m
from beambots.guardian._decide import Machine, load_machine


def test_the_plan_of_every_state_is_the_process_lost_cell():
    machine = load_machine(None)
    for s in m.SafetyState:
        st = m.step(s, m.Event.PROCESS_LOST)
        plan = machine.lost(s.value)
        assert plan.source == s.value
        assert plan.target == (st.target.value if st.target is not None else None)
        assert plan.actions == tuple(a.value for a in st.actions)
        assert plan.transient == (st.target in m.TRANSIENT_STATES and st.target is not s
                                  and m.Action.RUN_CALLBACKS in st.actions)
        assert machine.watched(s.value) == plan.acts
    assert machine.live == frozenset(x.value for x in m.OPERATIONAL_STATES | m.TRANSIENT_STATES)
    # Which spec it decides with: the guardian logs this hash when it runs an edited machine.
    assert machine.sha256 == m.SPEC_SHA256 and len(machine.sha256) == 64


def test_unknown_states_are_not_watched_and_a_rejected_outcome_stays_put():
    machine = Machine()
    assert not machine.watched(None) and not machine.watched("dancing")
    with pytest.raises(ValueError, match="dancing"):
        machine.lost("dancing")
    # An outcome event the cell rejects (callbacks_ok while armed) leaves the state as it is.
    assert m.step(m.SafetyState.ARMED, m.Event.CALLBACKS_OK).reject is not None
    assert machine.after_callbacks(m.SafetyState.ARMED.value, True) == m.SafetyState.ARMED.value


def test_a_missing_machine_file_is_named(tmp_path):
    with pytest.raises(ValueError, match=r"nowhere\.py.*no such file"):
        load_machine(str(tmp_path / "nowhere.py"))
    with pytest.raises(ValueError, match=r"safety_machine\.py.*no such file"):
        load_machine(str(tmp_path))  # a folder without one


def test_a_module_that_is_not_a_generated_machine_is_refused(tmp_path):
    f = tmp_path / "safety_machine.py"
    f.write_text("x = 1\n")
    with pytest.raises(ValueError, match=r"is not a generated safety machine \(missing step, Event"):
        load_machine(str(tmp_path))


def test_a_machine_that_fails_to_import_is_named_with_its_error(tmp_path):
    f = tmp_path / "broken.py"
    f.write_text("raise RuntimeError('half-written file')\n")
    with pytest.raises(ValueError, match=r"broken\.py.*importing it failed: RuntimeError: half-written file"):
        load_machine(str(f))


def test_the_guardian_refuses_to_start_with_a_bad_machine(tmp_path):
    rundir = tmp_path / "run"
    rundir.mkdir(mode=0o700)
    res = subprocess.run([PY, "-m", "beambots.guardian", "--socket", str(rundir / "g.sock"), "--machine",
                          str(tmp_path / "absent.py")], capture_output=True, text=True, timeout=WAIT)
    assert res.returncode == 2
    assert "cannot start" in res.stderr and "absent.py" in res.stderr
