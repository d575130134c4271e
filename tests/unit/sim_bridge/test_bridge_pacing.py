"""Real-time pacing of the bridge loop, on an injected wall clock (no real sleeping).

GIVEN the bridge paced at 1x (or Nx), WHEN it runs, THEN each telemetry stream leaves at its
nominal wall-clock spacing (ATTITUDE every 10 ms, not on the 4 ms step grid as 8 / 12 ms),
and after the process was not scheduled for a while the missed steps are worked off at a
bounded pace instead of being flushed back-to-back (PX4 SITL streams smoothly; a burst reads
as merged, i.e. missed, ticks to a 100 Hz client).
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.bridge import Bridge, BridgeConfig
from sim_bridge.clock import ScaledClock

ROOT = Path(__file__).resolve().parents[3]
X500 = ROOT / "configs/vehicles/x500.toml"
DT = 0.004


class FakeWall:
    """A wall clock that only moves when the code under test sleeps (plus stalls)."""

    def __init__(self) -> None:
        self.now = 1000.0
        self.stalls: dict[int, float] = {}  # pace call index -> extra wall seconds
        self.calls = 0

    def __call__(self) -> float:
        return self.now

    def sleep(self, d: float) -> None:
        self.now += max(d, 0.0)

    def event_wait(self, _ev: threading.Event, d: float) -> bool:
        self.sleep(d)
        return False


def clock_run(speed: float, n: int, stalls: dict[int, float]) -> tuple[np.ndarray, ScaledClock]:
    """Wall times at which ``n`` steps start, with ``stalls`` (step index -> seconds)."""
    w = FakeWall()
    clk = ScaledClock(speed, wall=w, sleep=w.sleep, event_wait=w.event_wait)
    clk.start()
    stop = threading.Event()
    starts = []
    for k in range(n):
        w.now += stalls.get(k, 0.0)  # the OS did not run us
        assert clk.pace(stop)
        starts.append(w.now)
        w.now += 0.0001  # the step's own work
        clk.advance(DT)
    return np.array(starts), clk


def test_on_schedule_each_step_starts_at_its_deadline():
    starts, clk = clock_run(1.0, 200, {})
    assert np.diff(starts) == pytest.approx(DT, abs=1e-9)
    assert clk.overruns == 0


@pytest.mark.parametrize("speed", [1.0, 4.0])
def test_after_a_stall_missed_steps_are_worked_off_at_half_spacing_not_in_a_burst(speed):
    stall = 0.040 / speed  # 10 steps' worth of wall time
    starts, clk = clock_run(speed, 300, {100: stall})
    gaps = np.diff(starts)
    nominal = DT / speed
    # No burst: never closer than half the nominal spacing (before: back-to-back, gap 0).
    assert gaps.min() >= 0.5 * nominal - 1e-9
    # ... and caught up: the simulated time is back on the wall's schedule, nothing lost.
    assert clk.overruns == 0
    late = starts - (starts[0] + np.arange(len(starts)) * nominal)
    assert late[-1] == pytest.approx(0.0, abs=1e-9)
    assert late[100 + 25 :].max() < 1e-9  # a 10-step lag is gone within ~2 x 10 steps


def test_a_long_stall_moves_the_anchor_instead_of_catching_up():
    starts, clk = clock_run(1.0, 120, {60: 1.0})
    assert clk.overruns == 1
    gaps = np.diff(starts)
    assert gaps[60:].min() >= DT - 1e-9  # no catch-up at all after re-anchoring


def test_catchup_rate_must_exceed_one():
    with pytest.raises(ValueError, match="catchup_rate"):
        ScaledClock(1.0, catchup_rate=1.0)


def paced_bridge_sends(
    speed: float, sim_s: float, stall: tuple[float, float] | None = None
) -> dict[int, np.ndarray]:
    """Run the real bridge loop on the fake wall; wall send times per message id.
    ``stall`` = (simulated time, wall seconds): one step at that time takes that long (a
    GC pause, a slow disk, the OS not running us)."""
    w = FakeWall()
    clk = ScaledClock(speed, wall=w, sleep=w.sleep, event_wait=w.event_wait)
    cfg = BridgeConfig(onboard_port=0, onboard_remote=("127.0.0.1", 9), gcs_port=None)
    bridge = Bridge(X500, config=cfg, clock=clk)
    bridge.open()
    if stall is not None:
        step, pending = bridge.core.step, [stall]

        def stalling_step() -> None:
            if pending and bridge.core.t_s >= pending[0][0]:
                w.now += pending.pop()[1]
            step()

        bridge.core.step = stalling_step  # type: ignore[method-assign]
    sent: dict[int, list[float]] = {}
    link = bridge.endpoint.links[0].link

    def send(data: bytes) -> None:
        mid = data[7] | (data[8] << 8) | (data[9] << 16)
        sent.setdefault(mid, []).append(w.now)
        if bridge.core.t_s >= sim_s:
            bridge._stop.set()

    link.send = send
    try:
        bridge._loop()
    finally:
        bridge._close()
    return {k: np.array(v) for k, v in sent.items()}


@pytest.mark.parametrize("speed", [1.0, 4.0])
def test_paced_streams_leave_at_their_nominal_wall_spacing(speed):
    sends = paced_bridge_sends(speed, 2.0)
    att = np.diff(sends[30])  # ATTITUDE, 100 Hz: 10 ms at 1x (was 8 / 12 ms on the grid)
    assert att == pytest.approx(0.010 / speed, abs=1e-6)
    lpos = np.diff(sends[32])  # LOCAL_POSITION_NED, 30 Hz
    assert lpos == pytest.approx((1 / 30) / speed, abs=1e-6)
    hb = np.diff(sends[0])
    assert hb == pytest.approx(1.0 / speed, abs=1e-6)


@pytest.mark.parametrize("speed", [1.0, 4.0])
@pytest.mark.parametrize("stall_s", [0.05, 0.15, 0.5, 2.0])
def test_a_stalled_loop_looks_dead_for_no_longer_than_the_stall(speed, stall_s):
    """GIVEN one step of the bridge's loop takes ``stall_s`` of wall time, THEN no stream
    is silent for longer than the stall plus its own period, it resumes without a burst,
    and within a second the stream is back at its nominal spacing (worked off at 2x the
    pace below ``max_lag_s``, re-anchored above it: simulated time stretches, it never jumps,
    so the autopilot's own timers see no gap)."""
    sends = paced_bridge_sends(speed, 4.0, stall=(1.0, stall_s))
    for mid, period_s in ((30, 0.010), (32, 1 / 30), (0, 1.0)):  # ATTITUDE, LOCAL_POS, HB
        gaps = np.diff(sends[mid])
        nominal = period_s / speed
        assert gaps.max() <= stall_s + nominal + 1e-6, (mid, gaps.max())
        # No burst (benchmarks/telemetry_jitter.py's definition: closer than a quarter of
        # nominal). Working a lag off at 2x, on the 4 ms step grid, brings a 100 Hz stream
        # down to 0.4 of nominal at worst (2 steps instead of 2.5).
        assert gaps.min() >= 0.25 * nominal - 1e-6, (mid, gaps.min())
    att = sends[30]
    i = int(np.argmax(np.diff(att)))
    after = np.diff(att[i + 1 :])
    settled = np.flatnonzero(np.abs(after - 0.010 / speed) > 1e-6)
    t_settle = 0.0 if settled.size == 0 else att[i + 1 + settled[-1] + 1] - att[i + 1]
    assert t_settle < 1.0, t_settle
