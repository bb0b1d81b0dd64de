"""MAVLink frames for the emulated radio's links: what an endpoint sends, frame by frame.

- :class:`FrameFeed` cuts what an endpoint receives into whole MAVLink 1/2 frames with
  the project's :class:`~flypend.link.framing.FrameSplitter` and names each one by its
  message (the counters' kinds). CRCs and signatures are not checked: a frame is
  forwarded as its sender framed it, so messages of any dialect pass. Bytes that are
  not part of a frame are counted (``garbage_bytes``) and dropped: the radio's unit is
  the frame, and a stray fragment would only make the receiver resynchronise.

Used by :class:`flypend.link.transport.LinkEmulator` (``flypend radio``: every frame
from A crosses the uplink to B, every frame from B the downlink to A, each on its
own) and :class:`flypend.link.transport.RadioTransport` (the client-side radio of
``flypend control --loss ...``); threads and sockets live there.
"""

from __future__ import annotations

from typing import Literal

from . import dialect as _dialect
from .framing import FrameSplitter, frame_bounds, frame_msgid

__all__ = ["FrameFeed", "message_name"]

_mod = _dialect.mavlink()
_NAMES: dict[int, str] = {mid: cls.msgname for mid, cls in _mod.mavlink_map.items()}
_OTHER: dict[int, str] | None = None


def message_name(msgid: int) -> str:
    """The MAVLink message name of ``msgid`` (the project's dialect, then
    ArduPilot's), ``MSG_<id>`` if neither has it, ``MAVLINK_GARBLED`` for -1."""
    global _OTHER
    name = _NAMES.get(msgid)
    if name is not None:
        return name
    if msgid < 0:
        return "MAVLINK_GARBLED"
    if _OTHER is None:
        try:
            from pymavlink.dialects.v20 import ardupilotmega as apm

            _OTHER = {mid: cls.msgname for mid, cls in apm.mavlink_map.items()}
        except Exception:  # a pymavlink without it: ids stay numbers
            _OTHER = {}
    return _OTHER.get(msgid, f"MSG_{msgid}")


class FrameFeed:
    """Bytes of one endpoint in, ``(name, frame)`` out (module doc).

    Parameters
    ----------
    framing : {"datagram", "stream"}
        ``"datagram"``: each :meth:`feed` is whole frames (UDP: a frame cut short is
        garbage); ``"stream"``: frames may be split anywhere (TCP, serial, pty).
    """

    def __init__(self, framing: Literal["datagram", "stream"]) -> None:
        self.framing = framing
        self._splitter = FrameSplitter()

    @property
    def garbage_bytes(self) -> int:
        return self._splitter.garbage_bytes

    def flush(self) -> int:
        """Drop a partial frame (a stream that ended and starts anew); the bytes dropped
        (counted in :attr:`garbage_bytes`)."""
        return self._splitter.flush()

    def feed(self, data: bytes) -> list[tuple[str, bytes]]:
        if self.framing == "datagram":
            # whole MAVLink 2 frames back to back (the usual datagram): the frames the
            # splitter would cut, with no garbage, without it
            bounds = frame_bounds(data) if type(data) is bytes else None
            if bounds is None:
                frames = self._splitter.feed(data)
                self._splitter.flush()
            elif len(bounds) == 1:
                frames = [data]
            else:
                frames = [data[a:b] for a, b in bounds]
        else:
            frames = self._splitter.feed(data)
        names = _NAMES
        return [(names.get(frame_msgid(f)) or message_name(frame_msgid(f)), f) for f in frames]
