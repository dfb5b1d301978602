"""Fleet settings: checked when made, errors name the field; the environment path."""

from __future__ import annotations

import pytest

from beambots import Settings
from beambots.errors import DefinitionError
from beambots.fleet import Fleet
from beambots.fleet._config import from_environment


def test_url_parts_and_credentials() -> None:
    f = Fleet(url="mqtts://robot%2F1:s%40cret@broker.local", manufacturer="acme", serial_number="arm-7")
    a = f.address
    assert (a.scheme, a.host, a.port, a.tls) == ("mqtts", "broker.local", 8883, True)
    assert f.credentials == ("robot/1", "s@cret")
    assert "s@cret" not in str(a) and "s@cret" not in repr(f)
    assert Fleet(url="mqtt://h", username="u", password="p").credentials == ("u", "p")
    shown = repr(Fleet(url="mqtt://arm:hunter2@h", password=None))
    assert "hunter2" not in shown and "arm:***@h" in shown
    assert "hunter2" not in repr(Settings(fleet=Fleet(url="mqtt://h", username="u", password="hunter2")))
    assert Fleet(url="mqtt://h:1884").address.port == 1884


@pytest.mark.parametrize("kwargs, words", [
    ({"url": "http://h"}, "scheme must be mqtt:// or mqtts://"),
    ({"url": "mqtt://"}, "no host"),
    ({"url": "mqtt://h:99999"}, "bad port"),
    ({"url": "mqtt://h/topic"}, "nothing after the port"),
    ({"url": "mqtt://u:secret@h/x"}, "u:***@h"),
    ({"url": 5}, "must be a string"),
    ({"url": "mqtt://h", "manufacturer": "a/b"}, "manufacturer"),
    ({"url": "mqtt://h", "serial_number": "arm+1"}, "serial_number"),
    ({"url": "mqtt://h", "interface": "#"}, "interface"),
    ({"url": "mqtt://h", "deadman": 0}, "deadman"),
    ({"url": "mqtt://h", "deadman": float("nan")}, "deadman"),
    ({"url": "mqtt://h", "deadman": True}, "deadman"),
    ({"url": "mqtt://h", "ca_file": "/ca.pem"}, "ca_file is for mqtts"),
    ({"url": "mqtt://a@h", "username": "b"}, "contradicts"),
    ({"url": "mqtt://h", "keepalive": 0}, "keepalive"),
    ({"url": "mqtt://h", "state_interval": 31}, "at least every 30 s"),
])
def test_bad_settings_name_the_problem(kwargs: dict, words: str) -> None:
    with pytest.raises(DefinitionError, match=None) as e:
        Fleet(**kwargs)
    assert words in str(e.value)
    assert "secret" not in str(e.value)


def test_settings_accepts_only_a_fleet() -> None:
    assert Settings(fleet=Fleet(url="mqtt://h")).fleet.address.host == "h"
    with pytest.raises(DefinitionError, match="fleet must be a beambots.fleet.Fleet"):
        Settings(fleet="mqtt://h")  # type: ignore[arg-type]


def test_environment() -> None:
    assert from_environment({}) is None
    f = from_environment({"BEAMBOTS_FLEET_URL": "mqtt://h:1", "BEAMBOTS_FLEET_MANUFACTURER": "acme",
                          "BEAMBOTS_FLEET_DEADMAN": "1.5"})
    assert f is not None and (f.manufacturer, f.deadman, f.serial_number) == ("acme", 1.5, None)
    with pytest.raises(DefinitionError, match="BEAMBOTS_FLEET_DEADMAN must be seconds"):
        from_environment({"BEAMBOTS_FLEET_URL": "mqtt://h", "BEAMBOTS_FLEET_DEADMAN": "soon"})
    with pytest.raises(DefinitionError, match="BEAMBOTS_FLEET_URL"):
        from_environment({"BEAMBOTS_FLEET_URL": "tcp://h"})
