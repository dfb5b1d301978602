"""Registry keyed by (robot, path): validation at registration, replace, keep, forget."""

from __future__ import annotations

import threading

import pytest

from beambots.errors import RegistrationError, SafetyError
from beambots.safety import SafetyController, SafetyState


def noop(opts) -> None:
    return None


@pytest.mark.parametrize("path, needle", [
    (["base", "servo"], "tuple"),
    ((), "non-empty tuple"),
    (("base", ""), "non-empty str"),
    (("base", 3), "non-empty str"),
    ("base/servo", "tuple"),
])
def test_bad_paths_are_refused_at_registration(ctl: SafetyController, path, needle) -> None:
    with pytest.raises(RegistrationError, match=needle) as info:
        ctl.register("r", path, noop)
    assert info.value.code == "invalid_registration" and "'r'" in str(info.value)


def test_disarm_must_be_callable(ctl: SafetyController) -> None:
    with pytest.raises(RegistrationError, match="base/servo.*callable") as info:
        ctl.register("r", ("base", "servo"), "not a function")
    assert isinstance(info.value, SafetyError) and info.value.code == "invalid_registration"


def test_opts_must_be_a_mapping(ctl: SafetyController) -> None:
    with pytest.raises(RegistrationError, match="mapping.*list"):
        ctl.register("r", ("servo",), noop, [("pin", 18)])
    ctl.register("r", ("servo",), noop, None)
    assert ctl.registrations("r")[0].opts == {}


def test_re_registration_replaces_the_entry(ctl: SafetyController) -> None:
    ran = []
    ctl.register("r", ("servo",), lambda o: ran.append("old"))
    ctl.register("r", ("other",), lambda o: ran.append("other"))
    ctl.register("r", ("servo",), lambda o: ran.append("new"))
    assert [e.path for e in ctl.registrations("r")] == [("servo",), ("other",)]
    ctl.arm("r")
    ctl.disarm("r")
    assert sorted(ran) == ["new", "other"]


def test_a_dead_components_entry_stays_and_still_runs(ctl: SafetyController) -> None:
    """Quick reference: "Can disarm callbacks run if my actuator process crashed? Yes"."""
    ran = threading.Event()

    def component() -> None:
        ctl.register("r", ("base", "j1", "servo"), lambda opts: ran.set(), {"pin": 18})
        raise_crash()

    def raise_crash() -> None:
        raise RuntimeError("servo driver crashed")

    errors = []
    t = threading.Thread(target=lambda: _capture(component, errors))
    t.start()
    t.join(30)
    assert not t.is_alive() and isinstance(errors[0], RuntimeError)
    ctl.arm("r")
    assert ctl.disarm("r").ok and ran.is_set()


def _capture(fn, errors) -> None:
    try:
        fn()
    except Exception as exc:
        errors.append(exc)


def test_entries_go_with_the_robot(ctl: SafetyController) -> None:
    ctl.register("r", ("servo",), noop)
    ctl.remove_robot("r")
    with pytest.raises(SafetyError) as info:
        ctl.registrations("r")
    assert info.value.code == "not_registered"
    ctl.add_robot("r")
    assert ctl.registrations("r") == [] and ctl.state("r") is SafetyState.DISARMED


def test_unregister(ctl: SafetyController) -> None:
    ctl.register("r", ("servo",), noop)
    assert ctl.unregister("r", ("servo",)) is True
    assert ctl.unregister("r", ("servo",)) is False


def test_two_robots_same_path_are_distinct(ctl: SafetyController) -> None:
    ctl.add_robot("b")
    ran = []
    ctl.register("r", ("servo",), lambda o: ran.append("r"))
    ctl.register("b", ("servo",), lambda o: ran.append("b"))
    ctl.arm("b")
    ctl.disarm("b")
    assert ran == ["b"]


def test_registration_validator_may_refuse(ctl: SafetyController) -> None:
    def guardian_check(path, disarm, opts) -> None:
        if not hasattr(disarm, "__module__") or disarm.__name__ == "<lambda>":
            raise ValueError("disarm must be importable by path")

    ctl.set_registration_validator("r", guardian_check)
    with pytest.raises(RegistrationError, match="refused: disarm must be importable") as info:
        ctl.register("r", ("servo",), lambda o: None)
    assert isinstance(info.value.__cause__, ValueError)
    ctl.register("r", ("servo",), noop)
    assert [e.path for e in ctl.registrations("r")] == [("servo",)]


def test_duplicate_robot_name_is_refused(ctl: SafetyController) -> None:
    with pytest.raises(SafetyError) as info:
        ctl.add_robot("r")
    assert info.value.code == "already_registered"
