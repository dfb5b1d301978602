"""The safety controller's argument checks and its ``fire`` entry for ``arm``: wrong arguments
are refused with a message naming them and leave nothing registered; ``fire(..., "arm")`` arms
through the same admission as ``arm``."""

from __future__ import annotations

import pytest

from beambots.errors import SafetyError
from beambots.safety import SafetyController


@pytest.fixture
def bare():
    c = SafetyController(install_shutdown_hooks=False)
    yield c
    c.shutdown()


@pytest.mark.parametrize("name", ["", 7, None])
def test_a_robot_name_that_is_not_a_non_empty_str_is_refused(bare, name):
    with pytest.raises(TypeError, match=f"robot name must be a non-empty str, got {name!r}"):
        bare.add_robot(name)
    assert bare.robots() == []


def test_a_registration_validator_that_is_not_callable_is_refused(bare):
    with pytest.raises(TypeError, match="registration_validator must be callable, got 'strict'"):
        bare.add_robot("r", registration_validator="strict")
    assert bare.robots() == []


def test_hooks_that_do_not_implement_robot_hooks_are_refused_and_the_old_ones_stay(bare):
    bare.add_robot("r")
    with pytest.raises(TypeError, match="hooks must implement RobotHooks, got 'hooks'"):
        bare.set_launcher("r", None, hooks="hooks")
    with pytest.raises(TypeError, match="launcher must implement CommandLauncher, got 'launcher'"):
        bare.set_launcher("r", "launcher")
    assert bare.launcher_of("r") is None


def test_removing_a_robot_that_is_not_registered_is_not_registered(bare):
    with pytest.raises(SafetyError) as err:
        bare.remove_robot("ghost")
    assert err.value.code == "not_registered"
    assert "ghost" in str(err.value)


def test_fire_arm_arms_like_arm_and_a_second_is_already_armed(bare):
    bare.add_robot("r")
    assert bare.fire("r", "arm", cause="api") == "armed"
    assert bare.state("r") == "armed"
    with pytest.raises(SafetyError) as err:
        bare.fire("r", "arm", cause="api")
    assert err.value.code == "already_armed"
    assert bare.state("r") == "armed"
