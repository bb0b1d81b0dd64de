"""Stand-ins for the tests: a transport that keeps what it is given and receives
nothing."""

from __future__ import annotations


class NullTransport:
    """A datagram transport (:class:`flypend.link.transport.Transport`) that sends
    nowhere (the frames are kept in :attr:`sent`) and receives nothing."""

    framing = "datagram"

    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def send(self, data: bytes) -> None:
        self.sent.append(data)

    def recv(self, timeout_s: float) -> bytes:
        return b""

    def close(self) -> None:
        pass
