"""`ClockWatch` and `HeartbeatRateWatch`: reboots, clock jumps and a second vehicle told
apart from reordering, jitter, our own stalls and duplicated frames."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from hmmpc_offboard.mavlink.sources import ClockWatch, HeartbeatRateWatch


def feed(watch: ClockWatch, samples):
    out = [watch.observe(t, w) for t, w in samples]
    return [t for t, _ in out], [e for _, e in out if e is not None]


def stream(t0: float, wall0: float, n: int, dt: float = 0.01):
    return [(t0 + k * dt, wall0 + k * dt) for k in range(n)]


def test_a_clock_that_restarts_near_zero_is_a_reboot_and_times_stay_continuous():
    w = ClockWatch()
    before = stream(100.0, 0.0, 100)
    after = stream(0.5, 3.0, 50)  # 2 s of boot silence, then a clock from 0.5 s
    times, events = feed(w, before + after)
    assert [e.kind for e in events] == ["reboot"]
    assert events[0].from_s == pytest.approx(100.99) and events[0].to_s == pytest.approx(0.52)
    kept = [t for t in times if t is not None]
    assert all(b >= a for a, b in itertools.pairwise(kept))  # never goes back
    assert times[100:102] == [None, None]  # two held back, the third decides
    # The gap is bridged at our wall clock's pace: 100.99 s at wall 0.99, then 2.5 s on.
    assert kept[-1] == pytest.approx(100.99 + (3.49 - 0.99), abs=1e-6)


def test_a_forward_jump_is_re_anchored_so_the_schedule_never_skips_ahead():
    w = ClockWatch()
    times, events = feed(w, stream(50.0, 0.0, 100) + stream(50.0 + 10800.0 + 1.0, 1.0, 100))
    assert [e.kind for e in events] == ["forward_jump"]
    kept = [t for t in times if t is not None]
    assert max(np.diff(kept)) < 0.05 and kept[-1] < 52.5


def test_two_clocks_that_keep_alternating_are_two_vehicles_and_only_the_first_is_followed():
    w = ClockWatch()
    a = stream(40.0, 0.0, 200)
    b = stream(7.0, 0.005, 200)
    mixed = [x for pair in zip(a, b, strict=True) for x in pair]
    times, events = feed(w, mixed)
    assert [e.kind for e in events] == ["two_clocks"] and w.two_clocks
    assert all(t is None for t in times[1::2][3:])  # the second vehicle's never pass
    assert all(t is not None and t >= 40.0 for t in times[0::2])


def test_reordering_jitter_and_our_own_stall_are_no_clock_event():
    rng = np.random.default_rng(3)
    w = ClockWatch()
    samples = stream(10.0, 0.0, 300)
    # 100 +- 30 ms one-way delay: arrival order shuffles within ~0.1 s.
    arrivals = sorted(
        ((t, wall + 0.1 + 0.03 * rng.standard_normal()) for t, wall in samples),
        key=lambda x: x[1],
    )
    # Then we are stopped for 3 s (SIGSTOP): the backlog arrives at once.
    stalled = [(13.0 + 0.01 * k, 6.2) for k in range(300)]
    times, events = feed(w, arrivals + stalled)
    assert events == [] and all(t is not None for t in times)


def test_a_slower_autopilot_clock_lockstep_is_no_event():
    w = ClockWatch(time_scale=4.0)
    times, events = feed(w, [(k * 0.001, k * 0.01) for k in range(500)])  # 0.1x the speed
    assert events == [] and None not in times


def test_heartbeats_at_twice_one_autopilots_rate_trip_once():
    w = HeartbeatRateWatch()
    walls = sorted([k * 1.0 for k in range(12)] + [k * 1.0 + 0.4 for k in range(12)])
    trips = [w.observe(x) for x in walls]
    assert sum(trips) == 1 and trips.index(True) < 16
    assert w.rate_hz() == pytest.approx(2.0, rel=0.15)


def test_one_autopilot_with_jitter_and_a_drained_queue_does_not_trip():
    rng = np.random.default_rng(1)
    w = HeartbeatRateWatch(time_scale=2.0)  # a SITL at 2x: 2 heartbeats per wall second
    walls = list(np.cumsum(0.5 + 0.05 * rng.standard_normal(60)))
    walls += [walls[-1] + 1.5] * 3  # three queued in a 1.5 s stall arrive together
    assert not any(w.observe(float(x)) for x in walls)


def test_a_burst_of_a_second_lower_clock_is_not_taken_for_a_reboot():
    # Two bridges on one link: the second one's packets can come three in a row between
    # two of the first's. Before: "rebooted" before take-off instead of two vehicles.
    w = ClockWatch()
    first = stream(30.0, 0.0, 50)
    burst = [(5.0 + 0.01 * k, 0.5 + 0.001 * k) for k in range(4)]
    again = stream(30.5, 0.505, 10)
    later = [(5.1, 0.6)]
    _, events = feed(w, first + burst + again + later)
    assert [e.kind for e in events] == ["two_clocks"]


def test_a_backlog_drained_at_once_after_our_stall_is_no_jump_even_with_a_gap():
    # Seen on the ArduCopter profile after a 3 s SIGSTOP of hmmpc: the queued samples came
    # at one wall instant with a 1.4 s hole in them (the socket buffer dropped some), and
    # the hole read as a 2.4 s forward jump (re-anchored: the schedule lost 2.4 s).
    w = ClockWatch()
    before = stream(28.0 - 1.0, 0.0, 101)  # up to 28.0 s at wall 1.0
    backlog = [(28.0 + 0.01 * k, 4.0) for k in range(30)] + [
        (29.7 + 0.01 * k, 4.0) for k in range(130)
    ]
    live = stream(31.0, 4.01, 50)
    times, events = feed(w, before + backlog + live)
    assert events == [] and None not in times
    assert w.shift_s == 0.0
