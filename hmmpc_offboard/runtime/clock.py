"""The runner's clocks: autopilot time for the flight, scaled wall time for the watchdogs.

Owns the two time bases and the fixed-rate tick grid:

- flight time is the autopilot's (telemetry ``time_boot_ms``): references, controller ``t``
  and the prestream / take-off / mission schedule follow it, so the runner works unchanged
  against a SITL running N x faster than real time;
- watchdog time is wall time multiplied by ``time_scale`` (the SITL's speed-up, 1 on a real
  vehicle), so timeouts that must fire when telemetry stops (link lost, telemetry stale,
  mode not confirmed) mean the same in autopilot seconds;
- `TickGrid`: the setpoint stream's fixed-rate grid on flight time. A tick is due when the
  newest telemetry reaches the next grid point (minus half a period: telemetry timestamps
  are millisecond-quantised and jitter); a gap of more than one period counts missed ticks
  and re-anchors the grid, never bursting to catch up.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

__all__ = ["RunnerClock", "TickGrid"]


class RunnerClock:
    def __init__(self, wall: Callable[[], float] = time.monotonic, time_scale: float = 1.0):
        if not (time_scale > 0 and math.isfinite(time_scale)):
            raise ValueError(f"time_scale = {time_scale!r}: must be > 0")
        self.wall = wall
        self.time_scale = time_scale
        self._t0 = wall()

    def watchdog_s(self) -> float:
        """Scaled wall seconds since the clock was made."""
        return (self.wall() - self._t0) * self.time_scale


class TickGrid:
    def __init__(self, rate_hz: float) -> None:
        if not 0 < rate_hz <= 1000:
            raise ValueError(f"rate_hz = {rate_hz!r}: allowed (0, 1000]")
        self.period_s = 1.0 / rate_hz
        self.reset()

    def reset(self) -> None:
        self.next_s: float | None = None
        self.last_s: float | None = None
        self.ticks = 0
        self.missed = 0
        self.max_interval_s = 0.0

    def due(self, t_s: float) -> bool:
        """True (and advance the grid) when a tick is due at flight time ``t_s``."""
        p = self.period_s
        if self.next_s is None:
            self.next_s = t_s + p
            self.last_s = t_s
            self.ticks += 1
            return True
        if t_s < self.next_s - 0.5 * p:
            return False
        late = t_s - self.next_s
        if late >= p * 0.999:
            self.missed += int(late / p + 1e-6)
            self.next_s = t_s + p
        else:
            self.next_s += p
        if self.last_s is not None:
            self.max_interval_s = max(self.max_interval_s, t_s - self.last_s)
        self.last_s = t_s
        self.ticks += 1
        return True
