"""The lossy-link relay's fault model (`sim_bridge.relay`), without sockets.

Every test drives `LinkModel` / `RelayCore` with a seeded `numpy.random.Generator` and
explicit model times, so each number is reproducible: loss rates within binomial bounds,
the delay distribution, the radio throttle's queueing delay (queue bytes / rate) and its
drops when full, cuts (on arrival and on delivery), duplication, reordering, injections,
rewrites (a clock reset, a jump, a system id change) and the TOML layout.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mav_dialect

from hmmpc_common.errors import ConfigError
from sim_bridge.relay import (
    DOWN,
    UP,
    Faults,
    LinkModel,
    RelayConfig,
    RelayCore,
    Rewrite,
    UdpRelay,
    relay_config_from_table,
    split_frames,
)


def rng(seed: int = 1) -> np.random.Generator:
    return np.random.default_rng(seed)


def feed(model: LinkModel, n: int, dt: float = 0.001, size: int = 50) -> list[list[float]]:
    return [model.admit(i * dt, size) for i in range(n)]


def decode(data: bytes) -> list:
    m = mav_dialect.MAVLink(None)
    out = []
    for is_frame, chunk in split_frames(data):
        if is_frame:
            msg = m.decode(bytearray(chunk))
            assert msg.get_type() not in ("BAD_DATA", "UNKNOWN"), msg
            out.append(msg)
    return out


def frame(msg, sysid: int = 1, compid: int = 1) -> bytes:
    m = mav_dialect.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return bytes(msg.pack(m))


# -- loss ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("p", [0.05, 0.2])
def test_random_loss_rate_is_within_binomial_bounds(p):
    n = 20_000
    m = LinkModel(Faults(loss=p), rng())
    out = feed(m, n)
    lost = sum(1 for o in out if not o)
    sigma = math.sqrt(p * (1 - p) / n)
    assert abs(lost / n - p) < 4 * sigma
    assert m.c.dropped_loss == lost and m.c.dropped == lost


def test_burst_loss_follows_the_gilbert_elliott_channel():
    # P(enter) 0.02, P(exit) 0.25: bad 0.02 / 0.27 = 7.4 % of the time, bursts of 1 / 0.25.
    n = 50_000
    m = LinkModel(Faults(burst_enter=0.02, burst_exit=0.25, burst_loss=1.0), rng(2))
    lost = [not o for o in feed(m, n)]
    frac = sum(lost) / n
    assert abs(frac - 0.02 / 0.27) < 0.01
    runs, run = [], 0
    for x in lost:
        if x:
            run += 1
        elif run:
            runs.append(run)
            run = 0
    assert 3.3 < np.mean(runs) < 4.7  # geometric, mean 4
    assert m.c.dropped_burst == sum(lost)


def test_same_seed_same_fates_other_seed_other_fates():
    f = Faults(loss=0.3, jitter_ms=10.0, duplicate=0.1)
    a = feed(LinkModel(f, rng(7)), 500)
    b = feed(LinkModel(f, rng(7)), 500)
    c = feed(LinkModel(f, rng(8)), 500)
    assert a == b and a != c


# -- delay, jitter, reordering ---------------------------------------------------------------------


def test_delay_with_normal_jitter_has_the_configured_mean_and_std():
    n = 20_000
    m = LinkModel(Faults(delay_ms=100.0, jitter_ms=30.0), rng(3))
    d = np.array([o[0] - i * 0.001 for i, o in enumerate(feed(m, n))])
    assert abs(d.mean() - 0.100) < 0.001
    assert abs(d.std() - 0.030) < 0.001
    assert d.min() >= 0.0  # never before it was sent
    assert m.c.reordered > 0.5 * n  # 1 ms spacing, 30 ms jitter: most overtake


def test_uniform_jitter_stays_in_its_band():
    m = LinkModel(Faults(delay_ms=50.0, jitter_ms=20.0, jitter_dist="uniform"), rng(4))
    d = np.array([o[0] - i * 0.01 for i, o in enumerate(feed(m, 5000, dt=0.01))])
    assert d.min() >= 0.030 - 1e-12 and d.max() <= 0.070 + 1e-12
    assert abs(d.std() - 0.020 / math.sqrt(3)) < 0.0007


def test_fifo_keeps_the_order_despite_jitter():
    m = LinkModel(Faults(delay_ms=20.0, jitter_ms=10.0, fifo=True), rng(5))
    times = [o[0] for o in feed(m, 2000)]
    assert times == sorted(times) and m.c.reordered == 0


def test_explicit_reordering_holds_back_the_configured_share():
    m = LinkModel(Faults(reorder=0.1, reorder_ms=50.0), rng(6))
    d = np.array([o[0] - i * 0.01 for i, o in enumerate(feed(m, 10_000, dt=0.01))])
    held = np.isclose(d, 0.050)
    assert abs(held.mean() - 0.1) < 0.012
    assert np.all(np.isclose(d[~held], 0.0))
    # Counted: each datagram that leaves before one that arrived earlier (the four sent in
    # a held one's 50 ms, fewer where held ones overlap).
    at = d + np.arange(len(d)) * 0.01
    overtakers = int(np.sum(at[1:] < np.maximum.accumulate(at)[:-1] - 1e-9))
    assert m.c.reordered == overtakers and 3 * held.sum() < overtakers <= 4 * held.sum()


# -- duplication -----------------------------------------------------------------------------------


def test_duplication_sends_the_configured_share_twice():
    n = 20_000
    m = LinkModel(Faults(duplicate=0.2, duplicate_gap_ms=5.0), rng(7))
    out = feed(m, n)
    two = [o for o in out if len(o) == 2]
    assert abs(len(two) / n - 0.2) < 4 * math.sqrt(0.2 * 0.8 / n)
    assert m.c.duplicated == len(two)
    assert all(math.isclose(b - a, 0.005) for a, b in two)


# -- the radio throttle ----------------------------------------------------------------------------


def test_throttle_rate_is_baud_over_ten():
    assert Faults(baud=57600).throttle_bytes_s == 5760.0
    assert Faults(baud=57600, rate_bytes_s=1000.0).throttle_bytes_s == 1000.0


def test_throttle_queueing_delay_is_queue_bytes_over_rate_and_a_full_queue_drops():
    rate, size = 5760.0, 100
    m = LinkModel(Faults(baud=57600, queue_bytes=2048), rng())
    out = [m.admit(0.0, size) for _ in range(25)]  # a burst at once
    passed = [o for o in out if o]
    # 20 x 100 B fit in 2048 B; the 21st would make 2100.
    assert len(passed) == 20 and m.c.dropped_queue == 5
    for k, o in enumerate(passed):
        assert math.isclose(o[0], (k + 1) * size / rate)
    # The last one waited behind 1900 queued bytes, then took its own 100: 2000 / 5760 s.
    assert math.isclose(passed[-1][0], 2000 / rate)
    assert math.isclose(m.c.queue_max_bytes, 2000.0)
    assert math.isclose(m.backlog_bytes(0.0), 2000.0)
    # Once the queue has drained by 300 B, three more fit; their delay is backlog / rate.
    t = 300 / rate
    more = [m.admit(t, size) for _ in range(4)]
    assert [bool(o) for o in more] == [True, True, True, False]
    assert math.isclose(more[0][0] - t, (1700 + 100) / rate)


def test_a_throttle_below_its_load_delivers_each_datagram_after_its_own_serialisation():
    m = LinkModel(Faults(rate_bytes_s=10_000.0, queue_bytes=2048), rng())
    out = feed(m, 100, dt=0.05, size=100)  # 2 kB/s offered into 10 kB/s
    d = [o[0] - i * 0.05 for i, o in enumerate(out)]
    assert np.allclose(d, 0.01) and m.c.dropped == 0


def test_a_radio_at_57600_with_telemetry_at_7_kb_s_queues_to_the_full_queue_age():
    # 100 Hz x 70 B: 7000 B/s offered into 5760 B/s. The queue fills, then every datagram
    # that fits has waited about queue / rate = 0.36 s: the delay the issue measured.
    m = LinkModel(Faults(baud=57600, queue_bytes=2048), rng())
    out = feed(m, 1000, dt=0.01, size=70)
    late = [o[0] - i * 0.01 for i, o in enumerate(out) if o and i > 500]
    assert m.c.dropped_queue > 100
    assert 0.33 < np.median(late) <= 2048 / 5760 + 1e-9


# -- cuts and windows ------------------------------------------------------------------------------


def test_a_cut_drops_on_arrival_and_on_delivery_and_ends():
    core = RelayCore(relay_config_from_table({"both": {"delay_ms": 300.0}, "cuts": [[1.0, 2.0]]}))
    sent = []
    for i in range(300):
        t = i * 0.01
        core.ingress(t, DOWN, bytes([i % 256]) * 10)
        sent += [(t, d) for d, _, _ in core.step(t)]
    sent += [(3.5, d) for d, _, _ in core.step(3.5)]
    c = core.counters[DOWN]
    # Arrivals in [1, 2) never leave; those that arrive in [0.7, 1) would leave inside it.
    assert c.dropped_cut == 130
    assert len(sent) == 300 - 130
    assert not [t for t, _ in sent if 1.0 <= t < 2.0]


def test_windows_replace_the_base_faults_and_the_latest_wins():
    m = LinkModel(Faults(delay_ms=10.0), rng())
    core_cfg = relay_config_from_table(
        {
            "down": {"delay_ms": 10.0},
            "windows": [
                {"start_s": 1.0, "end_s": 2.0, "direction": "down", "delay_ms": 200.0},
                {"start_s": 1.5, "end_s": 1.6, "direction": "down", "loss": 1.0},
            ],
        }
    )
    core = RelayCore(core_cfg)
    m = core.models[DOWN]
    assert m.faults_at(0.5).delay_ms == 10.0
    assert m.faults_at(1.2).delay_ms == 200.0
    assert m.faults_at(1.55).loss == 1.0 and m.faults_at(1.55).delay_ms == 10.0
    core.add_cut("both", 5.0, 6.0)
    assert core.models[UP].faults_at(5.5).cut and core.models[DOWN].faults_at(5.5).cut
    assert not core.models[UP].faults_at(6.0).cut


def test_message_id_filter_removes_frames_and_keeps_the_rest():
    hb = frame(mav_dialect.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
    cmd = frame(mav_dialect.MAVLink_command_long_message(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0))
    core = RelayCore(relay_config_from_table({"up": {"drop_msgids": [76]}}))
    assert core.ingress(0.0, UP, cmd) == ()
    assert core.ingress(0.0, UP, cmd + hb) == (0.0,)
    assert core.ingress(0.0, DOWN, cmd) == (0.0,)  # the other direction is untouched
    out = core.step(0.0)
    assert [len(d) for _, d, _ in out] == [len(hb), len(cmd)]
    assert core.counters[UP].dropped_filter == 1 and core.counters[UP].frames_filtered == 2


# -- injections ------------------------------------------------------------------------------------


def test_a_second_heartbeat_source_with_the_same_system_id_keeps_its_own_sequence():
    hb = {"kind": "heartbeat", "rate_hz": 2.0, "start_s": 1.0, "end_s": 3.0, "sysid": 1,
          "custom_mode": 6 << 16}  # fmt: skip
    cfg = relay_config_from_table({"injections": [hb]})
    core = RelayCore(cfg)
    got = []
    for i in range(400):
        got += core.step(i * 0.01)
    msgs = [m for _, d, _ in got for m in decode(d)]
    assert [m.get_srcSystem() for m in msgs] == [1, 1, 1, 1]
    assert [m.get_seq() for m in msgs] == [0, 1, 2, 3]
    assert {m.custom_mode for m in msgs} == {6 << 16} and msgs[0].autopilot == 12
    assert all(d == DOWN for d, _, _ in got)
    assert core.counters[DOWN].injected == 4


def test_a_foreign_system_streams_set_attitude_target_both_ways_through_the_faults():
    sat = {"kind": "set_attitude_target", "direction": "both", "rate_hz": 50.0, "sysid": 42,
           "compid": 191, "thrust": 0.3, "end_s": 2.0}  # fmt: skip
    cfg = relay_config_from_table({"both": {"loss": 0.5}, "injections": [sat]})
    core = RelayCore(cfg, rng(9))
    got = []
    for i in range(300):
        got += core.step(i * 0.01)
    msgs = {d: [m for dd, data, _ in got if dd == d for m in decode(data)] for d in (UP, DOWN)}
    for d in (UP, DOWN):
        assert 25 < len(msgs[d]) < 75  # 100 sent, half lost
        m = msgs[d][0]
        assert m.get_type() == "SET_ATTITUDE_TARGET" and m.get_srcSystem() == 42
        assert m.target_system == 1 and math.isclose(m.thrust, 0.3, rel_tol=1e-6)


def test_garbage_and_raw_injections_arrive_unharmed_when_not_through_faults():
    cfg = relay_config_from_table(
        {
            "down": {"loss": 1.0},
            "injections": [
                {"kind": "garbage", "size": 17, "rate_hz": 1.0, "through_faults": False},
                {"kind": "raw", "hex": "deadbeef", "rate_hz": 1.0, "through_faults": False},
            ],
        }
    )
    core = RelayCore(cfg)
    got = core.step(0.0)
    assert sorted(len(d) for _, d, _ in got) == [4, 17]
    assert b"\xde\xad\xbe\xef" in [d for _, d, _ in got]


# -- rewrites --------------------------------------------------------------------------------------


def _attitude(t_ms: int) -> bytes:
    return frame(mav_dialect.MAVLink_attitude_message(t_ms, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0))


def test_a_clock_reset_restarts_time_boot_ms_from_zero_with_valid_crcs():
    core = RelayCore(RelayConfig(rewrites=(Rewrite(kind="time_reset", at_s=1.0),)))
    times = []
    for i in range(200):
        t = i * 0.01
        core.ingress(t, DOWN, _attitude(50_000 + i * 10))
        times += [decode(d)[0].time_boot_ms for _, d, _ in core.step(t)]
    assert times[:100] == [50_000 + i * 10 for i in range(100)]
    assert times[100] == 0 and times[101:] == [i * 10 for i in range(1, 100)]
    assert core.counters[DOWN].frames_rewritten == 100
    # The client's own frames (up) keep their times.
    core.ingress(3.0, UP, _attitude(123))
    assert decode(core.step(3.0)[0][1])[0].time_boot_ms == 123


def test_a_forward_clock_jump_shifts_time_usec_and_timesync():
    jump = 3 * 3600.0
    core = RelayCore(RelayConfig(rewrites=(Rewrite(kind="time_jump", at_s=0.5, jump_s=jump),)))
    imu = frame(mav_dialect.MAVLink_highres_imu_message(10_000_000, *([0.0] * 13), 0))
    ts = frame(mav_dialect.MAVLink_timesync_message(0, 10_000_000_000))  # a request: ts1
    core.ingress(1.0, DOWN, imu + ts)
    a, b = decode(core.step(1.0)[0][1])
    assert a.time_usec == 10_000_000 + int(jump * 1e6)
    assert b.tc1 == 0 and b.ts1 == 10_000_000_000 + int(jump * 1e9)


def test_a_system_id_change_renames_the_autopilot_and_readdresses_the_client():
    core = RelayCore(RelayConfig(rewrites=(Rewrite(kind="sysid", at_s=1.0, new_sysid=7),)))
    hb = frame(mav_dialect.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
    core.ingress(0.5, DOWN, hb)
    core.ingress(1.5, DOWN, hb)
    got = core.step(2.0)
    assert [decode(d)[0].get_srcSystem() for _, d, _ in got] == [1, 7]

    def cmd(target: int) -> bytes:
        return frame(
            mav_dialect.MAVLink_command_long_message(target, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0),
            sysid=245,
        )

    assert core.ingress(1.5, UP, cmd(1)) == ()  # addressed to its old id: ignored
    assert core.counters[UP].dropped_rewrite == 1
    core.ingress(1.5, UP, cmd(7))
    core.ingress(1.5, UP, cmd(0))  # broadcast: untouched
    out = [decode(d)[0] for _, d, _ in core.step(2.0)]
    assert [m.target_system for m in out] == [1, 0]


# -- configuration ---------------------------------------------------------------------------------


def test_toml_layout_merges_both_into_each_direction_and_adds_cuts():
    cfg = relay_config_from_table(
        {
            "seed": 3,
            "max_duration_s": 30.0,
            "both": {"loss": 0.05, "delay_ms": 20.0},
            "up": {"delay_ms": 40.0, "cuts": [[5, 6]]},
            "cuts": [[1, 2]],
        }
    )
    assert cfg.seed == 3 and cfg.max_duration_s == 30.0
    assert cfg.up.loss == 0.05 and cfg.up.delay_ms == 40.0 and cfg.down.delay_ms == 20.0
    assert [(w.start_s, w.end_s) for w in cfg.windows[UP]] == [(1.0, 2.0), (5.0, 6.0)]
    assert [(w.start_s, w.end_s) for w in cfg.windows[DOWN]] == [(1.0, 2.0)]
    assert all(w.faults.cut and w.faults.loss == 0.05 for w in cfg.windows[UP])


@pytest.mark.parametrize(
    ("table", "words"),
    [
        ({"both": {"loss": 1.5}}, "both.loss"),
        ({"up": {"los": 0.1}}, "'up.los'"),
        ({"cuts": [[2, 1]]}, "cuts[0]"),
        ({"windows": [{"start_s": 1, "end_s": 2, "dely_ms": 3}]}, "windows[0]"),
        ({"injections": [{"kind": "heartbeat", "rate_hz": 0}]}, "injections[0].rate_hz"),
        ({"injections": [{"kind": "raw", "hex": "zz"}]}, "hex"),
        ({"rewrites": [{"kind": "reboot"}]}, "rewrites[0].kind"),
        ({"max_packets": 0}, "max_packets"),
        ({"bogus": 1}, "'bogus'"),
    ],
)
def test_bad_config_names_the_key(table, words):
    with pytest.raises(ConfigError) as ei:
        relay_config_from_table(table)
    assert words in str(ei.value)


def test_split_frames_keeps_garbage_between_frames():
    hb = frame(mav_dialect.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
    parts = split_frames(b"xy" + hb + b"\xfd\x05" + hb)
    assert [(ok, len(c)) for ok, c in parts] == [
        (False, 2),
        (True, len(hb)),
        (False, 2),
        (True, len(hb)),
    ]


def test_the_relay_refuses_anything_but_loopback():
    with pytest.raises(ConfigError, match=r"127\.0\.0\.1 only"):
        UdpRelay(client_addr=("10.0.0.1", 14540))
    with pytest.raises(ConfigError, match=r"127\.0\.0\.1 only"):
        UdpRelay(client_addr=("127.0.0.1", 14540), host="0.0.0.0")


def test_model_time_follows_the_injected_clock_and_time_scale():
    now = [100.0]
    r = UdpRelay(client_addr=("127.0.0.1", 9), clock=lambda: now[0], time_scale=4.0)
    try:
        assert r.model_time() == 0.0
        now[0] = 101.5
        assert r.model_time() == 6.0  # 1.5 s of clock at 4x: 6 s of autopilot time
    finally:
        r.close()
