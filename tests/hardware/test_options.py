"""The option checks every driver shares (beambots.hardware._options)."""

from __future__ import annotations

import math

import pytest

from beambots.hardware._options import check_baudrate, check_port, check_seconds, reject_unknown


def test_unknown_component_options_are_named_with_the_expected_ones_sorted():
    with pytest.raises(ValueError) as exc:
        reject_unknown({"port": 1, "zeta": 2, "alpha": 3}, frozenset({"port", "baudrate"}), "EStop base/e")
    assert str(exc.value) == "EStop base/e: unknown option(s) ['alpha', 'zeta'] (expected baudrate, port)"


def test_unknown_disarm_keys_list_the_expected_ones_in_their_order():
    with pytest.raises(ValueError) as exc:
        reject_unknown({"baud": 1}, ("port", "baudrate", "ids"), "dynamixel disarm opts", what="key(s)")
    assert str(exc.value) == "dynamixel disarm opts: unknown key(s) ['baud'] (expected port, baudrate, ids)"


def test_known_keys_pass():
    reject_unknown({"port": "loop://"}, ("port", "baudrate"), "x")
    assert check_port("loop://", "x") == "loop://"
    assert check_baudrate(57600, "x") == 57600
    assert check_seconds("poll", 1, "x") == 1.0 and isinstance(check_seconds("poll", 1, "x"), float)


@pytest.mark.parametrize("check, value, message", [
    (check_port, "", "w: port must be a device path or pyserial URL, got ''"),
    (check_port, None, "w: port must be a device path or pyserial URL, got None"),
    (check_baudrate, True, "w: baudrate must be a positive int, got True"),
    (check_baudrate, 0, "w: baudrate must be a positive int, got 0"),
    (check_baudrate, 9600.0, "w: baudrate must be a positive int, got 9600.0"),
])
def test_bad_port_and_baudrate_are_named(check, value, message):
    with pytest.raises(ValueError) as exc:
        check(value, "w")
    assert str(exc.value) == message


@pytest.mark.parametrize("value", [0, -1, True, math.inf, math.nan, "0.1", None])
def test_bad_seconds_are_named(value):
    with pytest.raises(ValueError) as exc:
        check_seconds("window", value, "w")
    assert str(exc.value) == f"w: window must be a positive number of seconds, got {value!r}"
