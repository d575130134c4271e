"""MAVLink 2 signing on the bridge side: the key, the unsigned allow-list, the replay window.

Once a key is set (`BridgeSigning.set_key`; ``sim-bridge run --signing-key`` or
SETUP_SIGNING), unsigned messages other than the personality's allow-list
(`Personality.unsigned_allow`; PX4: HEARTBEAT, RADIO_STATUS, ADSB_VEHICLE, COLLISION;
ArduPilot: RADIO_STATUS, RADIO) are rejected,
signatures are checked before timestamps are trusted (a forged packet cannot poison the
replay window), and timestamps must increase per (link id, sysid, compid); a stream never
seen before may start at most a minute behind the wall clock. Outgoing frames are signed by
each link's pymavlink ``MAVLink`` object, whose timestamp is kept near the wall clock.

Units: signing timestamps are 10 us ticks since 2015-01-01T00:00:00Z (the MAVLink epoch);
``wall`` is a unix-time clock in seconds (injectable for tests).
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from typing import Any

from hmmpc_common.errors import ConfigError
from hmmpc_common.signing import parse_signing_key
from sim_bridge.link.framing import frame_source

__all__ = ["BridgeSigning", "load_signing_key", "signing_timestamp_now"]

_SIGNING_EPOCH = 1420070400  # 2015-01-01T00:00:00Z
_SIGNING_NEW_STREAM_MAX_AGE = 60 * 100_000  # 1 min in 10 us units


def load_signing_key(text: str) -> bytes:
    """The key for ``sim-bridge run --signing-key`` (`hmmpc_common.signing`: the same parser
    as ``hmmpc fly``'s)."""
    return parse_signing_key(text)


def signing_timestamp_now(wall: float | None = None) -> int:
    """MAVLink signing timestamp (10 us units since 2015-01-01) for the wall clock."""
    return int(((time.time() if wall is None else wall) - _SIGNING_EPOCH) * 100_000)


class BridgeSigning:
    """The endpoint's signing state: one key for every link, one replay window per stream.

    Parameters
    ----------
    unsigned_allow : message ids accepted unsigned once a key is set (the personality's).
    wall : unix-time clock, seconds.
    """

    def __init__(self, unsigned_allow: frozenset[int], wall: Callable[[], float]) -> None:
        self.wall = wall
        self.key: bytes | None = None
        self._streams: dict[tuple[int, int, int], int] = {}
        self._ts = 0
        self._unsigned_allow = unsigned_allow

    @property
    def enabled(self) -> bool:
        return self.key is not None

    def set_key(self, key: bytes | None) -> None:
        """Set a 32-byte key (None or all zeros disables signing); forgets every stream.

        Call `apply` on every link's MAVLink object afterwards."""
        if key is not None and len(key) != 32:
            raise ConfigError(f"signing key: expected 32 bytes, got {len(key)}")
        if key is not None and not any(key):
            key = None
        self.key = key
        self._streams.clear()
        self._ts = signing_timestamp_now(self.wall())

    def apply(self, mav: Any) -> None:
        """Make a link's pymavlink ``MAVLink`` object sign (or stop signing) with the key."""
        sg = mav.signing
        sg.secret_key = self.key
        sg.sign_outgoing = self.key is not None
        sg.timestamp = max(sg.timestamp, self._ts)

    def check(self, frame: bytes, msgid: int) -> str | None:
        """None if ``frame`` is acceptable, else the drop reason (signing must be enabled)."""
        key = self.key
        assert key is not None
        signed = frame[0] == 0xFD and frame[2] & 0x01
        if not signed:
            return None if msgid in self._unsigned_allow else "unsigned"
        sig = frame[-6:]
        if hashlib.sha256(key + frame[:-6]).digest()[:6] != sig:
            return "bad_signature"
        link_id = frame[-13]
        ts = int.from_bytes(frame[-12:-6], "little")
        sysid, compid = frame_source(frame)
        stream = (link_id, sysid, compid)
        last = self._streams.get(stream)
        now_ts = max(self._ts, signing_timestamp_now(self.wall()))
        if last is None:
            if ts + _SIGNING_NEW_STREAM_MAX_AGE < now_ts:
                return "replay"
        elif ts <= last:
            return "replay"
        self._streams[stream] = ts
        self._ts = max(self._ts, ts)
        return None

    def stamp_outgoing(self, mav: Any) -> None:
        """Before packing: keep a signing link's timestamp near the wall clock."""
        if mav.signing.sign_outgoing:
            # A new peer rejects streams more than a minute behind its own clock.
            mav.signing.timestamp = max(mav.signing.timestamp, signing_timestamp_now(self.wall()))
