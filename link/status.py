"""STATUSTEXT chunks joined into whole texts.

MAVLink 2 STATUSTEXT carries at most 50 characters. A longer text is split into
chunks that share a non-zero ``id`` and count up in ``chunk_seq`` from 0; the last
chunk is shorter than 50 characters (or NUL-terminated). ``id = 0`` is a text in
one frame. :class:`StatusJoiner` gives back whole texts, in order; an incomplete
text is given back as it is, marked ``...``, when a new text from the same sender
starts or after ``max_pending`` newer texts.
"""

from __future__ import annotations

from .messages import MAV_SEVERITY_NAMES, StatusText

__all__ = ["StatusJoiner", "severity_name", "CHUNK_LEN"]

CHUNK_LEN = 50


def severity_name(severity: int) -> str:
    """MAV_SEVERITY by name (``SEVERITY_<n>`` beyond 7)."""
    if 0 <= severity < len(MAV_SEVERITY_NAMES):
        return MAV_SEVERITY_NAMES[severity]
    return f"SEVERITY_{severity}"


class StatusJoiner:
    """Joins STATUSTEXT chunks per (sender, id).

    Parameters
    ----------
    max_pending : int
        Incomplete texts kept at once; the oldest is given back as it is beyond that.
    """

    def __init__(self, max_pending: int = 8) -> None:
        self.max_pending = max_pending
        self._pending: dict[tuple[int, int, int], tuple[int, list[str]]] = {}

    def add(self, st: StatusText) -> list[tuple[int, str]]:
        """Take one chunk; return the (severity, text) pairs now complete."""
        out: list[tuple[int, str]] = []
        if st.msg_id == 0:
            out.append((st.severity, st.text))
            return out
        key = (st.source_system, st.source_component, st.msg_id)
        if st.chunk_seq == 0:
            for k in [k for k in self._pending if k[:2] == key[:2]]:
                sev, parts = self._pending.pop(k)
                out.append((sev, "".join(parts) + "..."))
            self._pending[key] = (st.severity, [])
        if key not in self._pending:  # its start was lost: show what arrived
            self._pending[key] = (st.severity, ["..."])
        sev, parts = self._pending[key]
        parts.append(st.text)
        if len(st.text) < CHUNK_LEN:
            del self._pending[key]
            out.append((sev, "".join(parts)))
        while len(self._pending) > self.max_pending:
            k = next(iter(self._pending))
            sev, parts = self._pending.pop(k)
            out.append((sev, "".join(parts) + "..."))
        return out
