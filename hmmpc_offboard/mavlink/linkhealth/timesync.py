"""Clock offset and round trip from TIMESYNC, and telemetry age through them (pure).

`TimesyncEstimator`: round trip and clock offset from TIMESYNC exchanges (the NTP way: the
offset from the lowest-round-trip samples), and offset jumps (a reboot, a clock step). Wire
facts: ``docs/protocol.md#timesync``. `TelemetryAge` / `telemetry_age_s`: how old a sample
is, in autopilot time (``time_boot_ms`` against the autopilot's "now" estimated through
the offset). Every time is an argument.

Time bases. "Ours": a monotonic clock in integer nanoseconds (``*_ns`` arguments,
``time.monotonic_ns()``); against a SITL running at ``time_scale`` it must be scaled by it
(the autopilot's clock runs that much faster). "Autopilot": nanoseconds since its boot, the
clock of both PX4's and ArduPilot's TIMESYNC ``tc1`` and of ``time_boot_ms``. The offset is
autopilot minus ours: ``autopilot_ns = ours_ns + offset_ns``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Literal

import numpy as np

from hmmpc_offboard.mavlink.linkhealth.frames import MsgKey, message_name

__all__ = ["TelemetryAge", "TimesyncEstimator", "TimesyncResult", "telemetry_age_s"]


@dataclass(frozen=True)
class TimesyncResult:
    """What one TIMESYNC exchange did.

    status: "first" (the first sample), "ok" (consistent with the estimate), "pending"
    (inconsistent, awaiting confirmation: an outlier or the start of a jump), "jump" (the
    offset stepped: the window restarted from the new samples).
    """

    status: Literal["first", "ok", "pending", "jump"]
    rtt_s: float
    sample_offset_ns: int
    offset_ns: int  # the estimate after this sample
    step_ns: int = 0  # for "jump": new offset minus old


@dataclass(frozen=True)
class _Exchange:
    send_ns: int
    remote_ns: int
    recv_ns: int

    @property
    def rtt_ns(self) -> int:
        return self.recv_ns - self.send_ns

    @property
    def offset_ns(self) -> float:
        # The NTP midpoint: the autopilot stamped tc1 halfway through the round trip.
        return self.remote_ns - 0.5 * (self.send_ns + self.recv_ns)


class TimesyncEstimator:
    """Round trip and clock offset from TIMESYNC exchanges.

    Protocol: we send ``tc1 = 0, ts1 = our_now_ns`` (`request`); the autopilot answers
    ``tc1 = its ns since boot, ts1 = our ts1`` (`on_timesync`). An incoming TIMESYNC with
    ``tc1 == 0`` is the autopilot's own request (both PX4 and ArduPilot send them), never a
    reply: `on_timesync` returns None for it, and `answer` builds the reply if the caller
    chooses to send one.

    The offset is the median over the lowest-round-trip quarter of the window (at least
    one sample): a sample's offset is off by at most half its round trip, so the fastest
    exchanges bound it tightest. A sample further from the estimate than ``jump_factor``
    times the two half round trips plus ``min_jump_ns`` is physically impossible for a
    steady clock; ``confirm`` such samples in a row that agree with each other are a jump
    (the window restarts from them), a lone one is an outlier (dropped).
    """

    def __init__(
        self,
        *,
        window: int = 32,
        jump_factor: float = 2.0,
        min_jump_ns: int = 10_000_000,
        confirm: int = 2,
        max_outstanding: int = 16,
        max_wait_ns: int = 5_000_000_000,
    ) -> None:
        if window < 1 or confirm < 1 or max_outstanding < 1:
            raise ValueError("window, confirm and max_outstanding must be >= 1")
        self.window = int(window)
        self.jump_factor = float(jump_factor)
        self.min_jump_ns = int(min_jump_ns)
        self.confirm = int(confirm)
        self.max_outstanding = int(max_outstanding)
        self.max_wait_ns = int(max_wait_ns)
        self._samples: deque[_Exchange] = deque(maxlen=self.window)
        self._pending: list[_Exchange] = []
        self._outstanding: dict[int, int] = {}  # ts1 -> our send time
        self._last_ts1: int | None = None
        self._offset: float | None = None
        self._ref_rtt_ns = 0
        self.jumps = 0
        self.outliers = 0
        self.timeouts = 0  # requests never answered within max_wait_ns
        self.unmatched = 0  # replies to a request we did not send (or a duplicate)
        self.requests_seen = 0  # the autopilot's own requests (tc1 == 0)
        self.last_jump: TimesyncResult | None = None

    # -- the wire ----------------------------------------------------------------------------
    def request(self, our_now_ns: int) -> int:
        """The ``ts1`` to send (with ``tc1 = 0``) now; remembered until answered."""
        ts1 = int(our_now_ns)
        if self._last_ts1 is not None and ts1 <= self._last_ts1:
            ts1 = self._last_ts1 + 1  # unique, so a reply names its request
        self._last_ts1 = ts1
        self._expire(int(our_now_ns))
        self._outstanding[ts1] = ts1
        while len(self._outstanding) > self.max_outstanding:
            self._outstanding.pop(next(iter(self._outstanding)))
            self.timeouts += 1
        return ts1

    def on_timesync(self, tc1: int, ts1: int, our_now_ns: int) -> TimesyncResult | None:
        """A TIMESYNC received at ``our_now_ns``: a reply to one of ours is fused; anything
        else (the autopilot's request, someone else's reply) returns None."""
        if tc1 == 0:
            self.requests_seen += 1
            return None
        self._expire(int(our_now_ns))
        send_ns = self._outstanding.pop(int(ts1), None)
        if send_ns is None:
            self.unmatched += 1
            return None
        return self.add_exchange(send_ns, int(tc1), int(our_now_ns))

    @staticmethod
    def answer(ts1: int, our_now_ns: int) -> tuple[int, int]:
        """The (tc1, ts1) answering the autopilot's request ``ts1``."""
        return int(our_now_ns), int(ts1)

    def _expire(self, now_ns: int) -> None:
        old = [k for k, t in self._outstanding.items() if now_ns - t > self.max_wait_ns]
        for k in old:
            del self._outstanding[k]
        self.timeouts += len(old)

    @property
    def outstanding(self) -> int:
        return len(self._outstanding)

    # -- the estimate ------------------------------------------------------------------------
    def add_exchange(self, send_ns: int, tc1_ns: int, recv_ns: int) -> TimesyncResult:
        """One exchange: our send time, the autopilot's tc1, our receive time (ns)."""
        ex = _Exchange(int(send_ns), int(tc1_ns), int(recv_ns))
        if ex.rtt_ns < 0:
            raise ValueError(f"receive {recv_ns} before send {send_ns}")
        rtt_s = ex.rtt_ns * 1e-9
        if self._offset is None:
            self._samples.append(ex)
            self._estimate()
            return TimesyncResult("first", rtt_s, round(ex.offset_ns), self.offset_ns or 0)
        if self._consistent(ex, self._offset, self._ref_rtt_ns):
            if self._pending:
                self.outliers += len(self._pending)
                self._pending.clear()
            self._samples.append(ex)
            self._estimate()
            return TimesyncResult("ok", rtt_s, round(ex.offset_ns), self.offset_ns or 0)
        if self._pending and not self._consistent(
            ex, self._pending[-1].offset_ns, self._pending[-1].rtt_ns
        ):
            self.outliers += len(self._pending)
            self._pending.clear()
        self._pending.append(ex)
        if len(self._pending) < self.confirm:
            return TimesyncResult("pending", rtt_s, round(ex.offset_ns), self.offset_ns or 0)
        old = self._offset
        self._samples.clear()
        self._samples.extend(self._pending)
        self._pending.clear()
        self._estimate()
        self.jumps += 1
        new = self._offset
        res = TimesyncResult("jump", rtt_s, round(ex.offset_ns), round(new), round(new - old))
        self.last_jump = res
        return res

    def _consistent(self, ex: _Exchange, offset: float, ref_rtt_ns: float) -> bool:
        tol = self.jump_factor * 0.5 * (ex.rtt_ns + ref_rtt_ns) + self.min_jump_ns
        return abs(ex.offset_ns - offset) <= tol

    def _estimate(self) -> None:
        rtt = np.array([s.rtt_ns for s in self._samples], dtype=float)
        off = np.array([s.offset_ns for s in self._samples], dtype=float)
        n_best = max(1, len(rtt) // 4)
        best = np.argsort(rtt, kind="stable")[:n_best]
        self._offset = float(np.median(off[best]))
        self._ref_rtt_ns = float(rtt[best].max())

    def reset(self) -> None:
        """Forget the samples (not the counters): e.g. after a reboot the caller saw."""
        self._samples.clear()
        self._pending.clear()
        self._offset = None
        self._ref_rtt_ns = 0

    @property
    def samples(self) -> int:
        return len(self._samples)

    @property
    def offset_ns(self) -> int | None:
        """Autopilot clock minus ours (None before the first reply)."""
        return None if self._offset is None else round(self._offset)

    def _rtts_s(self) -> np.ndarray:
        return np.array([s.rtt_ns for s in self._samples], dtype=float) * 1e-9

    @property
    def rtt_median_s(self) -> float:
        r = self._rtts_s()
        return float(np.median(r)) if r.size else math.nan

    @property
    def rtt_p90_s(self) -> float:
        r = self._rtts_s()
        return float(np.percentile(r, 90)) if r.size else math.nan

    @property
    def rtt_min_s(self) -> float:
        r = self._rtts_s()
        return float(r.min()) if r.size else math.nan

    def autopilot_now_ns(self, our_now_ns: int) -> int | None:
        """The autopilot's clock (ns since its boot) now, estimated; None without a sample."""
        off = self.offset_ns
        return None if off is None else int(our_now_ns) + off


# -- telemetry age ---------------------------------------------------------------------------


def telemetry_age_s(offset_ns: int | None, sample_time_boot_ms: float, our_now_ns: int) -> float:
    """Age of a sample stamped ``time_boot_ms``: the autopilot's now (ours + offset) minus
    the stamp, in seconds; NaN without an offset."""
    if offset_ns is None:
        return math.nan
    return (int(our_now_ns) + int(offset_ns)) * 1e-9 - float(sample_time_boot_ms) * 1e-3


class TelemetryAge:
    """Per message, the age of the newest sample (for the log), through a timesync."""

    def __init__(self, timesync: TimesyncEstimator) -> None:
        self.timesync = timesync
        self.last_s: dict[str, float] = {}
        self.max_s: dict[str, float] = {}

    def age_s(self, sample_time_boot_ms: float, our_now_ns: int) -> float:
        return telemetry_age_s(self.timesync.offset_ns, sample_time_boot_ms, our_now_ns)

    def observe(self, msg: MsgKey, sample_time_boot_ms: float, our_now_ns: int) -> float:
        """Record (and return) the age of a sample of ``msg`` received at ``our_now_ns``."""
        name = msg if isinstance(msg, str) else message_name(msg)
        a = self.age_s(sample_time_boot_ms, our_now_ns)
        self.last_s[name] = a
        if math.isfinite(a):
            self.max_s[name] = max(self.max_s.get(name, -math.inf), a)
        return a
