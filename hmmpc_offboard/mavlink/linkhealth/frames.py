"""MAVLink 2 frame sizes on the wire, from pymavlink's common dialect (pure).

`frame_bytes`: the frame of a message, worst case (header 10 + the full payload,
extensions included + CRC 2, + 13 signed). MAVLink 2 trims trailing zero bytes of a
payload; a budget cannot count on that, so the full payload is used. `message_name`: the
one name every link-accounting table keys on, from a name, a numeric id or a pymavlink
message.
"""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import common as _ml

__all__ = [
    "MAVLINK2_CRC_BYTES",
    "MAVLINK2_HEADER_BYTES",
    "MAVLINK2_SIGNATURE_BYTES",
    "MsgKey",
    "frame_bytes",
    "message_name",
    "payload_bytes",
]

MAVLINK2_HEADER_BYTES = 10  # STX, len, incompat, compat, seq, sysid, compid, msgid (3)
MAVLINK2_CRC_BYTES = 2
MAVLINK2_SIGNATURE_BYTES = 13  # link id, 48-bit timestamp, 48-bit signature

_BY_NAME: dict[str, Any] = {c.msgname: c for c in _ml.mavlink_map.values()}

MsgKey = str | int


def _message_class(msg: MsgKey | Any) -> Any:
    if isinstance(msg, bool):
        raise TypeError(f"message {msg!r}: a name or a numeric id")
    if isinstance(msg, int):
        cls = _ml.mavlink_map.get(msg)
    elif isinstance(msg, str):
        cls = _BY_NAME.get(msg.upper())
    else:
        cls = _ml.mavlink_map.get(getattr(msg, "id", None))  # a pymavlink message or class
    if cls is None:
        raise KeyError(f"message {msg!r}: not in pymavlink's common dialect")
    return cls


def message_name(msg: MsgKey | Any) -> str:
    """A message's name (``"ATTITUDE_QUATERNION"``) from its name, id or pymavlink object."""
    return str(_message_class(msg).msgname)


def payload_bytes(msg: MsgKey | Any) -> int:
    """The full payload (all fields the dialect knows, extensions included), in bytes."""
    return int(_message_class(msg).unpacker.size)


def frame_bytes(msg: MsgKey | Any, signed: bool = False) -> int:
    """The MAVLink 2 frame on the wire, worst case (untrimmed payload), in bytes."""
    n = MAVLINK2_HEADER_BYTES + payload_bytes(msg) + MAVLINK2_CRC_BYTES
    return n + (MAVLINK2_SIGNATURE_BYTES if signed else 0)
