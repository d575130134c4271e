"""Who speaks on the link: one autopilot, one clock (pure; times are arguments).

Owns what the pymavlink backend records, from what arrives, about who is on the link:

- `SourcesHeard`: every (system, component) heard (`SourceSeen`, by its HEARTBEATs), which
  of them are autopilots (`is_autopilot`), and every other sender of setpoints or commands
  to our autopilot (`ForeignControl`: a second controller fighting ours).
- `ClockWatch`: the autopilot's clock (``time_boot_ms`` of its telemetry) against ours.
  A sample far below the clock's newest time that the following samples confirm is a
  **reboot** (or a clock reset: the autopilot forgot its state either way); one far above
  the time our own wall clock allows is a **forward jump**, re-anchored so the flight's
  schedule (tick grid, take-off, mission clock) never skips ahead; two clocks that keep
  alternating are **two autopilots** with one system id. It returns each sample's time on
  one continuous base (the original minus the re-anchoring shift) or None for a sample it
  holds back (one of the few that decide which of the above happened, or the other
  vehicle's).
- `HeartbeatRateWatch`: heartbeats of one (system, component) arriving faster than one
  autopilot sends them (1 Hz on PX4 and ArduPilot) after byte-identical duplicates are
  dropped: a second source with the same ids.

Time bases: ``t_s`` is autopilot time (s since its boot); ``wall_s`` is our monotonic wall
clock; ``time_scale`` is how many autopilot seconds pass per wall second in a SITL run
faster than real time (1 on a vehicle).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from hmmpc_offboard.mavlink.decode import Heartbeat

__all__ = [
    "CONTROL_MESSAGES",
    "MAV_AUTOPILOT_INVALID",
    "MAV_TYPE_GCS",
    "ClockEvent",
    "ClockWatch",
    "ForeignControl",
    "HeartbeatRateWatch",
    "SourceSeen",
    "SourcesHeard",
    "is_autopilot",
]

MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8

# Messages that command a vehicle: another sender of these to our autopilot is a second
# controller fighting ours.
CONTROL_MESSAGES = frozenset(
    {
        "SET_ATTITUDE_TARGET",
        "SET_POSITION_TARGET_LOCAL_NED",
        "SET_POSITION_TARGET_GLOBAL_INT",
        "SET_ACTUATOR_CONTROL_TARGET",
        "MANUAL_CONTROL",
    }
)


@dataclass(frozen=True)
class ClockEvent:
    """What the clock did. ``kind``: reboot | forward_jump | two_clocks; ``from_s`` /
    ``to_s``: the autopilot times either side (raw, as the autopilot sent them)."""

    kind: str
    from_s: float
    to_s: float

    def describe(self) -> str:
        if self.kind == "reboot":
            return (
                f"the autopilot's clock went back from {self.from_s:.2f} s to {self.to_s:.2f} s "
                "since boot: it rebooted (or its clock was reset)"
            )
        if self.kind == "forward_jump":
            return (
                f"the autopilot's clock jumped forward from {self.from_s:.2f} s to "
                f"{self.to_s:.2f} s: re-anchored (the flight's schedule keeps its own time)"
            )
        return (
            f"two autopilot clocks alternate on this link ({self.from_s:.2f} s and "
            f"{self.to_s:.2f} s since boot): two vehicles answer with one system id"
        )


@dataclass
class _Base:
    t_s: float  # newest autopilot time seen on this base
    wall_s: float  # when it arrived
    lead_s: float  # the most autopilot time has led our scaled wall clock on this base
    count: int = 1

    def predict(self, wall_s: float, time_scale: float) -> float:
        """The autopilot's time now, were the newest sample on time."""
        return max(self.t_s, wall_s * time_scale + self.lead_s)

    def take(self, t_s: float, wall_s: float, time_scale: float) -> None:
        if t_s >= self.t_s:
            self.t_s, self.wall_s = t_s, wall_s
        self.lead_s = max(self.lead_s, t_s - wall_s * time_scale)
        self.count += 1


class ClockWatch:
    """Checks each telemetry time against the autopilot's clock (see the module doc).

    Parameters
    ----------
    time_scale : autopilot seconds per wall second (the SITL's speed-up; 1 on a vehicle).
    jump_s : how far outside the expected time a sample must be to be another clock (more
        than reordering and jitter move a sample, less than any reboot: PX4 and ArduCopter
        take seconds to boot).
    confirm : samples of the other clock, in a row, that decide (a lone stray is dropped).
    quiet_s : autopilot seconds the first clock must have been silent before a lower one
        counts as its reboot (a reboot is seconds of silence; a second vehicle's burst
        between two samples of the first is not). A jump forward has no silence.
    """

    def __init__(
        self, time_scale: float = 1.0, jump_s: float = 1.0, confirm: int = 3, quiet_s: float = 0.3
    ) -> None:
        if not (time_scale > 0 and math.isfinite(time_scale)):
            raise ValueError(f"time_scale = {time_scale!r}: must be > 0")
        self.time_scale = time_scale
        self.jump_s = jump_s
        self.confirm = confirm
        self.quiet_s = quiet_s
        self.shift_s = 0.0  # subtracted from raw times: one continuous base
        self._main: _Base | None = None
        self._other: _Base | None = None
        self._main_since_other = 0  # samples of the main clock since the other appeared
        self.held_back = 0
        self.events: list[ClockEvent] = []
        self.two_clocks = False

    def _fits(self, base: _Base, t_s: float, wall_s: float) -> bool:
        # Below the newest: reordering and a slow autopilot (lockstep) are fine down to
        # jump_s. Above: a sample may not lead our clock by more than any sample of this
        # clock did, plus jump_s. A backlog drained at once (we were stopped, a queue
        # emptied) lags our clock, so it never looks like a jump, however long it spans.
        lead = t_s - wall_s * self.time_scale
        return base.t_s - self.jump_s <= t_s and lead <= base.lead_s + self.jump_s

    def _base(self, t_s: float, wall_s: float) -> _Base:
        return _Base(t_s, wall_s, t_s - wall_s * self.time_scale)

    @property
    def deciding(self) -> bool:
        """Samples of another clock are being held back until it is clear what they are."""
        return self._other is not None and not self.two_clocks

    def observe(self, t_s: float, wall_s: float) -> tuple[float | None, ClockEvent | None]:
        """One sample's raw autopilot time at wall time ``wall_s`` -> (its time on the
        continuous base, or None if held back; the event it completes, or None)."""
        if not math.isfinite(t_s):
            return t_s, None
        main = self._main
        if main is None:
            self._main = self._base(t_s, wall_s)
            return t_s - self.shift_s, None
        if self._fits(main, t_s, wall_s):
            main.take(t_s, wall_s, self.time_scale)
            if self._other is not None:
                self._main_since_other += 1
            return t_s - self.shift_s, None
        other = self._other
        if other is None or not self._fits(other, t_s, wall_s):
            self._other = self._base(t_s, wall_s)
            self._main_since_other = 0
            self.held_back += 1
            return None, None
        other.take(t_s, wall_s, self.time_scale)
        if other.count < self.confirm:
            self.held_back += 1
            return None, None
        if self._main_since_other > 0:
            # Both clocks keep talking: two vehicles. Keep following the first; the other's
            # samples stay held back (never fused).
            self.held_back += 1
            if self.two_clocks:
                return None, None
            self.two_clocks = True
            ev = ClockEvent("two_clocks", main.t_s, t_s)
            self.events.append(ev)
            return None, ev
        quiet = (wall_s - main.wall_s) * self.time_scale
        if t_s < main.t_s and quiet < self.quiet_s:
            self.held_back += 1  # not yet: the first clock may still be talking
            return None, None
        # The main clock went quiet and the other one carries on: a reboot (below) or a
        # jump (above). Either way the flight's own times continue where they were.
        kind = "reboot" if t_s < main.t_s else "forward_jump"
        ev = ClockEvent(kind, main.t_s, t_s)
        self.events.append(ev)
        expected = main.predict(wall_s, self.time_scale)
        self.shift_s += t_s - expected
        self._main, self._other = other, None
        return t_s - self.shift_s, ev


class HeartbeatRateWatch:
    """Heartbeats from one (system, component) faster than one autopilot sends them.

    Feed `observe` each heartbeat (duplicates of one frame already dropped). ``max_hz``:
    the most one source sends (PX4 and ArduPilot: 1 Hz), with room for a burst after a
    queue drains; ``window_s``: autopilot seconds averaged over.
    """

    def __init__(self, time_scale: float = 1.0, max_hz: float = 1.5, window_s: float = 6.0) -> None:
        self.time_scale = time_scale
        self.max_hz = max_hz
        self.window_s = window_s
        self._walls: deque[float] = deque()
        self.tripped = False

    def observe(self, wall_s: float) -> bool:
        """True once (the first time) the rate says two sources."""
        win = self.window_s / self.time_scale
        self._walls.append(wall_s)
        while self._walls and self._walls[0] < wall_s - win:
            self._walls.popleft()
        if self.tripped or self._walls[-1] - self._walls[0] < 0.75 * win:
            return False
        if len(self._walls) > self.max_hz * self.window_s:
            self.tripped = True
            return True
        return False

    def rate_hz(self) -> float:
        """Heartbeats per autopilot second over the window (NaN before two)."""
        if len(self._walls) < 2:
            return math.nan
        span = (self._walls[-1] - self._walls[0]) * self.time_scale
        return (len(self._walls) - 1) / span if span > 0 else math.nan


@dataclass
class SourceSeen:
    """A (system, component) heard on the link, autopilot or not."""

    sysid: int
    compid: int
    autopilot: int
    type: int
    heartbeats: int = 0
    first_wall: float = math.nan
    last_wall: float = math.nan

    def describe(self) -> str:
        kind = {12: "PX4", 3: "ArduPilot"}.get(self.autopilot, f"autopilot {self.autopilot}")
        return (
            f"system {self.sysid} ({kind}, component {self.compid}, {self.heartbeats} heartbeats)"
        )


@dataclass
class ForeignControl:
    """Setpoints or commands another system sends to our autopilot: a second controller."""

    sysid: int
    compid: int
    message: str
    count: int = 0
    last_wall: float = math.nan

    def describe(self) -> str:
        return (
            f"system {self.sysid} (component {self.compid}) sends {self.message} to our "
            f"autopilot ({self.count} seen)"
        )


def is_autopilot(hb: Heartbeat | SourceSeen) -> bool:
    """Whether a HEARTBEAT's sender is an autopilot: an autopilot stack (not INVALID), not
    a GCS, component 1."""
    return hb.autopilot != MAV_AUTOPILOT_INVALID and hb.type != MAV_TYPE_GCS and hb.compid == 1


class SourcesHeard:
    """Every sender heard on the link, by (system, component), and the foreign controllers.

    ``wall_s`` arguments: our monotonic wall clock, when the frame arrived.
    """

    def __init__(self) -> None:
        self.sources: dict[tuple[int, int], SourceSeen] = {}
        self.foreign_control: dict[tuple[int, int, str], ForeignControl] = {}

    def heartbeat(self, hb: Heartbeat, wall_s: float) -> None:
        """A HEARTBEAT from anyone."""
        key = (hb.sysid, hb.compid)
        seen = self.sources.get(key)
        if seen is None:
            seen = self.sources[key] = SourceSeen(hb.sysid, hb.compid, hb.autopilot, hb.type)
            seen.first_wall = wall_s
        seen.heartbeats += 1
        seen.last_wall = wall_s

    def control(self, sysid: int, compid: int, message: str, wall_s: float) -> None:
        """A ``message`` (one of `CONTROL_MESSAGES`) another sender addressed to our
        autopilot."""
        key = (sysid, compid, message)
        fc = self.foreign_control.get(key)
        if fc is None:
            fc = self.foreign_control[key] = ForeignControl(sysid, compid, message)
        fc.count += 1
        fc.last_wall = wall_s

    def autopilots(self) -> list[SourceSeen]:
        """Every autopilot heard (`is_autopilot`), oldest first."""
        return [s for s in self.sources.values() if is_autopilot(s)]
