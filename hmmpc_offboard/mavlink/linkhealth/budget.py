"""The link budget (pure): bytes per second the runner's streams need against a capacity.

`StreamPlan` (what the runner asks for and sends: telemetry down, setpoints / heartbeat /
TIMESYNC up), `LinkBudget` (that load against a capacity, ``capacity_from_baud``: 8N1
serial carries baud / 10 bytes/s, with headroom), and `degraded_plan`: the lower-rate plan
that fits when the default does not.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import Literal

from hmmpc_offboard.mavlink.linkhealth.frames import MsgKey, frame_bytes, message_name

__all__ = [
    "DegradedPlan",
    "LinkBudget",
    "StreamPlan",
    "capacity_from_baud",
    "degraded_plan",
]


def capacity_from_baud(baud: float) -> float:
    """Bytes/s an 8N1 serial line carries (10 bits a byte: start, 8 data, stop)."""
    if not (baud > 0 and math.isfinite(baud)):
        raise ValueError(f"baud {baud!r}: must be > 0")
    return float(baud) / 10.0


def _bytes_per_s(streams_hz: Mapping[MsgKey, float], signed: bool) -> float:
    return float(sum(frame_bytes(m, signed) * hz for m, hz in streams_hz.items() if hz > 0))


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
