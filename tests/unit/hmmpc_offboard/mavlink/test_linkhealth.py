"""Link accounting (issue 23, rule 4): frame sizes, the budget, TIMESYNC, rates, loss, age,
and the verdict."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as ml

from hmmpc_offboard.mavlink.linkhealth import (
    LinkBudget,
    LinkThresholds,
    RateMeter,
    SequenceLoss,
    StreamPlan,
    TelemetryAge,
    TimesyncEstimator,
    capacity_from_baud,
    degraded_plan,
    frame_bytes,
    link_verdict,
    message_name,
    payload_bytes,
    telemetry_age_s,
)

MS = 1_000_000  # ns
S = 1_000_000_000  # ns

# -- frames ----------------------------------------------------------------------------------

# Hand-computed payloads (common.xml field sizes, extensions included):
#   ATTITUDE_QUATERNION: time_boot_ms u32 4 + q1..q4 4 x f32 16 + 3 rates 12
#                        + repr_offset_q f32[4] 16 (extension)              = 48
#   LOCAL_POSITION_NED:  time_boot_ms 4 + x y z vx vy vz 6 x 4              = 28
#   HIGHRES_IMU:         time_usec u64 8 + 13 x f32 52 + fields_updated u16 2
#                        + id u8 1 (extension)                              = 63
#   SET_ATTITUDE_TARGET: time_boot_ms 4 + target sys/comp 2 + type_mask 1 + q 16
#                        + 3 rates 12 + thrust 4                            = 39
#                        (pymavlink 2.4.50 has no thrust_body extension)
# Frame: 10 header + payload + 2 CRC (+ 13 signature).
HAND = {
    "ATTITUDE_QUATERNION": (31, 48),
    "LOCAL_POSITION_NED": (32, 28),
    "HIGHRES_IMU": (105, 63),
    "SET_ATTITUDE_TARGET": (82, 39),
    "HEARTBEAT": (0, 9),
    "TIMESYNC": (111, 16),
}


@pytest.mark.parametrize("name", sorted(HAND))
def test_frame_sizes_match_hand_computed(name):
    msg_id, payload = HAND[name]
    assert payload_bytes(name) == payload
    assert frame_bytes(name) == 10 + payload + 2
    assert frame_bytes(msg_id) == frame_bytes(name.lower()) == 12 + payload
    assert frame_bytes(name, signed=True) == 12 + payload + 13
    assert message_name(msg_id) == name


def _packed_len(msg) -> int:
    mav = ml.MAVLink(None, srcSystem=1, srcComponent=1)
    return len(msg.pack(mav))


def test_frame_bytes_is_the_untrimmed_worst_case_of_pack():
    # A last byte that is not zero: nothing to trim, the full frame.
    aq = ml.MAVLink_attitude_quaternion_message(1, 1.0, 0, 0, 0, 0, 0, 0, [0, 0, 0, 1.0])
    assert _packed_len(aq) == frame_bytes("ATTITUDE_QUATERNION") == 60
    imu = ml.MAVLink_highres_imu_message(1, *([0.0] * 13), 0, 1)
    assert _packed_len(imu) == frame_bytes("HIGHRES_IMU") == 75
    sat = ml.MAVLink_set_attitude_target_message(1, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5)
    assert _packed_len(sat) == frame_bytes("SET_ATTITUDE_TARGET") == 51
    lpn = ml.MAVLink_local_position_ned_message(1, 0, 0, 0, 0, 0, -0.5)
    assert _packed_len(lpn) == frame_bytes("LOCAL_POSITION_NED") == 40
    # MAVLink 2 trims trailing zeros: a zero-filled message is shorter on the wire
    zero = ml.MAVLink_attitude_quaternion_message(1, 1.0, 0, 0, 0, 0, 0, 0, [0, 0, 0, 0])
    assert _packed_len(zero) < frame_bytes("ATTITUDE_QUATERNION")
    assert frame_bytes(aq) == 60  # a pymavlink message object works too
    with pytest.raises(KeyError):
        frame_bytes("NO_SUCH_MESSAGE")


# -- the budget ------------------------------------------------------------------------------


def test_default_streams_do_not_fit_57600_baud_and_a_degraded_set_does():
    cap = capacity_from_baud(57600)
    assert cap == 5760.0
    default = StreamPlan(rate_hz=100.0, position_rate_hz=50.0)  # the runner's set-up
    b = LinkBudget.for_plan(default, cap)
    # 60*100 + 40*50 + 75*50 + 14*5 + 55*2 + 21*1 + 28*1 (TIMESYNC replies)
    assert b.downlink_bytes_s == pytest.approx(11979.0)
    assert b.uplink_bytes_s == pytest.approx(51 * 100 + 21 + 28)
    assert not b.fits
    assert "does not fit" in b.reason() and "5760 B/s" in b.reason()
    # the radio advice in docs/flying.md (attitude at 20 Hz) still leaves 50 + 50 Hz down: 125 %
    readme = StreamPlan(rate_hz=20.0, position_rate_hz=50.0, output="attitude")
    assert not LinkBudget.for_plan(readme, cap).fits
    d = degraded_plan(default, cap)
    assert d is not None and d.budget.fits
    assert d.plan.output == "attitude"
    assert 20.0 <= d.plan.rate_hz <= 25.0
    assert d.plan.position_rate_hz == 10.0 and d.plan.imu_rate_hz == 0.0
    assert d.budget.downlink_bytes_s <= 0.7 * cap and d.budget.uplink_bytes_s <= 0.7 * cap
    assert "degraded to attitude output at 25 Hz, position 10 Hz, no HIGHRES_IMU" in d.reason
    # and a fast serial line carries the default
    assert LinkBudget.for_plan(default, capacity_from_baud(921600)).fits


def test_budget_signing_half_duplex_extras_and_no_plan():
    cap = 5760.0
    p = StreamPlan(rate_hz=25.0, position_rate_hz=10.0, imu_rate_hz=0.0, output="attitude")
    plain = LinkBudget.for_plan(p, cap)
    signed = LinkBudget.for_plan(p, cap, signed=True)
    n_down = sum(p.downlink_hz().values())
    assert signed.downlink_bytes_s - plain.downlink_bytes_s == pytest.approx(13 * n_down)
    half = LinkBudget.for_plan(p, cap, duplex="half")
    d, u = half.utilisation()
    assert d == u == pytest.approx((plain.downlink_bytes_s + plain.uplink_bytes_s) / cap)
    assert "half duplex" in half.reason()
    # PX4's own TIMESYNC requests at 10 Hz count on the downlink
    px4 = StreamPlan(25.0, 10.0, imu_rate_hz=0.0, extra_downlink_hz={"TIMESYNC": 10.0})
    assert px4.downlink_hz()["TIMESYNC"] == 11.0
    assert LinkBudget.for_plan(px4, cap).downlink_bytes_s == pytest.approx(
        plain.downlink_bytes_s + 10 * 28
    )
    assert degraded_plan(StreamPlan(100.0, 50.0), 300.0) is None  # nothing fits
    assert LinkBudget.for_plan(p, cap).queue_delay_s(2048) == pytest.approx(2048 / 5760)
    with pytest.raises(ValueError):
        LinkBudget({}, {}, 0.0)


# -- TIMESYNC --------------------------------------------------------------------------------


def _exchanges(n, offset_ns, rng, *, base_ms=20.0, jitter_ms=15.0, t0_ns=10 * S, dt_ns=100 * MS):
    """Synthetic exchanges: one-way delays = base + exponential jitter, each way."""
    out = []
    for k in range(n):
        send = t0_ns + k * dt_ns
        up = round((base_ms + rng.exponential(jitter_ms)) * MS)
        down = round((base_ms + rng.exponential(jitter_ms)) * MS)
        out.append((send, send + up + offset_ns, send + up + down))
    return out


def test_timesync_rtt_and_offset_from_jittery_exchanges():
    rng = np.random.default_rng(7)
    offset = 1234 * S + 567_891_234  # autopilot booted long before our clock's zero
    ex = _exchanges(64, offset, rng)
    ts = TimesyncEstimator(window=64)
    statuses = [ts.add_exchange(*e).status for e in ex]
    assert statuses[0] == "first" and set(statuses[1:]) == {"ok"}
    rtts = np.array([r - s for s, _, r in ex]) * 1e-9
    assert ts.rtt_median_s == pytest.approx(float(np.median(rtts)))
    assert ts.rtt_p90_s == pytest.approx(float(np.percentile(rtts, 90)))
    assert ts.rtt_min_s == pytest.approx(float(rtts.min()))
    # The min-RTT samples bound the offset by half their round trip: a few ms, not the
    # tens of ms a plain mean of all samples could be off by.
    assert abs(ts.offset_ns - offset) < 0.5 * ts.rtt_min_s * S + 2 * MS
    assert abs(ts.offset_ns - offset) < 8 * MS
    assert ts.autopilot_now_ns(20 * S) == 20 * S + ts.offset_ns
    assert ts.jumps == 0


def test_timesync_asymmetric_delay_offset_error_is_bounded_by_half_the_rtt():
    ts = TimesyncEstimator()
    offset = 5 * S
    for k in range(20):  # a queued downlink: 5 ms up, 300 ms down
        send = k * 100 * MS
        ts.add_exchange(send, send + 5 * MS + offset, send + 305 * MS)
    err = ts.offset_ns - offset
    assert abs(err) <= 0.5 * 305 * MS  # (300 - 5) / 2 = 147.5 ms: the most it can be
    assert err == pytest.approx(-147.5 * MS)
    assert ts.rtt_median_s == pytest.approx(0.305)


def test_timesync_wire_api_requests_replies_and_the_autopilots_own_requests():
    ts = TimesyncEstimator(max_wait_ns=2 * S)
    offset = 42 * S
    t1 = ts.request(1 * S)
    t2 = ts.request(1 * S)  # same instant: still a distinct ts1
    assert t2 == t1 + 1 and ts.outstanding == 2
    # the autopilot's own request (tc1 = 0): never a reply
    assert ts.on_timesync(0, 777, 1 * S + 5 * MS) is None
    assert ts.requests_seen == 1
    assert TimesyncEstimator.answer(777, 1 * S + 6 * MS) == (1 * S + 6 * MS, 777)
    r = ts.on_timesync(1 * S + 20 * MS + offset, t1, 1 * S + 40 * MS)
    assert r is not None and r.status == "first"
    assert r.rtt_s == pytest.approx(0.04)
    assert r.offset_ns == offset
    # a duplicate of that reply, and a reply to someone else's request: ignored
    assert ts.on_timesync(1 * S + 20 * MS + offset, t1, 1 * S + 41 * MS) is None
    assert ts.on_timesync(123 + offset, 999_999, 1 * S + 42 * MS) is None
    assert ts.unmatched == 2
    # t2 is never answered: it times out
    ts.request(5 * S)
    assert ts.timeouts == 1 and ts.outstanding == 1


def test_timesync_detects_an_offset_jump_and_ignores_a_lone_outlier():
    rng = np.random.default_rng(3)
    offset = 600 * S  # autopilot up for 10 min
    ts = TimesyncEstimator(window=32)
    for e in _exchanges(40, offset, rng):
        ts.add_exchange(*e)
    before = ts.offset_ns
    # one reply 0.5 s off (a stray answer): pending, then dropped by the next good one
    s0 = 20 * S
    assert ts.add_exchange(s0, s0 + 20 * MS + offset + S // 2, s0 + 40 * MS).status == "pending"
    s1 = s0 + 100 * MS
    assert ts.add_exchange(s1, s1 + 20 * MS + offset, s1 + 40 * MS).status == "ok"
    assert ts.outliers == 1 and ts.jumps == 0
    assert abs(ts.offset_ns - before) < 5 * MS
    # the autopilot reboots at our 30 s: its clock restarts from 0
    rebooted = -30 * S
    res = [ts.add_exchange(*e).status for e in _exchanges(5, rebooted, rng, t0_ns=30 * S)]
    assert res[:2] == ["pending", "jump"] and set(res[2:]) == {"ok"}
    assert ts.jumps == 1
    assert ts.last_jump is not None
    assert ts.last_jump.step_ns == pytest.approx(rebooted - offset, abs=50 * MS)
    assert abs(ts.offset_ns - rebooted) < 50 * MS
    assert ts.samples == 5  # the window restarted


def test_timesync_heavy_jitter_is_not_a_jump():
    rng = np.random.default_rng(11)
    ts = TimesyncEstimator()
    for e in _exchanges(500, 77 * S, rng, base_ms=5.0, jitter_ms=80.0):
        ts.add_exchange(*e)
    assert ts.jumps == 0 and ts.outliers == 0


def test_telemetry_age_through_the_offset():
    ts = TimesyncEstimator()
    offset = 100 * S  # autopilot time = ours + 100 s
    ts.add_exchange(10 * S, 10 * S + 2 * MS + offset, 10 * S + 4 * MS)
    age = TelemetryAge(ts)
    # received at our 11 s = autopilot 111 s; stamped 110.64 s: 0.36 s old (queueing)
    a = age.observe("ATTITUDE_QUATERNION", 110_640, 11 * S)
    assert a == pytest.approx(0.36, abs=2e-3)
    assert age.last_s["ATTITUDE_QUATERNION"] == a
    assert age.max_s["ATTITUDE_QUATERNION"] == a
    assert age.observe(31, 110_990, 11 * S) == pytest.approx(0.01, abs=2e-3)
    assert age.max_s["ATTITUDE_QUATERNION"] == a  # the max holds
    assert math.isnan(telemetry_age_s(None, 1000, 5 * S))
    assert math.isnan(TelemetryAge(TimesyncEstimator()).age_s(1000, 5 * S))


# -- sequence numbers and rates ----------------------------------------------------------------


def test_sequence_loss_wraparound():
    sl = SequenceLoss()
    for i, s in enumerate([*range(250, 256), *range(0, 6)]):
        sl.add(s, i * 0.01)
    assert (sl.received, sl.lost, sl.duplicates) == (12, 0, 0)
    sl = SequenceLoss()
    for i, s in enumerate([252, 253, 255, 0, 2, 3]):  # 254 and 1 missing, across the wrap
        sl.add(s, i * 0.01)
    assert sl.lost == 2 and sl.loss_fraction == pytest.approx(2 / 8)


def test_sequence_duplicates_and_reordering_are_not_loss():
    sl = SequenceLoss()
    for i, s in enumerate([1, 2, 2, 4, 3, 5, 5, 3, 6]):
        sl.add(s, i * 0.01)
    assert sl.lost == 0
    assert sl.reordered == 1  # 3 after 4
    assert sl.duplicates == 3  # 2, 5, and the second 3
    assert sl.received == 6


def test_sequence_loss_counts_exactly_with_loss_duplicates_and_reordering():
    rng = np.random.default_rng(5)
    n = 3000
    seqs = np.arange(n) % 256
    keep = rng.random(n) > 0.05  # 5 % lost
    frames = [int(s) for s, k in zip(seqs, keep, strict=True) if k]
    out: list[int] = []
    for s in frames:  # 20 % duplicated
        out.append(s)
        if rng.random() < 0.2:
            out.append(s)
    for i in range(0, len(out) - 1):  # adjacent swaps: reordering by one
        if rng.random() < 0.1:
            out[i], out[i + 1] = out[i + 1], out[i]
    sl = SequenceLoss()
    for i, s in enumerate(out):
        sl.add(s, i * 0.001)
    # the last frame might have been lost: count only up to the last one sent that was kept
    last_kept = int(np.nonzero(keep)[0][-1])
    expected_lost = int((~keep[: last_kept + 1]).sum())
    assert sl.lost == expected_lost
    assert sl.received == int(keep.sum())
    assert sl.loss_fraction == pytest.approx(expected_lost / (last_kept + 1))


def test_sequence_resyncs_after_an_outage_instead_of_guessing():
    sl = SequenceLoss(resync_s=1.0)
    sl.add(10, 0.0)
    sl.add(11, 0.01)
    sl.add(200, 5.0)  # 5 s later: the 8-bit counter cannot say how many went by
    assert sl.lost == 0 and sl.resyncs == 1
    sl.add(202, 5.01)
    assert sl.lost == 1


def test_rate_meter_rates_bytes_fractions_and_windowed_loss():
    rm = RateMeter(window_s=2.0)
    src = (1, 1)
    seq = 0
    for k in range(150):  # 3 s of ATTITUDE_QUATERNION at 50 Hz, LOCAL_POSITION_NED at 10 Hz
        t = k * 0.02
        if not (k < 50 and k % 10 == 5):  # 10 % lost during the first second only
            rm.add("ATTITUDE_QUATERNION", t, seq=seq, src=src)
        seq = (seq + 1) % 256
        if k % 5 == 0:
            rm.add(32, t, 40, seq=seq, src=src)
            seq = (seq + 1) % 256
    now = 149 * 0.02
    assert rm.rate_hz("ATTITUDE_QUATERNION", now) == pytest.approx(50.0, rel=0.03)
    assert rm.rate_hz("LOCAL_POSITION_NED", now) == pytest.approx(10.0, rel=0.06)
    assert rm.bytes_per_s(31, now) == pytest.approx(50 * 60, rel=0.03)
    assert rm.bytes_per_s(None, now) == pytest.approx(50 * 60 + 10 * 40, rel=0.04)
    fr = rm.rate_fractions({"ATTITUDE_QUATERNION": 100.0, 32: 50.0}, now)
    assert fr["ATTITUDE_QUATERNION"] == pytest.approx(0.5, rel=0.03)
    assert fr["LOCAL_POSITION_NED"] == pytest.approx(0.2, rel=0.06)
    assert rm.loss_fraction(src) == pytest.approx(5 / 180, rel=1e-9)  # since the start
    assert rm.loss_fraction(src, now) == 0.0  # the last 2 s were clean
    assert rm.loss_fraction(None, now) == 0.0
    assert rm.sources() == [src] and rm.messages() == [
        "ATTITUDE_QUATERNION",
        "LOCAL_POSITION_NED",
    ]
    # a stream that stopped decays to 0 once its frames leave the window
    assert rm.rate_hz("ATTITUDE_QUATERNION", now + 2.5) == 0.0


def test_rate_meter_two_sources_keep_their_own_counters():
    rm = RateMeter()
    for k in range(100):
        rm.add("HEARTBEAT", k * 0.01, seq=k % 256, src=(1, 1))
        rm.add("HEARTBEAT", k * 0.01, seq=(k + 100) % 256, src=(1, 191))
    assert rm.loss_fraction() == 0.0
    assert rm.sequence((1, 1)).received == 100


# -- the verdict -----------------------------------------------------------------------------


def test_verdict_ok_degrade_refuse():
    th = LinkThresholds(max_rtt_s=0.25, max_loss_fraction=0.1, min_rate_fraction=0.8)
    ok = link_verdict(
        th,
        rtt_s=0.02,
        loss_fraction=0.01,
        rate_fractions={"ATTITUDE_QUATERNION": 0.98, "LOCAL_POSITION_NED": 1.0},
        budget_fits=True,
    )
    assert ok.outcome == "ok" and "round trip 20 ms" in ok.reason
    # the 57600 radio: streams arrive at half rate and the queue makes the round trip slow
    slow = {
        "rtt_s": 0.36,
        "loss_fraction": 0.02,
        "rate_fractions": {"ATTITUDE_QUATERNION": 0.48, "HIGHRES_IMU": 0.5},
        "budget_fits": False,
    }
    d = link_verdict(th, **slow, can_degrade=True)
    assert d.outcome == "degrade"
    assert "ATTITUDE_QUATERNION 48 %" in d.reason and "360 ms" in d.reason
    assert "\n" not in d.reason
    r = link_verdict(th, **slow, can_degrade=False)  # already degraded, or no plan fits
    assert r.outcome == "refuse" and "no lower-rate plan" in r.reason
    # a slow link with all the bandwidth it needs: lower rates would not help
    lat = link_verdict(
        th,
        rtt_s=0.6,
        loss_fraction=0.0,
        rate_fractions={"ATTITUDE_QUATERNION": 1.0},
        can_degrade=True,
    )
    assert lat.outcome == "refuse" and "round trip 600 ms > 250 ms" in lat.reason
    lossy = link_verdict(
        th,
        rtt_s=0.03,
        loss_fraction=0.25,
        rate_fractions={"ATTITUDE_QUATERNION": 0.75},
        can_degrade=True,
    )
    assert lossy.outcome == "refuse" and "loss 25.0 %" in lossy.reason
    silent = link_verdict(th, rtt_s=None, loss_fraction=0.0, rate_fractions={})
    assert silent.outcome == "refuse" and "no round trip" in silent.reason
    lax = LinkThresholds(require_rtt=False)
    assert link_verdict(lax, rtt_s=None, loss_fraction=None, rate_fractions={}).outcome == "ok"
    nan_rate = link_verdict(
        th, rtt_s=0.02, loss_fraction=0.0, rate_fractions={"X": math.nan}, can_degrade=True
    )
    assert nan_rate.outcome == "degrade"
