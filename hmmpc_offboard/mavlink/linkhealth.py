"""Pure link accounting: what the link must carry, what it does carry, and how late.

Owns the measurements behind "know the link" (issue 23, rule 4), none of which touch a
socket or a clock (every time is an argument):

- `frame_bytes`: the MAVLink 2 frame of a message on the wire, worst case (header 10 +
  the full payload, extensions included + CRC 2, + 13 signed). MAVLink 2 trims trailing
  zero bytes of a payload; a budget cannot count on that, so the full payload is used.
- `StreamPlan`, `LinkBudget`, `degraded_plan`: the bytes per second each direction of the
  runner's streams (telemetry down, setpoints / heartbeat / TIMESYNC up) against a
  capacity (``capacity_from_baud``: 8N1 serial carries baud / 10 bytes/s), with headroom,
  and the lower-rate plan that fits when the default does not.
- `TimesyncEstimator`: round trip and clock offset from TIMESYNC exchanges (the NTP way:
  the offset from the lowest-round-trip samples), and offset jumps (a reboot, a clock
  step). Wire facts: ``docs/protocol.md#timesync``.
- `RateMeter`: achieved rate and bytes/s per message type over a sliding window, and loss
  from the MAVLink sequence numbers per source (8-bit wraparound; duplicates and
  reordering are not loss).
- `TelemetryAge`: how old a sample is, in autopilot time (``time_boot_ms`` against the
  autopilot's "now" estimated through the offset).
- `link_verdict`: thresholds + measurements -> "ok" | "degrade" | "refuse" and one line.

Time bases. "Ours": a monotonic clock in integer nanoseconds (``*_ns`` arguments,
``time.monotonic_ns()``); against a SITL running at ``time_scale`` it must be scaled by it
(the autopilot's clock runs that much faster). "Autopilot": nanoseconds since its boot, the
clock of both PX4's and ArduPilot's TIMESYNC ``tc1`` and of ``time_boot_ms``. Rates and
windows (`RateMeter`) take seconds on any one clock the caller keeps to. The offset is
autopilot minus ours: ``autopilot_ns = ours_ns + offset_ns``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from pymavlink.dialects.v20 import common as _ml

__all__ = [
    "MAVLINK2_CRC_BYTES",
    "MAVLINK2_HEADER_BYTES",
    "MAVLINK2_SIGNATURE_BYTES",
    "DegradedPlan",
    "LinkBudget",
    "LinkThresholds",
    "LinkVerdict",
    "RateMeter",
    "SequenceLoss",
    "StreamPlan",
    "TelemetryAge",
    "TimesyncEstimator",
    "TimesyncResult",
    "capacity_from_baud",
    "degraded_plan",
    "frame_bytes",
    "link_verdict",
    "message_name",
    "payload_bytes",
    "telemetry_age_s",
]

MAVLINK2_HEADER_BYTES = 10  # STX, len, incompat, compat, seq, sysid, compid, msgid (3)
MAVLINK2_CRC_BYTES = 2
MAVLINK2_SIGNATURE_BYTES = 13  # link id, 48-bit timestamp, 48-bit signature

_BY_NAME: dict[str, Any] = {c.msgname: c for c in _ml.mavlink_map.values()}

MsgKey = str | int


# -- frames ----------------------------------------------------------------------------------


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


def capacity_from_baud(baud: float) -> float:
    """Bytes/s an 8N1 serial line carries (10 bits a byte: start, 8 data, stop)."""
    if not (baud > 0 and math.isfinite(baud)):
        raise ValueError(f"baud {baud!r}: must be > 0")
    return float(baud) / 10.0


def _bytes_per_s(streams_hz: Mapping[MsgKey, float], signed: bool) -> float:
    return float(sum(frame_bytes(m, signed) * hz for m, hz in streams_hz.items() if hz > 0))


# -- the budget -------------------------------------------------------------------------------


@dataclass(frozen=True)
class StreamPlan:
    """The runner's streams: what it asks the autopilot for and what it sends.

    ``rate_hz`` is both ATTITUDE_QUATERNION (down) and SET_ATTITUDE_TARGET (up); 0 Hz
    means "not requested". ``extra_downlink_hz``: what the autopilot sends besides (its
    TIMESYNC requests, a GCS stream set, ...), as {message: Hz}.
    """

    rate_hz: float
    position_rate_hz: float
    imu_rate_hz: float = 50.0  # HIGHRES_IMU (the hover-thrust estimator's input)
    ext_sys_state_hz: float = 5.0
    sys_status_hz: float = 2.0
    heartbeat_hz: float = 1.0  # each way
    timesync_hz: float = 1.0  # our requests up, the replies down
    output: str = "rate"  # the setpoint the controller streams: "rate" | "attitude"
    extra_downlink_hz: Mapping[MsgKey, float] = field(default_factory=dict)

    def downlink_hz(self) -> dict[str, float]:
        d: dict[str, float] = {
            "ATTITUDE_QUATERNION": self.rate_hz,
            "LOCAL_POSITION_NED": self.position_rate_hz,
            "HIGHRES_IMU": self.imu_rate_hz,
            "EXTENDED_SYS_STATE": self.ext_sys_state_hz,
            "SYS_STATUS": self.sys_status_hz,
            "HEARTBEAT": self.heartbeat_hz,
            "TIMESYNC": self.timesync_hz,
        }
        for m, hz in self.extra_downlink_hz.items():
            name = message_name(m)
            d[name] = d.get(name, 0.0) + hz
        return {k: v for k, v in d.items() if v > 0}

    def uplink_hz(self) -> dict[str, float]:
        d = {
            "SET_ATTITUDE_TARGET": self.rate_hz,
            "HEARTBEAT": self.heartbeat_hz,
            "TIMESYNC": self.timesync_hz,
        }
        return {k: v for k, v in d.items() if v > 0}

    def describe(self) -> str:
        imu = f"HIGHRES_IMU {self.imu_rate_hz:g} Hz" if self.imu_rate_hz > 0 else "no HIGHRES_IMU"
        return (
            f"{self.output} output at {self.rate_hz:g} Hz, position {self.position_rate_hz:g} "
            f"Hz, {imu}"
        )


@dataclass(frozen=True)
class LinkBudget:
    """Bytes per second each direction against a capacity.

    ``capacity_bytes_s``: per direction for a full-duplex link (a serial line, UDP); for a
    half-duplex one (``duplex="half"``: a TDM radio shares its air time) both directions
    together. It fits when the load is at most ``headroom`` of it: a queue that is fed as
    fast as it drains still grows with every burst (a 2 kB radio buffer is 0.36 s at
    57600 baud).
    """

    downlink_hz: Mapping[MsgKey, float]
    uplink_hz: Mapping[MsgKey, float]
    capacity_bytes_s: float
    signed: bool = False
    headroom: float = 0.7
    duplex: Literal["full", "half"] = "full"

    def __post_init__(self) -> None:
        if not (self.capacity_bytes_s > 0 and math.isfinite(self.capacity_bytes_s)):
            raise ValueError(f"capacity {self.capacity_bytes_s!r} B/s: must be > 0")
        if not 0 < self.headroom <= 1:
            raise ValueError(f"headroom {self.headroom!r}: must be in (0, 1]")
        if self.duplex not in ("full", "half"):
            raise ValueError(f"duplex {self.duplex!r}: 'full' or 'half'")

    @classmethod
    def for_plan(
        cls,
        plan: StreamPlan,
        capacity_bytes_s: float,
        *,
        signed: bool = False,
        headroom: float = 0.7,
        duplex: Literal["full", "half"] = "full",
    ) -> LinkBudget:
        return cls(plan.downlink_hz(), plan.uplink_hz(), capacity_bytes_s, signed, headroom, duplex)

    @property
    def downlink_bytes_s(self) -> float:
        # A signed link: the autopilot signs what it sends too (PX4, ArduPilot).
        return _bytes_per_s(self.downlink_hz, self.signed)

    @property
    def uplink_bytes_s(self) -> float:
        return _bytes_per_s(self.uplink_hz, self.signed)

    @property
    def limit_bytes_s(self) -> float:
        return self.headroom * self.capacity_bytes_s

    def utilisation(self) -> tuple[float, float]:
        """(downlink, uplink) load as fractions of the capacity (half duplex: both the sum)."""
        down, up = self.downlink_bytes_s, self.uplink_bytes_s
        if self.duplex == "half":
            both = (down + up) / self.capacity_bytes_s
            return both, both
        return down / self.capacity_bytes_s, up / self.capacity_bytes_s

    @property
    def fits(self) -> bool:
        down, up = self.utilisation()
        return down <= self.headroom and up <= self.headroom

    def queue_delay_s(self, queue_bytes: float) -> float:
        """How long a full queue of ``queue_bytes`` takes to drain at the capacity."""
        return queue_bytes / self.capacity_bytes_s

    def load_text(self) -> str:
        """The load against the capacity, e.g. "downlink 11987 B/s (208 %), uplink ..."."""
        down, up = self.utilisation()
        cap = f"{self.capacity_bytes_s:.0f} B/s"
        sig = ", signed" if self.signed else ""
        lim = f"limit {100 * self.headroom:.0f} %"
        if self.duplex == "half":
            both = self.downlink_bytes_s + self.uplink_bytes_s
            return f"{both:.0f} B/s both ways ({100 * down:.0f} %) of {cap} half duplex{sig}, {lim}"
        return (
            f"downlink {self.downlink_bytes_s:.0f} B/s ({100 * down:.0f} %), uplink "
            f"{self.uplink_bytes_s:.0f} B/s ({100 * up:.0f} %) of {cap}{sig}, {lim}"
        )

    def reason(self) -> str:
        """One line: the load and whether it fits."""
        return f"{self.load_text()}: {'fits' if self.fits else 'does not fit'}"


@dataclass(frozen=True)
class DegradedPlan:
    """A lower-rate `StreamPlan` that fits, its budget, and why."""

    plan: StreamPlan
    budget: LinkBudget
    reason: str


def degraded_plan(
    plan: StreamPlan,
    capacity_bytes_s: float,
    *,
    signed: bool = False,
    headroom: float = 0.7,
    duplex: Literal["full", "half"] = "full",
    max_rate_hz: float = 25.0,
    rates_hz: Iterable[float] = (25.0, 20.0, 15.0, 10.0),
    position_rates_hz: Iterable[float] = (10.0, 5.0),
) -> DegradedPlan | None:
    """The fastest lower-rate plan that fits, or None when even the slowest does not.

    The degraded plan streams attitude setpoints (the autopilot closes its own attitude
    loop: a body-rate loop cannot be closed at 25 Hz over a radio), at most ``max_rate_hz``,
    position at 10 (else 5) Hz, and no HIGHRES_IMU: the hover-thrust estimator then keeps
    its seed, the autopilot's parameter. Extra autopilot streams are kept as they are.
    """
    rates = sorted({min(r, max_rate_hz, plan.rate_hz) for r in rates_hz if r > 0}, reverse=True)
    pos_rates = sorted({p for p in position_rates_hz if p > 0}, reverse=True)
    for rate in rates:
        for pos in pos_rates:
            cand = replace(
                plan,
                rate_hz=rate,
                position_rate_hz=min(pos, plan.position_rate_hz, rate),
                imu_rate_hz=0.0,
                output="attitude",
            )
            b = LinkBudget.for_plan(
                cand, capacity_bytes_s, signed=signed, headroom=headroom, duplex=duplex
            )
            if b.fits:
                old = LinkBudget.for_plan(
                    plan, capacity_bytes_s, signed=signed, headroom=headroom, duplex=duplex
                )
                why = (
                    f"{plan.describe()} does not fit ({old.load_text()}); degraded to "
                    f"{cand.describe()} ({b.load_text()})"
                )
                return DegradedPlan(cand, b, why)
    return None


# -- TIMESYNC -------------------------------------------------------------------------------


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


# -- rates and loss --------------------------------------------------------------------------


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


# -- the verdict -----------------------------------------------------------------------------


@dataclass(frozen=True)
class LinkThresholds:
    """What a link must show before arming (and keep in flight)."""

    max_rtt_s: float = 0.25  # round trip (p90) above this is too slow to fly
    max_loss_fraction: float = 0.10
    min_rate_fraction: float = 0.8  # achieved / requested, every requested stream
    require_rtt: bool = True  # no TIMESYNC reply at all -> refuse


@dataclass(frozen=True)
class LinkVerdict:
    outcome: Literal["ok", "degrade", "refuse"]
    reason: str


def link_verdict(
    thresholds: LinkThresholds,
    *,
    rtt_s: float | None,
    loss_fraction: float | None,
    rate_fractions: Mapping[str, float],
    budget_fits: bool | None = None,
    can_degrade: bool = False,
) -> LinkVerdict:
    """Thresholds + measurements -> "ok" | "degrade" | "refuse", with one line why.

    Streams below their rate or a budget that does not fit are a bandwidth problem:
    lower rates fix it ("degrade", if ``can_degrade``: a degraded plan exists and is not
    already flown; else "refuse"). A slow round trip counts as bandwidth (queueing) when
    such a problem is present, else as a slow link; a slow link and too much loss are not
    fixed by lower rates: "refuse".
    """
    th = thresholds
    bandwidth: list[str] = []
    hard: list[str] = []
    low = {k: v for k, v in rate_fractions.items() if not v >= th.min_rate_fraction}
    if low:
        worst = sorted(low.items(), key=lambda kv: kv[1])
        txt = ", ".join(f"{k} {100 * v:.0f} %" for k, v in worst[:3])
        more = f" (+{len(worst) - 3} more)" if len(worst) > 3 else ""
        bandwidth.append(
            f"streams below {100 * th.min_rate_fraction:.0f} % of the requested rate: {txt}{more}"
        )
    if budget_fits is False:
        bandwidth.append("the requested streams exceed the link's budget")
    if rtt_s is None or not math.isfinite(rtt_s):
        if th.require_rtt:
            hard.append("no round trip measured (no TIMESYNC reply)")
    elif rtt_s > th.max_rtt_s:
        txt = f"round trip {1e3 * rtt_s:.0f} ms > {1e3 * th.max_rtt_s:.0f} ms"
        (bandwidth if bandwidth else hard).append(txt)
    if loss_fraction is not None and loss_fraction > th.max_loss_fraction:
        hard.append(f"loss {100 * loss_fraction:.1f} % > {100 * th.max_loss_fraction:.0f} %")
    if hard:
        return LinkVerdict("refuse", "; ".join(hard + bandwidth))
    if bandwidth:
        if can_degrade:
            return LinkVerdict("degrade", "; ".join(bandwidth) + ": degrading the streams")
        return LinkVerdict("refuse", "; ".join(bandwidth) + " (no lower-rate plan left)")
    parts = []
    if rtt_s is not None and math.isfinite(rtt_s):
        parts.append(f"round trip {1e3 * rtt_s:.0f} ms")
    if loss_fraction is not None:
        parts.append(f"loss {100 * loss_fraction:.1f} %")
    if rate_fractions:
        parts.append(f"streams >= {100 * min(rate_fractions.values()):.0f} % of requested")
    return LinkVerdict("ok", ", ".join(parts) if parts else "nothing measured against")
