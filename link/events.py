"""MAVLink EVENT (id 410): the frame, and PX4's event metadata that gives it a text.

pymavlink 2.4.50 has no EVENT in any dialect, so a :class:`flypend.link.codec.LinkEnd`
sees it as an unknown id. This module decodes the frame itself, per the MAVLink
``EVENT`` definition (common.xml of current MAVLink; wire order by field size):

====================  ========  =====================================================
field                 type      meaning
====================  ========  =====================================================
id                    uint32    event id: component namespace << 24 | sub id
event_time_boot_ms    uint32    sender's time stamp [ms]
sequence              uint16    sequence number (wraps)
destination_component uint8
destination_system    uint8
log_levels            uint8     external level in bits 0-3, internal in bits 4-7
arguments             uint8[40] arguments, little endian, in the event's order
====================  ========  =====================================================

CRC extra 160 (computed from that definition the way mavgen does; a test checks it).

The texts come from PX4's event metadata, ``all_events.json`` (or ``.json.xz``,
shipped with every PX4 build, e.g. ``share/all_events.json.xz``): per component
(``"1"`` = PX4), event groups holding events by sub id, each with a ``message``
template (``{1}``, ``{2:.1}`` or ``{3:.1m}`` refer to the arguments, from 1) and typed
arguments (integer and float types, or an enum of the same file). flypend never
ships the file: pass its path (``flypend control --px4-events FILE`` or the
environment variable ``FLYPEND_PX4_EVENTS``).
"""

from __future__ import annotations

import json
import lzma
import re
import struct
from pathlib import Path

from . import _wire
from .framing import MSGID_EVENT, is_one_frame_v2
from .messages import MAV_SEVERITY_NAMES, Event

__all__ = [
    "EVENT_MSGID",
    "EVENT_CRC_EXTRA",
    "EventMetadata",
    "decode_event_frame",
    "pack_event_frame",
    "severity_of",
]

EVENT_MSGID = MSGID_EVENT
EVENT_CRC_EXTRA = 160
_EVENT = struct.Struct("<IIHBBB40s")
_ARG_TYPES = {
    "uint8_t": "B",
    "int8_t": "b",
    "uint16_t": "H",
    "int16_t": "h",
    "uint32_t": "I",
    "int32_t": "i",
    "uint64_t": "Q",
    "int64_t": "q",
    "float": "f",
}
_PLACEHOLDER = re.compile(r"\{(\d+)(?::([^}]*))?\}")
_TAG = re.compile(r"</?[a-z]+[^>]*>")


def decode_event_frame(frame: bytes | bytearray) -> tuple[Event, int] | None:
    """Decode one whole MAVLink 2 EVENT frame.

    Returns
    -------
    (Event, destination_system) or None
        None if ``frame`` is not an EVENT frame of consistent length with a good CRC
        (the signature, if any, is the caller's to check).
    """
    if not is_one_frame_v2(frame):
        return None
    mlen = frame[1]
    if frame[7] | (frame[8] << 8) | (frame[9] << 16) != EVENT_MSGID:
        return None
    if not _wire.crc_ok(bytes(frame), mlen, bytes((EVENT_CRC_EXTRA,))):
        return None
    payload = bytes(frame[10 : 10 + mlen]).ljust(_EVENT.size, b"\0")  # trailing zeros cut
    eid, tb, seq, _dcomp, dsys, levels, args = _EVENT.unpack(payload[: _EVENT.size])
    return Event(eid, tb, seq, levels, args, frame[5], frame[6]), dsys


def pack_event_frame(
    event_id: int,
    time_boot_ms: int,
    sequence: int,
    log_levels: int,
    arguments: bytes,
    *,
    seq: int = 0,
    system_id: int = 1,
    component_id: int = 1,
    target_system: int = 0,
    target_component: int = 0,
) -> bytes:
    """An unsigned MAVLink 2 EVENT frame, as PX4 sends it (trailing zero bytes cut)."""
    payload = (
        _EVENT.pack(
            event_id,
            time_boot_ms,
            sequence,
            target_component,
            target_system,
            log_levels,
            bytes(arguments).ljust(40, b"\0")[:40],
        ).rstrip(b"\0")
        or b"\0"
    )
    head = bytes(
        (0xFD, len(payload), 0, 0, seq & 0xFF, system_id, component_id)
    ) + EVENT_MSGID.to_bytes(3, "little")
    crc = _wire.crc16(head[1:] + payload, bytes((EVENT_CRC_EXTRA,)))
    return head + payload + crc.to_bytes(2, "little")


class EventMetadata:
    """PX4 event definitions: event id -> (name, message template, argument types).

    Parameters
    ----------
    data : dict
        The parsed ``all_events.json``.
    """

    def __init__(self, data: dict) -> None:
        self._events: dict[int, tuple[str, str, list[str]]] = {}
        self._enums: dict[str, dict[int, str]] = {}
        self._enum_base: dict[str, str] = {}
        comps = data.get("components") if isinstance(data, dict) else None
        if not isinstance(comps, dict):
            raise ValueError("event metadata: no 'components' object")
        for cid, comp in comps.items():
            for name, enum in (comp.get("enums") or {}).items():
                entries = enum.get("entries") or {}
                self._enums[name] = {
                    int(k): e.get("description") or e.get("name", k) for k, e in entries.items()
                }
                self._enum_base[name] = enum.get("type", "uint8_t")
            for group in (comp.get("event_groups") or {}).values():
                for sub, ev in (group.get("events") or {}).items():
                    eid = (int(cid) << 24) | int(sub)
                    types = [a.get("type", "") for a in ev.get("arguments") or ()]
                    self._events[eid] = (ev.get("name", ""), ev.get("message", ""), types)

    @classmethod
    def load(cls, path: str | Path) -> EventMetadata:
        """Read ``all_events.json`` or ``all_events.json.xz``.

        Raises
        ------
        ValueError
            The file is missing or not event metadata (the message names the file).
        """
        p = Path(path)
        try:
            raw = p.read_bytes()
            if p.suffix == ".xz":
                raw = lzma.decompress(raw)
            data = json.loads(raw)
            return cls(data)
        except (OSError, lzma.LZMAError, ValueError, AttributeError, TypeError) as e:
            raise ValueError(f"{p}: not PX4 event metadata ({e})") from None

    def __len__(self) -> int:
        return len(self._events)

    def _args(self, types: list[str], blob: bytes) -> list[object]:
        out: list[object] = []
        off = 0
        for t in types:
            t = t.rpartition("::")[2]  # "px4::arm_disarm_reason_t": enums by plain name
            base = self._enum_base.get(t, t)
            code = _ARG_TYPES.get(base)
            if code is None:
                break
            size = struct.calcsize(code)
            if off + size > len(blob):
                break
            (v,) = struct.unpack_from("<" + code, blob, off)
            off += size
            if t in self._enums:
                v = self._enums[t].get(v, v)
            out.append(v)
        return out

    def text(self, event: Event) -> str:
        """The event's text, its arguments filled in (an unknown id names itself)."""
        ev = self._events.get(event.event_id)
        if ev is None:
            return f"event {event.event_id >> 24}/{event.event_id & 0xFFFFFF} (unknown id)"
        _name, template, types = ev
        args = self._args(types, event.arguments)

        def fill(m: re.Match) -> str:
            i = int(m.group(1)) - 1
            if not 0 <= i < len(args):
                return m.group(0)
            v, spec = args[i], m.group(2) or ""
            digits = re.match(r"\.(\d+)", spec)
            unit = spec[digits.end() :] if digits else spec
            if digits and isinstance(v, float):
                s = f"{v:.{int(digits.group(1))}f}"
            else:
                s = str(v)
            return s + (" " + unit if unit else "")

        text = _PLACEHOLDER.sub(fill, template)
        return _TAG.sub("", text).replace("{{", "{").replace("}}", "}")


def severity_of(event: Event) -> str:
    """The event's external log level by MAV_SEVERITY name."""
    level = event.log_levels & 0x0F
    return MAV_SEVERITY_NAMES[level] if level < len(MAV_SEVERITY_NAMES) else f"LEVEL_{level}"
