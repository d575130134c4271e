"""PX4's events (libevents) and chunked STATUSTEXT as the emulated PX4 puts them on the wire.

Owns the two ways PX4 v1.14+ reports to a ground station, as its source does it:

- EVENT (410) and CURRENT_EVENT_SEQUENCE (411). pymavlink 2.4.50 ships neither (no dialect
  has them), so the two message classes here pack them through pymavlink's own framing
  (header, sequence, MAVLink 2 truncation, signing). Field order, wire length and CRC extra
  (160 / 53 bytes, 106 / 3 bytes) are those pymavlink's generator derives from the XML
  definitions; a test regenerates them from the XML to prove it. An event's id is PX4's
  ``events::ID(name)``: the low 24 bits of the 32-bit FNV-1a hash of the name, with the
  autopilot component (1) in the top byte. ``log_levels`` packs the internal level in the
  high nibble and the external one in the low nibble.
- STATUSTEXT chunking (PX4's ``MavlinkStreamStatustext``): every message gets the next
  ``id`` of a per-link counter (starting at 0, so the first message has id 0), and texts
  longer than 50 characters go out as 50-character chunks with ``chunk_seq`` 0, 1, ...;
  a last chunk shorter than 50 is NUL-padded, one of exactly 50 is not marked at all.

Which reports have which form (the emulated subset, from PX4's Commander and
HealthAndArmingChecks): health-check failures are events only; Commander's "Arming denied:
Resolve system health failures first" is both an event and a STATUSTEXT ending in a TAB (the
mark QGroundControl uses to drop the text twin of an event); failsafe notices are events
only. Event arguments are not emulated (zero-filled).
"""

from __future__ import annotations

import os
import struct
from typing import Any, ClassVar

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20.common import MAVLink_message

__all__ = [
    "CurrentEventSequenceMessage",
    "EventMessage",
    "px4_event_id",
    "statustext_chunks",
]

_EVENT_ID = 410
_CURRENT_EVENT_SEQUENCE_ID = 411


def px4_event_id(name: str) -> int:
    """``events::ID(name)``: FNV-1a over the name, low 24 bits, autopilot component 1."""
    h = 0x811C9DC5
    for c in name.encode():
        h = ((h ^ c) * 0x01000193) & 0xFFFFFFFF
    return (1 << 24) | (h & 0xFFFFFF)


def statustext_chunks(text: str, first_id: int) -> list[tuple[int, int, bytes]]:
    """(id, chunk_seq, 50-byte text) per STATUSTEXT, as PX4 splits ``text``."""
    raw = text.encode("utf-8", "replace") or b"\x00"
    out = []
    for seq, i in enumerate(range(0, len(raw), 50)):
        out.append((first_id & 0xFFFF, seq, raw[i : i + 50].ljust(50, b"\x00")))
    return out


class EventMessage(MAVLink_message):
    """EVENT (410), packed like a generated pymavlink message (send-only)."""

    id = _EVENT_ID
    msgname = "EVENT"
    fieldnames: ClassVar[list[str]] = [
        "destination_component",
        "destination_system",
        "id",
        "event_time_boot_ms",
        "sequence",
        "log_levels",
        "arguments",
    ]
    ordered_fieldnames: ClassVar[list[str]] = [
        "id",
        "event_time_boot_ms",
        "sequence",
        "destination_component",
        "destination_system",
        "log_levels",
        "arguments",
    ]
    crc_extra = 160
    unpacker = struct.Struct("<IIHBBB40s")
    instance_field = None
    instance_offset = -1

    def __init__(
        self,
        destination_component: int,
        destination_system: int,
        id: int,
        event_time_boot_ms: int,
        sequence: int,
        log_levels: int,
        arguments: bytes = b"",
    ) -> None:
        MAVLink_message.__init__(self, _EVENT_ID, "EVENT")
        self._fieldnames = EventMessage.fieldnames
        self._instance_field = None
        self._instance_offset = -1
        self.destination_component = destination_component
        self.destination_system = destination_system
        self.id = id  # the event id (the message id lives in the header), as STATUSTEXT.id
        self.event_time_boot_ms = event_time_boot_ms
        self.sequence = sequence
        self.log_levels = log_levels
        self.arguments = arguments.ljust(40, b"\x00")[:40]

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(
            self.id,
            self.event_time_boot_ms,
            self.sequence,
            self.destination_component,
            self.destination_system,
            self.log_levels,
            self.arguments,
        )
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


class CurrentEventSequenceMessage(MAVLink_message):
    """CURRENT_EVENT_SEQUENCE (411): the latest event sequence, so a GCS can see a gap."""

    id = _CURRENT_EVENT_SEQUENCE_ID
    msgname = "CURRENT_EVENT_SEQUENCE"
    fieldnames: ClassVar[list[str]] = ["sequence", "flags"]
    ordered_fieldnames: ClassVar[list[str]] = ["sequence", "flags"]
    crc_extra = 106
    unpacker = struct.Struct("<HB")
    instance_field = None
    instance_offset = -1

    def __init__(self, sequence: int, flags: int = 0) -> None:
        MAVLink_message.__init__(self, _CURRENT_EVENT_SEQUENCE_ID, "CURRENT_EVENT_SEQUENCE")
        self._fieldnames = CurrentEventSequenceMessage.fieldnames
        self._instance_field = None
        self._instance_offset = -1
        self.sequence = sequence
        self.flags = flags

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(self.sequence, self.flags)
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)
