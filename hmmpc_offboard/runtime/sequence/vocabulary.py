"""The flight sequence's vocabulary: what a backend tells it and what it asks a backend to do.

An `Observation` (with its `HeartbeatView` and `CommandView`s) is what the backend knows at
one instant; the `Action`s are what the sequence returns, executed in order; `schedule_step`
is the autopilot-time schedule both backends check on each tick. Pure data: no decisions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hmmpc_offboard.runtime.phases import Phase


# -- observations ----------------------------------------------------------------------------
@dataclass(frozen=True)
class HeartbeatView:
    """The autopilot's newest HEARTBEAT, as far as the sequence cares."""

    custom_mode: int
    armed: bool
    system_status: int
    wall_s: float  # wall time it arrived (compared with `Observation.wall_s`)


@dataclass(frozen=True)
class CommandView:
    """The newest command of one kind the backend sent for the sequence."""

    done: bool
    accepted: bool
    text: str  # the ACK, described ("ACCEPTED", "DENIED", "no ACK within 1.5 s", ...)


@dataclass(frozen=True)
class Observation:
    """What the backend knows at one instant.

    ``now_s`` is watchdog time (wall x time scale), ``heartbeat_age_s`` too; ``t_s`` and
    ``phase_age_t_s`` are autopilot time (the newest telemetry's; NaN before any).
    """

    now_s: float
    wall_s: float = 0.0
    t_s: float = math.nan
    phase_age_t_s: float = 0.0
    heartbeat: HeartbeatView | None = None
    heartbeat_age_s: float = 0.0
    # Any decoded frame of the autopilot: how long ago (watchdog s) and when (wall s).
    link_age_s: float = 0.0
    last_rx_wall_s: float = -math.inf
    # A second vehicle with our autopilot's ids, two clocks, another controller commanding
    # it: why one autopilot is not what we are talking to (None: nothing seen).
    vehicle_problem: str | None = None
    autopilot_failsafe_text: bool = False  # a failsafe text from it in the last seconds
    link_ready: bool = True  # the backend measured the link and it may carry the flight
    prearm_ok: bool | None = None
    estimate_ok: bool = False
    stale: str | None = None  # why telemetry is stale (None: fresh)
    estimate_problem: str = ""  # why there is no healthy estimate
    mode_ack: CommandView | None = None
    arm_ack: CommandView | None = None
    texts: str = ""  # the autopilot's texts since the last `MarkTexts`, plus link hints
    interrupts: int = 0


# -- actions ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Say:
    text: str


@dataclass(frozen=True)
class Enter:
    phase: Phase


@dataclass(frozen=True)
class SetMode:
    """Send the mode change; its ACK comes back as `Observation.mode_ack` unless
    ``tracked`` is False (a last request on the way out)."""

    mode: str
    tracked: bool = True


@dataclass(frozen=True)
class Arm:
    """Send ARM (True) or DISARM (False); an ARM's ACK comes back as ``arm_ack``."""

    arm: bool


@dataclass(frozen=True)
class Stream:
    """Stream setpoints of ``kind`` (idle | control | level); None stops the stream.
    ``reset_ticks``: the tick statistics start here."""

    kind: str | None
    reset_ticks: bool = False


@dataclass(frozen=True)
class CancelCommands:
    """Forget every command still waiting for an ACK (the link layer's retries too)."""


@dataclass(frozen=True)
class MarkTexts:
    """From here on, `Observation.texts` collects the autopilot's texts."""


@dataclass(frozen=True)
class Hold:
    """The reference becomes a hover where the vehicle is now."""


@dataclass(frozen=True)
class BeginTakeoff:
    """Plan the take-off from where the vehicle is and fly it with the controller."""


@dataclass(frozen=True)
class StartMission:
    """The mission's clock starts at autopilot time ``t_s``."""

    t_s: float


@dataclass(frozen=True)
class DisarmIfGrounded:
    """Landing: disarm if the autopilot has said "on the ground" long enough."""


@dataclass(frozen=True)
class Finish:
    outcome: str
    reason: str
    safe: str | None = None
    confirmed: bool = False
    chosen_by: str = ""  # who chose the final mode (`chooser.CHOSEN_BY_*`); "" where none was


Action = (
    Say
    | Enter
    | SetMode
    | Arm
    | Stream
    | CancelCommands
    | MarkTexts
    | Hold
    | BeginTakeoff
    | StartMission
    | DisarmIfGrounded
    | Finish
)


def schedule_step(
    phase: Phase,
    phase_age_t_s: float,
    takeoff_s: float | None,
    mission_age_t_s: float | None,
    mission_s: float,
) -> str | None:
    """Which autopilot-time transition is due: "mission" (take-off flown and settled),
    "complete" (mission flown) or None. ``takeoff_s`` includes the settle time."""
    if phase == Phase.TAKEOFF and takeoff_s is not None and phase_age_t_s >= takeoff_s:
        return "mission"
    if phase == Phase.MISSION and mission_age_t_s is not None and mission_age_t_s >= mission_s:
        return "complete"
    return None
