"""The robot gets its services from the installed assembly, in the order the start and stop need.

A recording assembly wraps the real one (``beambots._services.Assembly``): every service
is the real service, and each call is logged with the robot's safety state at that
moment, so the log shows where each service starts and stops relative to the boot and
the stop's disarm.
"""

from __future__ import annotations

import pytest

from beambots import Robot, Settings, _services
from beambots.errors import SafetyError
from beambots.robot import _services as seams


class Plain(Robot):
    name = "seam_bot"


def _with_journal(path):
    return type("SeamBot", (Robot,), {"name": "seam_bot", "settings": Settings(journal=str(path))})


class _Logged:
    """One service (or the journal), its calls logged with the robot's state."""

    def __init__(self, what, real, record):
        self._what, self._real, self._record = what, real, record

    def start(self, robot):
        self._record(f"{self._what}.start")
        self._real.start(robot)

    def stop(self):
        self._record(f"{self._what}.stop")
        self._real.stop()

    def close(self):
        self._record(f"{self._what}.close")
        self._real.close()

    @property
    def link(self):
        return self._real.link


class _LoggedGuardian:
    """The real guardian client, its stop and close logged."""

    def __init__(self, real, record):
        self._real, self._record = real, record

    def __getattr__(self, name):  # runner, journal_proxy, validate_registration, attach, ...
        return getattr(self._real, name)

    def clean_stop(self, robot_name):
        self._record("guardian.clean_stop")
        self._real.clean_stop(robot_name)

    def close(self):
        self._record("guardian.close")
        self._real.close()


class Recording:
    def __init__(self, controller, fail_operator=None):
        self.real = _services.Assembly()
        self.controller = controller
        self.fail_operator = fail_operator
        self.log: list[tuple[str, str]] = []

    def record(self, what):
        try:
            state = self.controller.state("seam_bot").value
        except SafetyError:
            state = "unregistered"
        self.log.append((what, state))

    def safety_services(self, name, settings, on_journal_failure):
        self.record("safety_services")
        made = self.real.safety_services(name, settings, on_journal_failure)
        journal = None if made.journal is None else _Logged("journal", made.journal, self.record)
        guardian = None if made.guardian is None else _LoggedGuardian(made.guardian, self.record)
        return seams.SafetyServices(journal=journal, recorder=made.recorder, guardian=guardian,
                                    initial_state=made.initial_state, initial_cause=made.initial_cause)

    def operator(self):
        service = _Logged("operator", self.real.operator(), self.record)
        if self.fail_operator is not None:
            def refuse(robot, error=self.fail_operator):
                self.record("operator.start")
                raise error
            service.start = refuse
        return service

    def fleet(self):
        return _Logged("fleet", self.real.fleet(), self.record)

    def note_journal(self, name, journal):
        self.record("note_journal")
        self.real.note_journal(name, journal)

    def check_settings(self, settings):
        self.real.check_settings(settings)


@pytest.fixture
def recording(controller, monkeypatch):
    made = Recording(controller)
    monkeypatch.setattr(seams, "_installed", made)
    return made


def test_services_start_after_registration_and_boot_and_stop_around_the_disarm(recording, controller, start,
                                                                               tmp_path):
    robot = start(_with_journal(tmp_path / "j.db"))
    controller.arm("seam_bot")
    robot.stop()
    assert recording.log == [
        ("safety_services", "unregistered"),  # before the registration: its journal gives the start state
        ("operator.start", "disarmed"),       # after the boot
        ("fleet.start", "disarmed"),
        ("note_journal", "disarmed"),
        ("operator.stop", "armed"),           # first at the stop: before the disarm
        ("fleet.stop", "disarmed"),           # after it: the fleet has seen the final state
        ("journal.close", "unregistered"),    # last
    ]


def test_the_guardian_stops_after_the_links_and_before_the_journal(recording, controller, start, tmp_path):
    robot = start(type("SeamBot", (Robot,), {"name": "seam_bot", "settings": Settings(
        journal=str(tmp_path / "j.db"), guardian=True)}))
    assert robot._guardian.healthy  # the real guardian process serves it
    controller.arm("seam_bot")
    robot.stop()
    assert [what for what, _ in recording.log] == [
        "safety_services", "operator.start", "fleet.start", "note_journal",
        "operator.stop", "fleet.stop", "guardian.clean_stop", "guardian.close", "journal.close"]


def test_a_service_that_fails_to_start_fails_the_start_and_nothing_is_left(controller, monkeypatch, tmp_path):
    made = Recording(controller, fail_operator=OSError("runtime folder /run/x is group-writable"))
    monkeypatch.setattr(seams, "_installed", made)
    with pytest.raises(OSError, match="group-writable"):
        _with_journal(tmp_path / "j.db").start(safety_controller=controller)
    assert [what for what, _ in made.log] == ["safety_services", "operator.start", "operator.stop", "fleet.stop",
                                             "journal.close"]
    assert "seam_bot" not in controller.robots()
    # The name is free again: the real assembly starts it.
    monkeypatch.setattr(seams, "_installed", made.real)
    Plain.start(safety_controller=controller).stop()


def test_without_an_installed_assembly_the_start_says_how_to_get_one(controller, monkeypatch):
    monkeypatch.setattr(seams, "_installed", None)
    with pytest.raises(RuntimeError, match="import beambots"):
        Plain.start(safety_controller=controller)
    assert "seam_bot" not in controller.robots()


def test_importing_beambots_installs_the_assembly():
    assert isinstance(seams.assembly(), _services.Assembly)


def test_install_makes_the_assembly_every_later_start_uses(monkeypatch):
    # beambots installs its assembly at import, before a test (or a mutant) runs: call it here.
    made = _services.Assembly()
    monkeypatch.setattr(seams, "_installed", None)
    seams.install(made)
    assert seams.assembly() is made
