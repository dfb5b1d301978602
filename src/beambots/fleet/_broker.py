"""A throwaway Mosquitto on a free loopback port, for tests, the demo and the benchmark.

It writes its own configuration (listener, password file made with
``mosquitto_passwd``, ACL file) into a private temporary folder, starts ``mosquitto -c``
and waits until the port accepts connections; :meth:`LocalBroker.stop` kills it and
removes the folder. Nothing but 127.0.0.1 is ever touched. The ACL is the one
docs/fleet.md recommends (see :func:`acl_text`).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path

from ._mqtt import MAJOR, FleetUnavailable

__all__ = ["LocalBroker", "acl_text", "find_mosquitto"]

READY_SECONDS = 20.0  # a loaded machine may take a while to exec a broker


def find_mosquitto() -> tuple[str, str] | None:
    """(mosquitto, mosquitto_passwd) paths, or None when the broker is not installed."""
    extra = os.pathsep.join(("/usr/sbin", "/usr/local/sbin"))
    path = os.environ.get("PATH", "") + os.pathsep + extra
    broker = shutil.which("mosquitto", path=path)
    passwd = shutil.which("mosquitto_passwd", path=path)
    return (broker, passwd) if broker and passwd else None


def acl_text(interface: str, manufacturer: str, operators: tuple[str, ...]) -> str:
    """The ACL: a robot (user name = its serial number) may publish only its own
    connection/state/factsheet and read only its own instantActions and the fleet
    e-stop; only the operator accounts may publish instantActions and the e-stop."""
    base = f"{interface}/{MAJOR}"
    lines = ["# Robots: user name = serialNumber (%u); nothing but their own topics."]
    for t in ("connection", "state", "factsheet"):
        lines.append(f"pattern write {base}/{manufacturer}/%u/{t}")
    lines.append(f"pattern read {base}/{manufacturer}/%u/instantActions")
    lines.append(f"pattern read {base}/beambots/estop")
    for op in operators:
        lines += ["", f"# Operator {op}: reads everything of the fleet, commands robots, holds the e-stop.",
                  f"user {op}", f"topic read {base}/#",
                  f"topic write {base}/+/+/instantActions", f"topic write {base}/beambots/estop",
                  f"topic readwrite {base}/beambots/probe"]
    return "\n".join(lines) + "\n"


class LocalBroker:
    """A private Mosquitto (``with LocalBroker(...) as broker:``).

    Args:
        users: user name -> password (empty: anonymous access, no ACL).
        operators: which of ``users`` are operator accounts.
        interface, manufacturer: the topic levels the ACL is written for.
        tls: (certfile, keyfile) PEM paths; the listener then speaks TLS only.

    Attributes:
        port, host, folder, config_path.
    """

    def __init__(self, *, users: Mapping[str, str] | None = None, operators: tuple[str, ...] = (),
                 interface: str = "uagv", manufacturer: str = "beambots",
                 tls: tuple[str, str] | None = None) -> None:
        found = find_mosquitto()
        if found is None:
            raise FleetUnavailable("missing_broker", "mosquitto is not installed (apt-get install mosquitto)")
        self._mosquitto, self._passwd = found
        self.users = dict(users or {})
        unknown = set(operators) - set(self.users)
        if unknown:
            raise ValueError(f"operators {sorted(unknown)} are not among users {sorted(self.users)}")
        self.operators = operators
        self.interface = interface
        self.manufacturer = manufacturer
        self.tls = tls
        self.host = "127.0.0.1"
        self.port = 0
        self.folder = Path(tempfile.mkdtemp(prefix="beambots-mosquitto-"))
        self.config_path = self.folder / "mosquitto.conf"
        self.log_path = self.folder / "mosquitto.log"
        self._proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"{'mqtts' if self.tls else 'mqtt'}://{self.host}:{self.port}"

    def url_for(self, user: str) -> str:
        """The URL with ``user``'s credentials in it."""
        return f"{'mqtts' if self.tls else 'mqtt'}://{user}:{self.users[user]}@{self.host}:{self.port}"

    def _write_config(self, port: int) -> None:
        lines = [f"listener {port} {self.host}", "persistence false", f"log_dest file {self.log_path}",
                 "log_type error", "log_type warning", "log_type notice", "connection_messages true",
                 "max_keepalive 3600"]
        if os.geteuid() == 0:
            # As root Mosquitto drops to user 'mosquitto', who cannot read this private
            # folder; this broker is ours alone, so it keeps our identity instead.
            lines.append("user root")
        if self.users:
            pw = self.folder / "passwd"
            pw.touch(mode=0o600)
            for user, password in self.users.items():
                subprocess.run([self._passwd, "-b", str(pw), user, password], check=True,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            acl = self.folder / "acl"
            acl.write_text(acl_text(self.interface, self.manufacturer, self.operators))
            acl.chmod(0o600)
            lines += ["allow_anonymous false", f"password_file {pw}", f"acl_file {acl}"]
        else:
            lines.append("allow_anonymous true")
        if self.tls:
            cert, key = self.tls
            lines += [f"certfile {cert}", f"keyfile {key}"]
        self.config_path.write_text("\n".join(lines) + "\n")

    def start(self) -> LocalBroker:
        """Start on a free port (retrying if another process takes it first).

        Raises:
            FleetUnavailable: ``broker_failed`` with the broker's log when it cannot start.
        """
        for _ in range(5):
            port = _free_port()
            self._write_config(port)
            self._proc = subprocess.Popen([self._mosquitto, "-c", str(self.config_path)],
                                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            if self._wait_ready(port):
                self.port = port
                return self
            self._reap()
        raise FleetUnavailable("broker_failed", f"mosquitto did not start: {self.log()}")

    def _wait_ready(self, port: int) -> bool:
        deadline = time.monotonic() + READY_SECONDS
        while time.monotonic() < deadline:
            assert self._proc is not None
            if self._proc.poll() is not None:
                return False
            try:
                with socket.create_connection((self.host, port), timeout=1.0):
                    return True
            except OSError:
                time.sleep(0.02)  # polling a port that is not listening yet: nothing to wait on
        return False

    def log(self) -> str:
        text = self.log_path.read_text(errors="replace") if self.log_path.exists() else ""
        if self._proc is not None and self._proc.stderr is not None and self._proc.poll() is not None:
            text += self._proc.stderr.read().decode(errors="replace")
        return text.strip() or "(no log)"

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def kill(self) -> None:
        """SIGKILL the broker (a crash, for the deadman); the folder stays for restart()."""
        if self._proc is not None and self._proc.poll() is None:
            self._proc.send_signal(signal.SIGKILL)
            self._proc.wait()

    def restart(self) -> None:
        """Start again on the same port (after :meth:`kill`)."""
        self._reap()
        self._proc = subprocess.Popen([self._mosquitto, "-c", str(self.config_path)],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        if not self._wait_ready(self.port):
            raise FleetUnavailable("broker_failed", f"mosquitto did not restart: {self.log()}")

    def _reap(self) -> None:
        if self._proc is None:
            return
        if self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        if self._proc.stderr is not None:
            self._proc.stderr.close()
        self._proc = None

    def stop(self) -> None:
        self._reap()
        shutil.rmtree(self.folder, ignore_errors=True)

    def __enter__(self) -> LocalBroker:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]

