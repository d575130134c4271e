"""Simulation time and pacing for the bridge loop.

Owns the single source of simulated time (`Clock.t_s`, seconds since bridge boot) and how
that time relates to the wall clock:

- `ScaledClock(speed=1.0)`: real time; ``speed=N`` runs N x faster than real time
  (``speed=math.inf``: as fast as the CPU allows). All timestamps, timeouts and failsafe
  timers are in simulated time, so a 1.0 s COM_OF_LOSS_T lasts 0.1 s of wall time at 10x.
- `LockstepClock`: simulated time advances only when the owner grants it (`grant`), the way
  PX4's lockstep waits for the simulator. Tests use it to make socket tests deterministic:
  send, then ``bridge.advance(0.5)``, then read.

The loop calls `advance(dt)` after each fixed step and `pace()` before the next one.
Wall time comes from `time.monotonic` (injectable for tests).

Real-time pacing (`ScaledClock`) is per control step against a monotonic deadline: each step
waits until the wall time at which its simulated time is due, so telemetry leaves at its
nominal wall-clock spacing (10 ms for a 100 Hz stream at 1x, 10/N ms at Nx), the way PX4
SITL streams it, and the simulation is never more than one step ahead of the wall. After a
late wake-up (the OS did not schedule us) the missed steps are not run back-to-back and
flushed as one burst -- a client at 100 Hz would read that as merged, i.e. missed, ticks --
but caught up at ``catchup_rate`` x the nominal pace (steps at least half a period apart by
default); a stall longer than ``max_lag_s`` moves the anchor instead (time stretches, it
never jumps).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

__all__ = ["Clock", "LockstepClock", "ScaledClock"]


class Clock:
    """Base class: holds simulated time; subclasses decide how `pace` blocks."""

    def __init__(self) -> None:
        self.t_s = 0.0

    def now_s(self) -> float:
        """Simulated seconds since boot."""
        return self.t_s

    def advance(self, dt_s: float) -> float:
        """Move simulated time forward by one fixed step; returns the new time."""
        self.t_s += dt_s
        return self.t_s

    def start(self) -> None:
        """Anchor the clock to the wall at the current simulated time."""

    def pace(self, stop: threading.Event) -> bool:
        """Block until the next step may run. Returns False when ``stop`` is set."""
        return not stop.is_set()

    def release(self) -> None:
        """Wake a blocked `pace` (used on shutdown)."""

    def wait_until(self, t_s: float) -> None:
        """Block until simulated time ``t_s`` is due on the wall (no-op unless paced).

        The endpoint calls it per message inside a step, so each stream leaves at its own
        due time rather than on the control-step grid."""


class ScaledClock(Clock):
    """Simulated time runs ``speed`` times faster than the wall clock.

    `pace` sleeps until the current simulated time is due on the wall (never more than
    ``min_sleep_s`` early: a shorter sleep costs more in timer slack, ~50 us on Linux, than
    it gains, and would cap the speed-up near 20x). Behind schedule, consecutive steps
    still keep at least 1 / ``catchup_rate`` of their nominal wall spacing, so the lag is
    worked off smoothly instead of in a burst. Behind by more than ``max_lag_s`` of wall
    time, the anchor is moved instead: time stretches, it never jumps. `overruns` counts
    those events so benchmarks can report them.
    """

    def __init__(
        self,
        speed: float = 1.0,
        *,
        catchup_rate: float = 2.0,
        max_lag_s: float = 0.2,
        min_sleep_s: float = 2e-4,
        wall: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        event_wait: Callable[[threading.Event, float], object] | None = None,
    ) -> None:
        super().__init__()
        if not speed > 0.0:
            raise ValueError(f"speed = {speed!r}: must be > 0 (math.inf = as fast as possible)")
        if not catchup_rate > 1.0:
            raise ValueError(f"catchup_rate = {catchup_rate!r}: must be > 1")
        self.speed = float(speed)
        self.catchup_rate = float(catchup_rate)
        self.max_lag_s = max_lag_s
        self.min_sleep_s = min_sleep_s
        self._wall = wall
        self._sleep = sleep
        # Long waits go through the stop event so stop() interrupts them (injectable too).
        self._event_wait = event_wait or threading.Event.wait
        self._wall0 = 0.0
        self._t0 = 0.0
        self._prev_t = 0.0
        self._prev_wall = -math.inf
        self.overruns = 0

    def start(self) -> None:
        self._wall0 = self._wall()
        self._t0 = self.t_s
        self._prev_t = self.t_s
        self._prev_wall = -math.inf

    def wall_target(self) -> float:
        """Wall time at which the current simulated time is due."""
        if math.isinf(self.speed):
            return -math.inf
        return self._wall0 + (self.t_s - self._t0) / self.speed

    def pace(self, stop: threading.Event) -> bool:
        if stop.is_set():
            return False
        if math.isinf(self.speed):
            return True
        now = self._wall()
        target = self.wall_target()
        if now - target > self.max_lag_s:
            # Re-anchor: working off a long stall would keep the stream compressed for as
            # long again (and starve the sockets if it were run back-to-back).
            self.overruns += 1
            self._wall0 = now
            self._t0 = self.t_s
            target = now
        # Behind schedule: no closer than 1/catchup_rate of the nominal step spacing.
        step_wall = (self.t_s - self._prev_t) / self.speed
        target = max(target, self._prev_wall + step_wall / self.catchup_rate)
        delay = target - now
        if delay >= self.min_sleep_s:
            # Event.wait rather than sleep so stop() interrupts long waits at low speed.
            if delay > 0.002:
                self._event_wait(stop, delay)
            else:
                self._sleep(delay)
            now = self._wall()
        self._prev_t = self.t_s
        self._prev_wall = now
        return not stop.is_set()

    def wait_until(self, t_s: float) -> None:
        if math.isinf(self.speed):
            return
        delay = self._wall0 + (t_s - self._t0) / self.speed - self._wall()
        if delay >= self.min_sleep_s:
            # At most one control step (4 ms at 1x): a plain sleep.
            self._sleep(delay)


class LockstepClock(Clock):
    """Simulated time advances only by the amounts granted with `grant`.

    `pace` blocks until budget is available; `wait_consumed` blocks the granting thread
    until the loop has used it up, so ``grant(x); wait_consumed()`` is "run x seconds".
    """

    def __init__(self) -> None:
        super().__init__()
        self._cond = threading.Condition()
        self._budget_until = 0.0
        self._released = False

    def grant(self, dt_s: float) -> float:
        """Allow the loop to run ``dt_s`` more simulated seconds; returns the target time."""
        with self._cond:
            self._budget_until = max(self._budget_until, self.t_s) + dt_s
            self._cond.notify_all()
            return self._budget_until

    def advance(self, dt_s: float) -> float:
        with self._cond:
            self.t_s += dt_s
            self._cond.notify_all()
            return self.t_s

    def pace(self, stop: threading.Event) -> bool:
        with self._cond:
            # A half-step tolerance absorbs float round-off in the accumulated budget.
            while (
                not stop.is_set() and not self._released and self.t_s >= self._budget_until - 1e-9
            ):
                self._cond.wait(0.05)
            return not (stop.is_set() or self._released)

    def wait_consumed(self, timeout_s: float | None = None) -> bool:
        """Block until the granted budget has been simulated. False on timeout."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._cond:
            while self.t_s < self._budget_until - 1e-9 and not self._released:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0.0:
                    return False
                self._cond.wait(0.05 if remaining is None else min(remaining, 0.05))
            return True

    def release(self) -> None:
        with self._cond:
            self._released = True
            self._cond.notify_all()
