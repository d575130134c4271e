"""`Rewrite` applied to frames: the autopilot's clock reset or jumped, its system id changed.

A rewritten frame gets a new CRC (a signed one keeps a signature that no longer verifies);
a frame whose CRC does not check, or of an unknown message, passes unchanged.
"""

from __future__ import annotations

import struct

from sim_bridge.relay.case import Rewrite
from sim_bridge.relay.frames import (
    _crc_extra,
    _crc_ok,
    _layout,
    _recrc,
    _write_field,
    frame_header,
    read_field,
)

_TIME_FIELDS = (("time_boot_ms", 1e3), ("time_usec", 1e6))
_TIMESYNC = 111


class _TimeShifter:
    """`Rewrite` ``time_reset`` / ``time_jump`` on the autopilot's frames."""

    def __init__(self, rw: Rewrite) -> None:
        self.rw = rw
        self.offset_s: float | None = None if rw.kind == "time_reset" else rw.jump_s

    def apply(self, t: float, frame: bytes) -> bytes | None:
        if t < self.rw.at_s:
            return frame
        msgid = frame_header(frame)[0]
        fields: list[tuple[str, float]] = []
        if msgid == _TIMESYNC:
            tc1 = read_field(frame, "tc1")
            fields = [("tc1", 1e9)] if tc1 else [("ts1", 1e9)]
        else:
            lay = _layout(msgid) or {}
            fields = [(n, s) for n, s in _TIME_FIELDS if n in lay]
        if not fields:
            return frame
        extra = _crc_extra(msgid)
        if extra is None or not _crc_ok(frame, extra):
            return frame
        out = bytearray(frame)
        changed = False
        for name, scale in fields:
            v = read_field(out, name)
            if v is None or v == 0:
                continue
            if self.offset_s is None:  # the first time seen after at_s becomes 0
                self.offset_s = -float(v) / scale
            new = max(0, round(float(v) + self.offset_s * scale))
            code = (_layout(msgid) or {})[name][1]
            new = min(new, (1 << (8 * struct.calcsize(code) - (code.islower()))) - 1)
            changed |= _write_field(out, name, int(new))
        if not changed:
            return frame
        _recrc(out, extra)
        return bytes(out)


class _SysidChanger:
    """`Rewrite` ``sysid``: the autopilot's id changes from ``at_s``."""

    def __init__(self, rw: Rewrite) -> None:
        self.rw = rw

    def down(self, t: float, frame: bytes) -> bytes | None:
        if t < self.rw.at_s:
            return frame
        msgid, sysid, _, _ = frame_header(frame)
        extra = _crc_extra(msgid)
        if sysid != self.rw.old_sysid or extra is None or not _crc_ok(frame, extra):
            return frame
        out = bytearray(frame)
        out[5 if frame[0] == 0xFD else 3] = self.rw.new_sysid
        _recrc(out, extra)
        return bytes(out)

    def up(self, t: float, frame: bytes) -> bytes | None:
        if t < self.rw.at_s:
            return frame
        target = read_field(frame, "target_system")
        if target is None:
            return frame
        if target == self.rw.old_sysid:
            return None  # the renamed autopilot ignores what is addressed to its old id
        if target != self.rw.new_sysid:
            return frame
        extra = _crc_extra(frame_header(frame)[0])
        if extra is None or not _crc_ok(frame, extra):
            return frame
        out = bytearray(frame)
        _write_field(out, "target_system", self.rw.old_sysid)
        _recrc(out, extra)
        return bytes(out)
