"""The preamble every stateless disarm shares (``begin_disarm``, ``open_for_disarm``,
``open_can_for_disarm``): through each driver's public ``disarm``, bad opts come back as
the check's own message and a device that does not open as one ``Failed`` naming the
port (or interface) and saying what was NOT made safe; the CAN drivers' opts carry the
interface as ``can_bus_kwargs`` builds it."""

from __future__ import annotations

import re

import pytest

from beambots.errors import Failed
from beambots.hardware import can as bcan
from beambots.hardware import cia402, lx16a, maestro, myactuator, roboclaw, tic, vesc

# (disarm, opts beside the port, the name the message starts with (PORT: the port), what stays unsafe)
SERIAL = [
    (lx16a.LX16ABus.disarm, {"ids": [1, 2]}, "lx16a bus PORT (ids [1, 2])", "servos NOT unloaded"),
    (maestro.Maestro.disarm, {"channels": [0, 3]}, "maestro PORT (channels [0, 3])", "pulses NOT stopped"),
    (roboclaw.RoboClaw.disarm, {"addresses": [0x80, 0x81]}, "roboclaw PORT (addresses ['0x80', '0x81'])",
     "motors NOT stopped"),
    (tic.Tic.disarm, {}, "tic PORT", "NOT de-energized"),
    (tic.Tic.disarm, {"devices": [14]}, "tic PORT (devices [14])", "NOT de-energized"),
    (vesc.Vesc.disarm, {}, "vesc PORT", "motor NOT released"),
]


@pytest.mark.parametrize("disarm, extra, name, undone", SERIAL)
def test_a_serial_port_that_does_not_open_is_named_with_what_was_not_made_safe(tmp_path, disarm, extra, name,
                                                                                undone):
    port = str(tmp_path / "ttyUSB9")
    result = disarm({"port": port, **extra})
    assert isinstance(result, Failed), result
    pattern = rf"{re.escape(name.replace('PORT', port))}: cannot open port: .*ttyUSB9.*; {re.escape(undone)}"
    assert re.fullmatch(pattern, result.reason), result.reason


@pytest.mark.parametrize("disarm, driver", [(lx16a.LX16ABus.disarm, "lx16a"), (maestro.Maestro.disarm, "maestro"),
                                            (roboclaw.RoboClaw.disarm, "roboclaw"), (tic.Tic.disarm, "tic"),
                                            (vesc.Vesc.disarm, "vesc")])
def test_serial_opts_that_are_not_a_mapping_fail_with_the_checks_message_before_any_port_opens(disarm, driver):
    result = disarm(["/dev/ttyUSB0"])
    assert isinstance(result, Failed), result
    assert result.reason.startswith(f"{driver} disarm opts: must be a mapping with port"), result.reason
    assert "cannot open" not in result.reason


# (disarm, opts beside the interface, the name the message starts with, what stays unsafe)
CAN = [
    (cia402.CiA402Bus.disarm, {"nodes": [1, 2]}, "CANopen no-such-interface:x (nodes [1, 2])", "NO drive disabled"),
    (myactuator.RMDBus.disarm, {"ids": [3]}, "RMD no-such-interface:x (ids [3])", "NO motor disarmed"),
    (bcan.CanBus.disarm, {"motors": [{"protocol": "odrive", "id": 3}]}, "CAN no-such-interface:x (odrive id 3)",
     "NO motor disarmed"),
]


@pytest.mark.parametrize("disarm, extra, name, undone", CAN)
def test_a_can_interface_that_does_not_open_is_named_with_what_was_not_made_safe(disarm, extra, name, undone):
    result = disarm({"interface": "no-such-interface", "channel": "x", **extra})
    assert isinstance(result, Failed), result
    pattern = rf"{re.escape(name)}: cannot open the interface: .+; {re.escape(undone)}"
    assert re.fullmatch(pattern, result.reason, re.DOTALL), result.reason


@pytest.mark.parametrize("disarm, extra, name, undone", CAN)
def test_can_opts_with_an_empty_channel_fail_with_the_checks_message_before_any_interface_opens(disarm, extra, name,
                                                                                                undone):
    result = disarm({"interface": "virtual", "channel": "", **extra})
    assert isinstance(result, Failed), result
    assert "channel must be a python-can channel name (e.g. 'socketcan', 'can0'), got ''" in result.reason, result
    assert "cannot open" not in result.reason


@pytest.mark.parametrize("check, extra", [(cia402.check_opts, {"nodes": [1]}), (myactuator.check_opts, {"ids": [1]})])
def test_can_disarm_opts_carry_a_bitrate_only_when_one_was_given_and_read_back_the_same(check, extra):
    with_rate = check({"interface": "socketcan", "channel": "can0", "bitrate": 1_000_000, **extra}).opts()
    assert with_rate["interface"] == "socketcan" and with_rate["channel"] == "can0"
    assert with_rate["bitrate"] == 1_000_000
    assert check(with_rate).opts() == with_rate   # what is registered is what the disarm reads
    assert "bitrate" not in check({"interface": "virtual", "channel": "x", **extra}).opts()
