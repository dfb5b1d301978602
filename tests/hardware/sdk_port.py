"""The port surface the vendor SDKs' packet handlers write to (dynamixel_sdk, scservo_sdk).

Both SDKs' ``PacketHandler`` call the same port methods (the Feetech SDK is a fork
of the Dynamixel one), so one recording port serves the packet tests of both.
"""

from __future__ import annotations


class RecordingPort:
    """Keeps every packet an SDK packet handler writes; answers nothing."""

    def __init__(self) -> None:
        self.is_using = False
        self.sent: list[bytes] = []

    def clearPort(self) -> None:  # noqa: N802 - SDK's name
        pass

    def writePort(self, packet: list[int]) -> int:  # noqa: N802
        self.sent.append(bytes(packet))
        return len(packet)

    # txRxPacket (ping) waits for a status packet: there is none.
    def setPacketTimeout(self, n: int) -> None:  # noqa: N802
        pass

    def readPort(self, n: int) -> bytes:  # noqa: N802
        return b""

    def isPacketTimeout(self) -> bool:  # noqa: N802
        return True


def sdk_bytes(fn, *args) -> bytes:
    """The first packet ``fn(port, *args)`` (an SDK handler method) writes."""
    port = RecordingPort()
    fn(port, *args)
    return port.sent[0]


def patient_port(sdk, path: str, timeout_ms: float = 5000.0):
    """An open SDK ``PortHandler`` on ``path`` that waits ``timeout_ms`` for every reply.

    The SDK resets its deadline per packet to ~34 ms (``setPacketTimeout``), which a
    simulator thread on a loaded machine misses; the cross-check is about bytes, not speed.
    """
    port = sdk.PortHandler(path)
    port.setPacketTimeout = lambda _length: port.setPacketTimeoutMillis(timeout_ms)
    assert port.openPort()
    return port
