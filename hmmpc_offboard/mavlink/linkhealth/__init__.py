"""Pure link accounting: what the link must carry, what it does carry, and how late.

Owns the measurements behind "know the link" (issue 23, rule 4), none of which touch a
socket or a clock (every time is an argument). One module per question:

- `frames`: `frame_bytes`, the MAVLink 2 frame of a message on the wire, worst case.
- `budget`: `StreamPlan`, `LinkBudget`, `degraded_plan`: the bytes per second each
  direction of the runner's streams need against a capacity (``capacity_from_baud``), with
  headroom, and the lower-rate plan that fits when the default does not.
- `timesync`: `TimesyncEstimator` (round trip, clock offset, offset jumps from TIMESYNC)
  and `TelemetryAge` (how old a sample is, in autopilot time).
- `meters`: `RateMeter` (achieved rate and bytes/s per message type over a sliding
  window) and `SequenceLoss` (loss from one source's sequence numbers).
- `verdict`: `link_verdict`: thresholds + measurements -> "ok" | "degrade" | "refuse".

The names are re-exported here: ``from hmmpc_offboard.mavlink.linkhealth import ...``.

Time bases. "Ours": a monotonic clock in integer nanoseconds (``*_ns`` arguments,
``time.monotonic_ns()``); against a SITL running at ``time_scale`` it must be scaled by it
(the autopilot's clock runs that much faster). "Autopilot": nanoseconds since its boot, the
clock of both PX4's and ArduPilot's TIMESYNC ``tc1`` and of ``time_boot_ms``. The offset is
autopilot minus ours: ``autopilot_ns = ours_ns + offset_ns``. Rates and windows
(`RateMeter`) take seconds on any one clock the caller keeps to.
"""

from __future__ import annotations

from hmmpc_offboard.mavlink.linkhealth.budget import (
    DegradedPlan,
    LinkBudget,
    StreamPlan,
    capacity_from_baud,
    degraded_plan,
)
from hmmpc_offboard.mavlink.linkhealth.frames import (
    MAVLINK2_CRC_BYTES,
    MAVLINK2_HEADER_BYTES,
    MAVLINK2_SIGNATURE_BYTES,
    frame_bytes,
    message_name,
    payload_bytes,
)
from hmmpc_offboard.mavlink.linkhealth.meters import RateMeter, SequenceLoss
from hmmpc_offboard.mavlink.linkhealth.timesync import (
    TelemetryAge,
    TimesyncEstimator,
    TimesyncResult,
    telemetry_age_s,
)
from hmmpc_offboard.mavlink.linkhealth.verdict import LinkThresholds, LinkVerdict, link_verdict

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
