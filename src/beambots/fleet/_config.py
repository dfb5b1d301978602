"""``Fleet``: where a robot meets its fleet (broker URL, VDA 5050 identity, deadman).

Parsed and checked when the settings are made, so a bad URL is a definition error at
class creation, not a surprise at start. Importing this module needs no MQTT client.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from urllib.parse import unquote, urlsplit

from ..errors import DefinitionError

__all__ = ["Fleet", "BrokerAddress", "ENV_URL", "ENV_MANUFACTURER", "ENV_DEADMAN", "ENV_CA_FILE",
           "from_environment"]

ENV_URL = "BEAMBOTS_FLEET_URL"
ENV_MANUFACTURER = "BEAMBOTS_FLEET_MANUFACTURER"
ENV_DEADMAN = "BEAMBOTS_FLEET_DEADMAN"
ENV_CA_FILE = "BEAMBOTS_FLEET_CA_FILE"

# VDA 5050 "Topic levels": a serial number uses A-Z a-z 0-9 _ . : - only; the same
# rule keeps '/', '+', '#' and '$' out of every topic level we build.
_LEVEL = re.compile(r"[A-Za-z0-9_.:-]+")
_DEFAULT_PORT = {"mqtt": 1883, "mqtts": 8883}
STATE_INTERVAL_MAX = 30.0  # VDA 5050 "State": at least every 30 seconds


@dataclass(frozen=True)
class BrokerAddress:
    """A parsed broker URL: ``mqtt://[user[:password]@]host[:port]`` or ``mqtts://...``."""

    scheme: str
    host: str
    port: int
    username: str | None
    password: str | None

    @property
    def tls(self) -> bool:
        return self.scheme == "mqtts"

    def __str__(self) -> str:  # never prints the password
        who = f"{self.username}@" if self.username else ""
        return f"{self.scheme}://{who}{self.host}:{self.port}"


def parse_url(url: object, what: str = "Fleet: url") -> BrokerAddress:
    """Parse a broker URL, naming ``what`` in every complaint.

    Raises:
        DefinitionError: not a string, another scheme, no host, a bad port, a path.
    """
    if not isinstance(url, str) or not url:
        raise DefinitionError(f"{what} must be a string like mqtt://host:1883, got {url!r}")
    parts = urlsplit(url)
    if parts.scheme not in _DEFAULT_PORT:
        raise DefinitionError(f"{what}: scheme must be mqtt:// or mqtts://, got {parts.scheme or 'none'!r} "
                              f"in {_redact(url)!r}")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise DefinitionError(f"{what}: expected mqtt[s]://[user[:password]@]host[:port] with nothing after "
                              f"the port, got {_redact(url)!r}")
    try:
        port = parts.port
    except ValueError as exc:
        raise DefinitionError(f"{what}: bad port in {_redact(url)!r}: {exc}") from None
    if not parts.hostname:
        raise DefinitionError(f"{what}: no host in {_redact(url)!r}")
    return BrokerAddress(parts.scheme, parts.hostname, port or _DEFAULT_PORT[parts.scheme],
                         unquote(parts.username) if parts.username else None,
                         unquote(parts.password) if parts.password is not None else None)


def _redact(url: str) -> str:
    parts = urlsplit(url)
    if parts.password is None:
        return url
    return url.replace(f":{parts.password}@", ":***@", 1)


def check_level(value: object, what: str) -> str:
    """A topic level (manufacturer, serial number, interface): VDA 5050's characters only."""
    if not isinstance(value, str) or not _LEVEL.fullmatch(value):
        raise DefinitionError(f"{what} must be non-empty and use only A-Z a-z 0-9 _ . : - (it becomes an "
                              f"MQTT topic level), got {value!r}")
    return value


@dataclass(frozen=True, repr=False)
class Fleet:
    """A robot's fleet membership: ``Settings(fleet=Fleet(...))``.

    Args:
        url: the broker, ``mqtt://host:1883`` or ``mqtts://host:8883`` (TLS); user
            name and password may be given in it (``mqtt://user:secret@host``).
        manufacturer: VDA 5050 manufacturer (a topic level).
        serial_number: VDA 5050 serial number; None means the robot's name.
        interface: first topic level (VDA 5050 ``interfaceName``).
        deadman: seconds an ARMED robot may be without its broker connection before
            it disarms itself (cause ``fleet_link_lost``); None for no deadman. A
            software layer under, never instead of, a hardware wireless e-stop.
        username, password: broker credentials when not in the URL.
        ca_file: PEM file of the CA that signed the broker's certificate (mqtts).
        keepalive: MQTT keepalive in whole seconds; a silently dead link is noticed
            within about twice this (a closed one at once).
        state_interval: the longest gap between two state messages (at most 30 s).
    """

    url: str
    manufacturer: str = "beambots"
    serial_number: str | None = None
    interface: str = "uagv"
    deadman: float | None = None
    username: str | None = None
    password: str | None = field(default=None, repr=False)
    ca_file: str | None = None
    keepalive: int = 2
    state_interval: float = STATE_INTERVAL_MAX

    def __post_init__(self) -> None:
        address = parse_url(self.url)
        check_level(self.manufacturer, "Fleet: manufacturer")
        check_level(self.interface, "Fleet: interface")
        if self.serial_number is not None:
            check_level(self.serial_number, "Fleet: serial_number")
        if self.deadman is not None and (isinstance(self.deadman, bool) or not isinstance(self.deadman, (int, float))
                                         or not math.isfinite(self.deadman) or self.deadman <= 0):
            raise DefinitionError(f"Fleet: deadman must be a positive number of seconds or None, got {self.deadman!r}")
        for name in ("username", "password", "ca_file"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, str) or not v):
                raise DefinitionError(f"Fleet: {name} must be a non-empty string or None, got {v!r}")
        if self.username is not None and address.username is not None and self.username != address.username:
            raise DefinitionError(f"Fleet: username {self.username!r} contradicts the URL's {address.username!r}")
        if self.ca_file is not None and not address.tls:
            raise DefinitionError(f"Fleet: ca_file is for mqtts:// brokers; url {address} is plain mqtt://")
        if isinstance(self.keepalive, bool) or not isinstance(self.keepalive, int) or not 1 <= self.keepalive <= 3600:
            raise DefinitionError(f"Fleet: keepalive must be whole seconds in 1..3600, got {self.keepalive!r}")
        si = self.state_interval
        if isinstance(si, bool) or not isinstance(si, (int, float)) or not math.isfinite(si) or not 0 < si <= STATE_INTERVAL_MAX:
            raise DefinitionError(f"Fleet: state_interval must be seconds in (0, {STATE_INTERVAL_MAX:g}] "
                                  f"(VDA 5050: a state at least every 30 s), got {si!r}")

    def __repr__(self) -> str:  # the URL may carry a password: never print it
        return (f"Fleet(url={_redact(self.url)!r}, manufacturer={self.manufacturer!r}, "
                f"serial_number={self.serial_number!r}, interface={self.interface!r}, deadman={self.deadman!r})")

    @property
    def address(self) -> BrokerAddress:
        return parse_url(self.url)

    @property
    def credentials(self) -> tuple[str | None, str | None]:
        """(username, password): the URL's, else the fields'."""
        a = self.address
        return (a.username or self.username, a.password if a.password is not None else self.password)


def from_environment(environ: Mapping[str, str] | None = None) -> Fleet | None:
    """The fleet every robot of this process joins when ``BEAMBOTS_FLEET_URL`` is set.

    ``BEAMBOTS_FLEET_MANUFACTURER``, ``BEAMBOTS_FLEET_DEADMAN`` (seconds) and
    ``BEAMBOTS_FLEET_CA_FILE`` refine it; the serial number is the robot's name.

    Raises:
        DefinitionError: a variable is malformed (the message names it).
    """
    env = os.environ if environ is None else environ
    url = env.get(ENV_URL)
    if not url:
        return None
    kwargs: dict[str, object] = {"url": url}
    if env.get(ENV_MANUFACTURER):
        kwargs["manufacturer"] = env[ENV_MANUFACTURER]
    if env.get(ENV_DEADMAN):
        try:
            kwargs["deadman"] = float(env[ENV_DEADMAN])
        except ValueError:
            raise DefinitionError(f"{ENV_DEADMAN} must be seconds, got {env[ENV_DEADMAN]!r}") from None
    if env.get(ENV_CA_FILE):
        kwargs["ca_file"] = env[ENV_CA_FILE]
    try:
        return Fleet(**kwargs)  # type: ignore[arg-type]
    except DefinitionError as exc:
        raise DefinitionError(f"from the environment ({ENV_URL}...): {exc}") from None
