"""What the link does carry (pure): achieved rates, bytes/s and sequence-number loss.

`RateMeter`: achieved rate and bytes/s per message type over a sliding window, and loss
from the MAVLink sequence numbers per source (`SequenceLoss`: 8-bit wraparound; duplicates
and reordering are not loss). Times are seconds on any one clock the caller keeps to,
passed in as arguments.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from typing import Any

from hmmpc_offboard.mavlink.linkhealth.frames import MsgKey, frame_bytes, message_name

__all__ = ["RateMeter", "SequenceLoss"]


class SequenceLoss:
    """Loss from one source's MAVLink 2 sequence numbers (uint8, one counter per sender
    across all its messages).

    A forward step of ``d`` (1..127, mod 256) after the highest seen counts ``d - 1``
    missing; a step back (128..255) is a late frame: it fills a missing slot (reordering,
    not loss) or was seen already (a duplicate); ``0`` is a duplicate of the newest. Slots
    more than 255 behind the newest are settled (lost for good). A gap of more than
    ``resync_s`` without frames re-anchors without counting (an outage is not "loss": the
    8-bit counter cannot say how many frames it hid).
    """

    def __init__(self, resync_s: float = 2.0) -> None:
        self.resync_s = resync_s
        self.received = 0
        self.lost = 0  # missing now (late arrivals take it back)
        self.duplicates = 0
        self.reordered = 0
        self.resyncs = 0
        self._top: int | None = None  # unwrapped highest sequence
        self._missing: set[int] = set()
        self._t_last: float | None = None

    def add(self, seq: int, t_s: float) -> int:
        """One frame; returns the change in ``lost`` it caused (+gap, -1 late, 0)."""
        seq = int(seq) & 0xFF
        gap_reset = self._t_last is not None and t_s - self._t_last > self.resync_s
        self._t_last = t_s if self._t_last is None else max(self._t_last, t_s)
        if self._top is None or gap_reset:
            if gap_reset:
                self.resyncs += 1
            base = 0 if self._top is None else (self._top + 256) & ~0xFF
            self._top = base + seq
            self._missing.clear()
            self.received += 1
            return 0
        d = (seq - self._top) & 0xFF
        if d == 0:
            self.duplicates += 1
            return 0
        if d < 128:
            new_top = self._top + d
            for u in range(self._top + 1, new_top):
                self._missing.add(u)
            self._top = new_top
            self.received += 1
            self.lost += d - 1
            # settle slots too old to ever be told apart from a new lap
            if self._missing:
                self._missing = {u for u in self._missing if new_top - u < 256}
            return d - 1
        u = self._top - (256 - d)
        if u in self._missing:
            self._missing.discard(u)
            self.received += 1
            self.reordered += 1
            self.lost -= 1
            return -1
        self.duplicates += 1  # seen already (or older than we track)
        return 0

    @property
    def loss_fraction(self) -> float:
        n = self.received + self.lost
        return self.lost / n if n else 0.0


class RateMeter:
    """Per message type: achieved rate and bytes/s over a sliding window; per source
    (sysid, compid): sequence-number loss, total and over the window."""

    def __init__(self, window_s: float = 2.0, *, resync_s: float = 2.0) -> None:
        if not window_s > 0:
            raise ValueError(f"window {window_s!r} s: must be > 0")
        self.window_s = float(window_s)
        self.resync_s = resync_s
        self._msgs: dict[str, deque[tuple[float, int]]] = {}
        self._sources: dict[tuple[int, int], SequenceLoss] = {}
        self._loss_events: dict[tuple[int, int], deque[tuple[float, int, int]]] = {}
        self._t0: float | None = None
        self._t_now = -math.inf

    def add(
        self,
        msg: MsgKey,
        t_s: float,
        nbytes: int | None = None,
        *,
        seq: int | None = None,
        src: tuple[int, int] | None = None,
    ) -> None:
        """One frame of ``msg`` received at ``t_s`` (``nbytes``: its size on the wire,
        default the worst-case frame; ``seq`` / ``src``: its sequence number and sender)."""
        name = msg if isinstance(msg, str) else message_name(msg)
        if nbytes is None:
            nbytes = frame_bytes(name)
        if self._t0 is None:
            self._t0 = t_s
        self._t_now = max(self._t_now, t_s)
        q = self._msgs.setdefault(name, deque())
        q.append((t_s, int(nbytes)))
        self._prune(q, self._t_now)
        if seq is not None and src is not None:
            sl = self._sources.get(src)
            if sl is None:
                sl = self._sources[src] = SequenceLoss(self.resync_s)
                self._loss_events[src] = deque()
            before = sl.received
            d_lost = sl.add(seq, t_s)
            ev = self._loss_events[src]
            ev.append((t_s, sl.received - before, d_lost))
            self._prune(ev, self._t_now)

    def _prune(self, q: deque[Any], now_s: float) -> None:
        while q and q[0][0] < now_s - self.window_s:
            q.popleft()

    def _span_s(self, now_s: float) -> float:
        # The window, or the time since the first frame while the window is not yet full
        # (at least a tenth of the window: one frame just in is not 1 GHz).
        if self._t0 is None:
            return self.window_s
        return max(min(self.window_s, now_s - self._t0), 0.1 * self.window_s)

    def _window(self, name: str, now_s: float) -> list[tuple[float, int]]:
        q = self._msgs.get(name)
        if not q:
            return []
        lo = now_s - self.window_s
        return [e for e in q if lo <= e[0] <= now_s]

    def messages(self) -> list[str]:
        return sorted(self._msgs)

    def rate_hz(self, msg: MsgKey, now_s: float) -> float:
        """Frames per second of ``msg`` over the window ending at ``now_s``."""
        name = msg if isinstance(msg, str) else message_name(msg)
        return len(self._window(name, now_s)) / self._span_s(now_s)

    def bytes_per_s(self, msg: MsgKey | None, now_s: float) -> float:
        """Bytes per second of ``msg`` (None: of every message) over the window."""
        if msg is None:
            names = list(self._msgs)
        else:
            names = [msg if isinstance(msg, str) else message_name(msg)]
        total = sum(b for n in names for _, b in self._window(n, now_s))
        return total / self._span_s(now_s)

    def rate_fractions(
        self, requested_hz: Mapping[MsgKey, float], now_s: float
    ) -> dict[str, float]:
        """Achieved / requested rate per requested message (> 0 Hz)."""
        out = {}
        for m, hz in requested_hz.items():
            if hz > 0:
                name = m if isinstance(m, str) else message_name(m)
                out[name] = self.rate_hz(name, now_s) / hz
        return out

    def sources(self) -> list[tuple[int, int]]:
        return sorted(self._sources)

    def sequence(self, src: tuple[int, int]) -> SequenceLoss | None:
        """The running sequence accounting of one sender (totals since the first frame)."""
        return self._sources.get(src)

    def loss_fraction(
        self, src: tuple[int, int] | None = None, now_s: float | None = None
    ) -> float:
        """Lost / (received + lost) over the window (``now_s``) or since the start (None);
        ``src`` None: every source together."""
        srcs = [src] if src is not None else list(self._sources)
        rec = lost = 0
        for s in srcs:
            if now_s is None:
                sl = self._sources.get(s)
                if sl is not None:
                    rec += sl.received
                    lost += sl.lost
                continue
            lo = now_s - self.window_s
            for t, r, d in self._loss_events.get(s, ()):
                if lo <= t <= now_s:
                    rec += r
                    lost += d
        lost = max(lost, 0)  # late frames whose loss was counted before the window
        n = rec + lost
        return lost / n if n else 0.0
