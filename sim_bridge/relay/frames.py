"""MAVLink frames inside a datagram, read and patched without a parser.

`split_frames` cuts a datagram into candidate MAVLink 1 / 2 frames by their headers (no CRC
check: the relay forwards what it cannot read as is) and the bytes between them;
`frame_header`, `read_field` read a frame; the private helpers check and rewrite CRCs and
overwrite scalar fields in place (for `sim_bridge.relay.rewrites`).
"""

from __future__ import annotations

import os
import struct

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: injections speak MAVLink 2

from pymavlink.dialects.v20 import ardupilotmega as _dialect
from pymavlink.generator.mavcrc import x25crc


def split_frames(data: bytes) -> list[tuple[bool, bytes]]:
    """``(is_frame, chunk)`` in order: candidate MAVLink 1 / 2 frames by their header's
    length (no CRC check: the relay forwards what it cannot read as is) and the bytes
    between them."""
    out: list[tuple[bool, bytes]] = []
    i, n, junk = 0, len(data), 0
    while i < n:
        b = data[i]
        total = 0
        if b == 0xFD and n - i >= 10:
            total = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        elif b == 0xFE and n - i >= 6:
            total = 8 + data[i + 1]
        if total and i + total <= n:
            if junk < i:
                out.append((False, data[junk:i]))
            out.append((True, data[i : i + total]))
            i += total
            junk = i
            continue
        i += 1
    if junk < n:
        out.append((False, data[junk:n]))
    return out


def frame_header(frame: bytes) -> tuple[int, int, int, int]:
    """(msgid, sysid, compid, seq) of a frame from `split_frames`."""
    if frame[0] == 0xFD:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16), frame[5], frame[6], frame[4]
    return frame[5], frame[3], frame[4], frame[2]


def _payload_span(frame: bytes) -> tuple[int, int]:
    if frame[0] == 0xFD:
        return 10, 10 + frame[1]
    return 6, 6 + frame[1]


def _crc_ok(frame: bytes, crc_extra: int) -> bool:
    _, end = _payload_span(frame)
    crc = x25crc(frame[1:end])
    crc.accumulate(bytes((crc_extra,)))
    return struct.unpack_from("<H", frame, end)[0] == crc.crc


def _recrc(frame: bytearray, crc_extra: int) -> None:
    _, end = _payload_span(frame)
    crc = x25crc(bytes(frame[1:end]))
    crc.accumulate(bytes((crc_extra,)))
    struct.pack_into("<H", frame, end, crc.crc)


_LAYOUTS: dict[int, dict[str, tuple[int, str]]] = {}


def _layout(msgid: int) -> dict[str, tuple[int, str]] | None:
    """Field name -> (offset in the untruncated payload, struct code) of a known message."""
    if msgid in _LAYOUTS:
        return _LAYOUTS[msgid]
    cls = _dialect.mavlink_map.get(msgid)
    if cls is None:
        return None
    out: dict[str, tuple[int, str]] = {}
    off = 0
    codes = cls.native_format.decode()[1:]  # drop the "<"
    for name, code, alen in zip(cls.ordered_fieldnames, codes, cls.array_lengths, strict=True):
        size = struct.calcsize("<" + code) * max(1, alen)
        out[name] = (off, code if alen == 0 else "")
        off += size
    _LAYOUTS[msgid] = out
    return out


def _crc_extra(msgid: int) -> int | None:
    cls = _dialect.mavlink_map.get(msgid)
    return None if cls is None else int(cls.crc_extra)


def read_field(frame: bytes, name: str) -> int | float | None:
    """A scalar payload field (zero where MAVLink 2 truncated it); None if absent."""
    lay = _layout(frame_header(frame)[0])
    if lay is None or name not in lay or not lay[name][1]:
        return None
    off, code = lay[name]
    start, end = _payload_span(frame)
    raw = bytes(frame[start + off : min(end, start + off + struct.calcsize(code))])
    raw = raw + bytes(struct.calcsize(code) - len(raw))
    return struct.unpack("<" + code, raw)[0]


def _write_field(frame: bytearray, name: str, value: int) -> bool:
    """Overwrite a scalar field in place; a MAVLink 2 payload truncated before the field is
    zero-extended first (the untruncated form is as valid). False if there is no such field."""
    lay = _layout(frame_header(frame)[0])
    if lay is None or name not in lay or not lay[name][1]:
        return False
    off, code = lay[name]
    start, end = _payload_span(frame)
    need = start + off + struct.calcsize(code)
    if need > end:
        if frame[0] != 0xFD:
            return False
        frame[end:end] = bytes(need - end)
        frame[1] = need - start
    struct.pack_into("<" + code, frame, start + off, value)
    return True
