"""Cut a small real extract out of a PX4 ULog (.ulg), reproducibly (the tests/data fixtures).

Owns `extract`: the bytes of a smaller ULog that pyulog reads as a time window of the source,
made of the source's own messages, unchanged:

1. the 16-byte file header and the whole definitions section (flag bits, formats, info,
   parameters), byte for byte, except that the flag-bits message's "data appended" flag and
   offsets are cleared (the extract has no appended data);
2. the subscription messages ('A') of the kept topics (instance 0 only);
3. per kept topic, the last data message ('D') before the window: slow topics
   (``vehicle_status`` publishes on change) then have their state at the window's start;
4. the kept topics' data messages from the window's start on, in file order, until the next
   one would make the file longer than ``max_bytes``: the file is cut at a message boundary.

Log text, sync, dropout and parameter-change messages and the other topics are left out.
``thin_s`` keeps at most one message per that interval of the topics named in it (the ones
that only serve the hover-thrust estimate are published at 100-250 Hz and would fill the
budget). The window starts, by default, at the first row of OFFBOARD body-rate flight that
`hmmpc_offboard.ulog.read_ulog` finds, plus ``skip_s``.

Times are the ULog's (microseconds of autopilot boot time in the file, seconds here).

    python tools/ulog_extract.py SRC.ulg DST.ulg --max-bytes 300000 --skip-s 10

(the command line; `extract` is this module's).
"""

from __future__ import annotations

import struct
from collections.abc import Iterator, Mapping
from pathlib import Path

from hmmpc_offboard.identify import MASK_RATES_THRUST
from hmmpc_offboard.ulog import OPTIONAL_TOPICS, REQUIRED_TOPICS, read_ulog

__all__ = ["DEFAULT_THIN_S", "DEFAULT_TOPICS", "extract", "flight_start_s"]

HEADER_BYTES = 16
MAGIC = b"ULog\x01\x12\x35"
DEFAULT_TOPICS = (*REQUIRED_TOPICS, *OPTIONAL_TOPICS)
DEFAULT_THIN_S: dict[str, float] = {"vehicle_local_position": 0.1, "vehicle_attitude": 0.1}
_DEFINITION_END = {ord("A"), ord("L"), ord("C")}  # what pyulog takes as the data section


def _messages(data: bytes, start: int) -> Iterator[tuple[int, int, bytes]]:
    """(offset, type, payload) of each whole message from ``start``; a torn tail is dropped."""
    off = start
    while off + 3 <= len(data):
        size, kind = struct.unpack_from("<HB", data, off)
        if off + 3 + size > len(data):
            return
        yield off, kind, data[off + 3 : off + 3 + size]
        off += 3 + size


def _first_field(format_payload: bytes) -> tuple[str, str]:
    name, _, fields = format_payload.decode("ascii", "replace").partition(":")
    return name, fields.split(";", 1)[0]


def flight_start_s(src: str | Path) -> float:
    """Boot time (s) of the first row of OFFBOARD body-rate flight in ``src``."""
    cols = read_ulog(src)
    rows = (cols["phase"] == 6) & (cols["sp_type_mask"] == MASK_RATES_THRUST)
    if not rows.any():
        raise ValueError(f"{src}: no OFFBOARD body-rate flight to start the window at")
    return float(cols["t_s"][rows.argmax()])


def _definitions(data: bytes, src: str | Path, topics: tuple[str, ...]) -> tuple[bytearray, int]:
    """The header and definitions section as the extract keeps them (no "data appended"
    flag) and the offset of the data section; every kept topic's format checked."""
    out = bytearray(data[:HEADER_BYTES])
    formats: dict[str, str] = {}
    data_start = None
    for off, kind, payload in _messages(data, HEADER_BYTES):
        if kind in _DEFINITION_END:
            data_start = off
            break
        if kind == ord("B") and len(payload) >= 40:
            flags = bytearray(payload)
            flags[8] &= 0xFE  # incompat_flags[0] bit 0: data appended
            flags[16:40] = bytes(24)  # appended_offsets[3]
            out += struct.pack("<HB", len(flags), kind) + flags
            continue
        if kind == ord("F"):
            name, first = _first_field(payload)
            formats[name] = first
        out += data[off : off + 3 + len(payload)]
    if data_start is None:
        raise ValueError(f"{src}: no data section after the definitions")
    for t in topics:
        if t not in formats:
            raise ValueError(f"{src}: no format for topic {t!r}")
        if formats[t] != "uint64_t timestamp":
            raise ValueError(f"{src}: topic {t!r} does not start with its timestamp")
    return out, data_start


def _data_section(
    data: bytes, data_start: int, src: str | Path, topics: tuple[str, ...], start_us: int
) -> tuple[dict[int, str], list[bytes], dict[int, bytes], list[tuple[int, bytes]]]:
    """One pass over the data section: the kept topics' subscriptions (msg id -> topic, and
    their messages), each one's last message before the window, the window's messages."""
    subs: dict[int, str] = {}
    add_msgs: list[bytes] = []
    seed: dict[int, bytes] = {}
    window: list[tuple[int, bytes]] = []
    for off, kind, payload in _messages(data, data_start):
        raw = data[off : off + 3 + len(payload)]
        if kind == ord("A"):
            multi_id, msg_id = struct.unpack_from("<BH", payload, 0)
            name = payload[3:].decode("ascii", "replace")
            if name in topics and multi_id == 0:
                subs[msg_id] = name
                add_msgs.append(raw)
        elif kind == ord("D"):
            msg_id = struct.unpack_from("<H", payload, 0)[0]
            if msg_id not in subs:
                continue
            (t_us,) = struct.unpack_from("<Q", payload, 2)
            if t_us < start_us:
                seed[msg_id] = raw
            else:
                window.append((msg_id, raw))
    missing = set(topics) - set(subs.values())
    if missing:
        raise ValueError(f"{src}: no subscription to {sorted(missing)}")
    return subs, add_msgs, seed, window


def extract(
    src: str | Path,
    *,
    max_bytes: int,
    start_s: float | None = None,
    skip_s: float = 0.0,
    topics: tuple[str, ...] = DEFAULT_TOPICS,
    thin_s: Mapping[str, float] | None = None,
) -> bytes:
    """The bytes of the extract of ``src`` (see the module docstring)."""
    data = Path(src).read_bytes()
    if data[:7] != MAGIC:
        raise ValueError(f"{src}: not a ULog file (bad magic)")
    thin_us = {k: round(v * 1e6) for k, v in (DEFAULT_THIN_S if thin_s is None else thin_s).items()}
    start_us = round(((flight_start_s(src) if start_s is None else start_s) + skip_s) * 1e6)

    out, data_start = _definitions(data, src, topics)
    subs, add_msgs, seed, window = _data_section(data, data_start, src, topics, start_us)
    for raw in add_msgs:
        out += raw
    for raw in seed.values():
        out += raw
    if len(out) > max_bytes:
        raise ValueError(f"definitions and subscriptions alone take {len(out)} bytes > {max_bytes}")
    last_us: dict[int, int] = {}
    for msg_id, raw in window:
        name = subs[msg_id]
        (t_us,) = struct.unpack_from("<Q", raw, 5)
        if name in thin_us and msg_id in last_us and t_us - last_us[msg_id] < thin_us[name]:
            continue
        if len(out) + len(raw) > max_bytes:
            break
        out += raw
        last_us[msg_id] = t_us
    return bytes(out)
