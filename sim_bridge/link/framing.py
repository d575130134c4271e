"""MAVLink framing on the bridge side: the strict frame parser, frame fields, one encoder.

- `Framer` splits a byte stream (TCP, serial) or a datagram (UDP) into candidate frames
  whose CRC verifies with the dialect's CRC extra. Bytes that are not a valid frame are
  dropped and *counted* by reason in the shared ``drops`` counter (bad_prefix, truncated,
  bad_incompat_flags, unknown_id, bad_crc); the endpoint adds the reasons found after
  framing (malformed, unsigned, bad_signature, replay, wrong_target, invalid_field,
  handler_error). Nothing a peer sends can raise out of `Framer.feed`.
- `frame_msgid`, `frame_source`, `frame_payload` read a verified frame's header and raw
  payload (MAVLink 1 and 2).
- pymavlink's common dialect predates SET_ATTITUDE_TARGET.thrust_body (no dialect shipped
  with pymavlink 2.4.50 has it). The endpoint reads the extension from the raw payload
  (bytes 39..50, zero filled when MAVLink 2 truncation removed them) and
  `encode_set_attitude_target` builds a frame with it for clients (tests, tools).
"""

from __future__ import annotations

import hashlib
import os
import struct
from collections import Counter
from typing import Any

os.environ["MAVLINK20"] = "1"  # must precede any pymavlink import, or it speaks MAVLink 1

from pymavlink.dialects.v20 import common as _common
from pymavlink.generator.mavcrc import x25crc

from sim_bridge.link.ids import SET_ATTITUDE_TARGET

__all__ = [
    "Framer",
    "encode_set_attitude_target",
    "frame_msgid",
    "frame_payload",
    "frame_source",
]


class Framer:
    """Splits a byte stream / datagram into candidate frames; counts what is not one."""

    def __init__(self, crc_extras: dict[int, int], drops: Counter[str]) -> None:
        self.crc_extras = crc_extras
        self.drops = drops
        self.buf = bytearray()

    def feed(self, data: bytes, datagram: bool) -> list[bytes]:
        """The verified frames in ``data``; a stream keeps a partial frame for the next
        call, a datagram never does (its leftover bytes count as truncated)."""
        if datagram:
            buf = bytearray(data)
        else:
            self.buf.extend(data)
            buf = self.buf
        frames: list[bytes] = []
        i = 0
        n = len(buf)
        in_garbage = False
        while i < n:
            b = buf[i]
            if b != 0xFD and b != 0xFE:
                if not in_garbage:
                    self.drops["bad_prefix"] += 1
                    in_garbage = True
                i += 1
                continue
            in_garbage = False
            if b == 0xFD:
                if n - i < 10:
                    break
                plen = buf[i + 1]
                incompat = buf[i + 2]
                if incompat & ~0x01:
                    self.drops["bad_incompat_flags"] += 1
                    i += 1
                    continue
                total = 12 + plen + (13 if incompat & 0x01 else 0)
                msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
                hdr = 10
            else:
                if n - i < 6:
                    break
                plen = buf[i + 1]
                total = 8 + plen
                msgid = buf[i + 5]
                hdr = 6
            if n - i < total:
                break
            extra = self.crc_extras.get(msgid)
            if extra is None:
                # Cannot verify the CRC of an id we do not know: skip the claimed frame.
                self.drops["unknown_id"] += 1
                i += total
                continue
            crc = x25crc(buf[i + 1 : i + hdr + plen])
            crc.accumulate(bytes((extra,)))
            got = buf[i + hdr + plen] | (buf[i + hdr + plen + 1] << 8)
            if crc.crc != got:
                self.drops["bad_crc"] += 1
                i += 1  # resync on the next marker byte
                continue
            frames.append(bytes(buf[i : i + total]))
            i += total
        if datagram:
            if i < n:
                self.drops["truncated"] += 1
        else:
            del self.buf[:i]
            if len(self.buf) > 1 << 16:
                # A peer that never completes a frame must not grow memory without bound.
                self.drops["truncated"] += 1
                self.buf.clear()
        return frames


def frame_msgid(frame: bytes) -> int:
    """The message id of a frame (MAVLink 2: 24 bits, MAVLink 1: 8)."""
    return (frame[7] | (frame[8] << 8) | (frame[9] << 16)) if frame[0] == 0xFD else frame[5]


def frame_source(frame: bytes) -> tuple[int, int]:
    """(sysid, compid) of the sender."""
    if frame[0] == 0xFD:
        return frame[5], frame[6]
    return frame[3], frame[4]


def frame_payload(frame: bytes) -> bytes:
    """The payload as sent (MAVLink 2: after truncation of trailing zeros)."""
    if frame[0] == 0xFD:
        signed = frame[2] & 0x01
        return frame[10 : len(frame) - 2 - (13 if signed else 0)]
    return frame[6:-2]


def encode_set_attitude_target(
    mav: Any,
    time_boot_ms: int,
    target_system: int,
    target_component: int,
    type_mask: int,
    q: tuple[float, float, float, float],
    body_rates: tuple[float, float, float],
    thrust: float,
    thrust_body: tuple[float, float, float] | None = None,
) -> bytes:
    """A SET_ATTITUDE_TARGET frame, with the thrust_body extension pymavlink lacks.

    ``mav`` is a pymavlink MAVLink object (its sysid, compid, seq and signing are used).
    """
    payload = struct.pack(
        "<IffffffffBBB",
        time_boot_ms,
        *q,
        *body_rates,
        thrust,
        target_system,
        target_component,
        type_mask,
    )
    if thrust_body is not None:
        payload += struct.pack("<fff", *thrust_body)
    plen = len(payload)
    while plen > 1 and payload[plen - 1] == 0:
        plen -= 1
    payload = payload[:plen]
    signing = mav.signing.sign_outgoing and mav.signing.secret_key is not None
    hdr = struct.pack(
        "<BBBBBBBHB",
        0xFD,
        plen,
        0x01 if signing else 0,
        0,
        mav.seq,
        mav.srcSystem,
        mav.srcComponent,
        SET_ATTITUDE_TARGET & 0xFFFF,
        SET_ATTITUDE_TARGET >> 16,
    )
    mav.seq = (mav.seq + 1) % 256
    body = hdr + payload
    crc = x25crc(body[1:])
    crc.accumulate(bytes((_common.MAVLink_set_attitude_target_message.crc_extra,)))
    frame = body + struct.pack("<H", crc.crc)
    if signing:
        frame += struct.pack("<BQ", mav.signing.link_id, mav.signing.timestamp)[:7]
        sig = hashlib.sha256(mav.signing.secret_key + frame).digest()[:6]
        frame += sig
        mav.signing.timestamp += 1
    return frame
