"""The robot process of tests/fleet/test_fleet_reconnect_publish_lock.py.

Usage: ``python -m tests.fleet.fleet_reconnect_robot BROKER_PORT``.

A fleet robot whose broker connection runs through a small MQTT-aware proxy in this
process, so that the test can order two things that otherwise race:

1. the first connection is cut right after the robot's ``ONLINE`` (QoS 1) left, before
   its PUBACK: paho keeps it and re-sends it on the next connection (what a flapping
   link, or a client taking over the robot's client id, does);
2. on the second connection the link thread is made to wait just before it publishes
   the new ``ONLINE`` (where it once held a lock of its own, the one step made to wait:
   a link thread descheduled there for a GIL switch); the broker's PUBACK of the
   re-sent one is let through while it waits, and once paho's network thread is inside
   ``on_publish`` (holding paho's ``_out_message_mutex``) or done with it, the link
   thread goes on into ``client.publish``, which needs ``_out_message_mutex``.

With a callback that waits for a lock the link thread holds around that publish, both
threads block each other there for good. Prints ``staged`` once both threads are past
that point (or blocked at it), then reads one
line (an e-stop was published by the test) and prints ``held`` or ``not-held <state>``
after waiting for the fleet e-stop's hold.
"""

from __future__ import annotations

import select
import socket
import sys
import threading
import time
from typing import Any

from tests.fleet.fleet_helpers import NoopServo

from beambots import Actuator, Joint, Link, Robot, Settings, safety
from beambots.fleet import Fleet
from beambots.fleet import _messages as m

WAIT = 30.0


def _exact(sock: socket.socket, n: int) -> bytes | None:
    out = b""
    while len(out) < n:
        try:
            chunk = sock.recv(n - len(out))
        except OSError:
            return None
        if not chunk:
            return None
        out += chunk
    return out


def _packet(sock: socket.socket) -> bytes | None:
    """One whole MQTT control packet (fixed header, remaining length, body)."""
    head = _exact(sock, 1)
    if head is None:
        return None
    length, mult = 0, 1
    while True:
        b = _exact(sock, 1)
        if b is None:
            return None
        head += b
        length += (b[0] & 0x7F) * mult
        mult *= 128
        if not b[0] & 0x80:
            break
    body = _exact(sock, length) if length else b""
    return None if body is None else head + body


def _body(pkt: bytes) -> bytes:
    i = 1
    while pkt[i] & 0x80:
        i += 1
    return pkt[i + 1:]


class Proxy:
    def __init__(self, broker_port: int) -> None:
        self.broker_port = broker_port
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.first_mid: int | None = None
        self.at_lock = threading.Event()  # the link thread is about to publish its 2nd ONLINE
        self.conns = 0
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            robot, _ = self.listener.accept()
            self.conns += 1
            broker = socket.create_connection(("127.0.0.1", self.broker_port))
            n = self.conns
            threading.Thread(target=self._up, args=(robot, broker, n), daemon=True).start()
            threading.Thread(target=self._down, args=(broker, robot, n), daemon=True).start()

    def _up(self, robot: socket.socket, broker: socket.socket, n: int) -> None:
        while (pkt := _packet(robot)) is not None:
            if n == 1 and pkt[0] >> 4 == 3 and (pkt[0] >> 1) & 3 == 1:
                body = _body(pkt)
                tlen = int.from_bytes(body[:2], "big")
                if body[2:2 + tlen].endswith(b"/connection"):
                    self.first_mid = int.from_bytes(body[2 + tlen:4 + tlen], "big")
                    for s in (robot, broker):  # cut before the PUBACK can come back
                        s.shutdown(socket.SHUT_RDWR)
                    return
            broker.sendall(pkt)

    def _down(self, broker: socket.socket, robot: socket.socket, n: int) -> None:
        while (pkt := _packet(broker)) is not None:
            if n == 2 and pkt[0] >> 4 == 4 and int.from_bytes(_body(pkt)[:2], "big") == self.first_mid:
                assert self.at_lock.wait(WAIT), "the link thread never published its second ONLINE"
            try:
                robot.sendall(pkt)
            except OSError:
                return


def _frames_at(name: str, file_end: str) -> bool:
    """Whether some thread is (innermost frame) in function ``name`` of a file ending ``file_end``."""
    return any(f.f_code.co_name == name and f.f_code.co_filename.endswith(file_end)
               for f in sys._current_frames().values())


def _wait(pred: Any) -> bool:
    deadline = time.monotonic() + WAIT
    while not pred():
        if time.monotonic() > deadline:
            return False
        select.select([], [], [], 0.001)
    return True


def main() -> None:
    proxy = Proxy(int(sys.argv[1]))
    go_on = threading.Event()
    onlines = [0]
    original = m.connection

    def connection(header: Any, status: str) -> Any:
        if status == m.ONLINE:
            onlines[0] += 1
            if onlines[0] == 2:  # the link thread, about to publish the second ONLINE
                proxy.at_lock.set()
                go_on.wait(WAIT)
        return original(header, status)

    m.connection = connection
    cls = type("FlappedRobot", (Robot,), {
        "settings": Settings(fleet=Fleet(url=f"mqtt://127.0.0.1:{proxy.port}", serial_number="flapped", keepalive=2,
                                         deadman=5.0)),
        "topology": Link("base", Joint("j1", Actuator("servo", NoopServo)))})
    robot = cls.start()
    safety.arm(robot)
    assert proxy.at_lock.wait(WAIT), "no second connection"
    client = robot.fleet_link._client
    # paho's network thread has the PUBACK of the re-sent ONLINE: either inside
    # on_publish, its _out_message_mutex held (the message is popped only after), or done.
    assert _wait(lambda: _frames_at("_on_publish", "beambots/fleet/_link.py")
                 or proxy.first_mid not in client._out_messages), "the re-sent ONLINE's PUBACK never arrived"
    go_on.set()
    # The link thread goes on: blocked inside client.publish, or its ONLINE acknowledged.
    assert _wait(lambda: _frames_at("publish", "paho/mqtt/client.py")
                 or robot.fleet_link.wait_connected(0)), "the link thread never published its ONLINE"
    print("staged", flush=True)
    sys.stdin.readline()
    if _wait(lambda: robot.fleet_link.hold is not None):
        print("held", safety.state(robot), flush=True)
    else:
        print("not-held", safety.state(robot), flush=True)
    sys.stdin.readline()


if __name__ == "__main__":
    main()
