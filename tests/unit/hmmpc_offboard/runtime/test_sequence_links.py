"""The sequence on a bad link: outages cancel requests and nothing is asked until a heartbeat
from after the outage; liveness from any frame; who chose the final mode; reboots; a second
vehicle. Pure: observations in, actions out (see test_sequence.py for the helpers' idea)."""

from __future__ import annotations

from dataclasses import replace

from hmmpc_offboard.mavlink.profiles import make_profile
from hmmpc_offboard.runtime.config import FailsafeConfig, RunnerConfig
from hmmpc_offboard.runtime.phases import Phase
from hmmpc_offboard.runtime.sequence import (
    CHOSEN_BY_FAILSAFE,
    CHOSEN_BY_PILOT,
    CHOSEN_BY_REBOOT,
    CancelCommands,
    Finish,
    FlightSequence,
    HeartbeatView,
    Observation,
    SetMode,
    Stream,
)

PX4 = make_profile("px4")
OFFBOARD = PX4.custom_mode("OFFBOARD")
LAND = PX4.custom_mode(PX4.land_mode)
POSCTL = PX4.custom_mode("POSCTL")
ACTIVE, CRITICAL = 4, 5


def hb(mode=OFFBOARD, armed=True, wall_s=0.0, status=ACTIVE) -> HeartbeatView:
    return HeartbeatView(mode, armed, status, wall_s)


def obs(now: float, **kw) -> Observation:
    kw.setdefault("heartbeat", hb(wall_s=now))
    kw.setdefault("estimate_ok", True)
    kw.setdefault("wall_s", now)
    kw.setdefault("last_rx_wall_s", now)
    return Observation(now_s=now, **kw)


def of(actions, cls):
    return [a for a in actions if isinstance(a, cls)]


def flying(cfg: RunnerConfig | None = None) -> tuple[FlightSequence, float]:
    seq = FlightSequence(cfg or RunnerConfig())
    seq.connected(PX4, obs(0.0, heartbeat=hb(LAND, False, 0.0, 3)))
    seq.step(obs(0.1, heartbeat=hb(LAND, False, 0.1, 3)))
    seq.on_tick(obs(0.2, phase_age_t_s=seq.cfg.prestream_s))
    seq.step(obs(0.3, heartbeat=hb(OFFBOARD, False, 0.3)))
    seq.step(obs(0.4, heartbeat=hb(OFFBOARD, True, 0.4)))
    assert seq.phase == Phase.TAKEOFF
    return seq, 0.4


def test_an_outage_cancels_requests_and_none_is_sent_until_a_heartbeat_from_after_it():
    # The 2 s cut on PX4 with COM_OBL_RC_ACT = Land: telemetry goes stale, our safe-mode
    # request must not be retried into the link that comes back (it would switch PX4 from
    # its own Land to Hold). Before: SetMode retried during the outage, every mode_confirm_s.
    cfg = RunnerConfig(failsafe=FailsafeConfig(mode_confirm_s=0.5))
    seq, t = flying(cfg)
    old = hb(OFFBOARD, True, wall_s=t)
    sent = []
    for k in range(1, 24):  # 2.3 s of silence (under the 2.5 s link timeout)
        now = t + 0.1 * k
        acts = seq.step(
            obs(
                now,
                heartbeat=old,
                heartbeat_age_s=now - t,
                link_age_s=now - t,
                last_rx_wall_s=t,
                stale="attitude" if now - t > 0.5 else None,
            )
        )
        sent += of(acts, SetMode)
        if k == 5:  # 0.5 s > 0.8 x telemetry_timeout_s
            assert of(acts, CancelCommands), acts
            # No setpoint may outlive the outage: on real PX4 one arriving after it brings
            # the vehicle back from its own Land into OFFBOARD.
            assert acts.index(Stream(None)) > acts.index(Stream("level")), acts
    assert seq.phase == Phase.FAILSAFE and sent == [] and not seq.streaming
    # Link back: telemetry first, the heartbeat still the old one -> still nothing asked.
    acts = seq.step(obs(t + 2.5, heartbeat=old, heartbeat_age_s=2.1, link_age_s=0.01))
    assert of(acts, SetMode) == [] and not of(acts, Finish)
    # A heartbeat from after the outage: PX4 is landing by its own failsafe. Accepted.
    acts = seq.step(obs(t + 2.9, heartbeat=hb(LAND, True, t + 2.9, CRITICAL), link_age_s=0.01))
    (fin,) = of(acts, Finish)
    assert of(acts, SetMode) == []
    assert fin.safe == "AUTO.LAND" and fin.confirmed and fin.chosen_by == CHOSEN_BY_FAILSAFE


def test_after_an_outage_still_in_offboard_the_safe_mode_is_requested_on_the_new_heartbeat():
    seq, t = flying()
    old = hb(OFFBOARD, True, wall_s=t)
    seq.step(obs(t + 0.7, heartbeat=old, link_age_s=0.7, last_rx_wall_s=t, stale="attitude"))
    assert seq.phase == Phase.FAILSAFE
    assert of(seq.step(obs(t + 1.0, heartbeat=old, link_age_s=0.01)), SetMode) == []
    acts = seq.step(obs(t + 1.2, heartbeat=hb(OFFBOARD, True, t + 1.2), link_age_s=0.01))
    assert of(acts, SetMode) == [SetMode(PX4.safe_mode("hold"))]
    assert Stream("level") in acts  # still in offboard: fed again (COM_OF_LOSS_T)


def test_liveness_is_any_frame_not_heartbeats_alone():
    # 20 % loss: two heartbeats in a row lost while attitude flows at 80 Hz. Before: "link
    # lost (2.5 s without heartbeat)" during take-off.
    seq, t = flying()
    acts = seq.step(obs(t + 3.0, heartbeat=hb(wall_s=t), heartbeat_age_s=3.0, link_age_s=0.02))
    assert seq.phase == Phase.TAKEOFF and not of(acts, Stream)
    # Nothing at all for longer than the link timeout is a loss.
    acts = seq.step(obs(t + 6.0, heartbeat=hb(wall_s=t), heartbeat_age_s=6.0, link_age_s=2.6))
    assert seq.phase == Phase.LINK_LOST and Stream(None) in acts and of(acts, CancelCommands)


def test_a_mode_change_on_a_healthy_link_is_the_pilot_and_a_critical_one_the_failsafe():
    seq, t = flying()
    (fin,) = of(seq.on_heartbeat(obs(t + 1, heartbeat=hb(POSCTL, True, t + 1))), Finish)
    assert fin.outcome == "pilot" and fin.chosen_by == CHOSEN_BY_PILOT
    seq, t = flying()
    (fin,) = of(seq.on_heartbeat(obs(t + 1, heartbeat=hb(LAND, True, t + 1, CRITICAL))), Finish)
    assert fin.outcome == "autopilot_failsafe" and fin.chosen_by == CHOSEN_BY_FAILSAFE


def test_a_reboot_in_flight_stops_the_stream_and_ends_named_on_the_new_heartbeat():
    seq, t = flying()
    acts = seq.on_reboot(obs(t + 1), "the autopilot's clock went back")
    assert Stream(None) in acts and of(acts, CancelCommands) and seq.phase == Phase.REBOOTED
    assert not of(seq.step(obs(t + 1.5, heartbeat=hb(wall_s=t + 0.9))), Finish)  # old one
    hold = PX4.custom_mode("AUTO.LOITER")
    (fin,) = of(seq.step(obs(t + 3, heartbeat=hb(hold, False, t + 3, 0))), Finish)
    assert fin.outcome == "rebooted" and fin.confirmed and fin.chosen_by == CHOSEN_BY_REBOOT
    assert "disarmed" in fin.reason and "went back" in fin.reason


def test_a_second_vehicle_refuses_the_arm_and_is_a_failsafe_in_flight():
    seq = FlightSequence(RunnerConfig())
    seq.connected(PX4, obs(0.0, heartbeat=hb(LAND, False, 0.0, 3)))
    (fin,) = of(
        seq.step(obs(0.1, heartbeat=hb(LAND, False, 0.1, 3), vehicle_problem="two")), Finish
    )
    assert fin.outcome == "refused" and "not one vehicle: two" in fin.reason
    seq, t = flying()
    acts = seq.step(obs(t + 1, vehicle_problem="two clocks"))
    assert seq.phase == Phase.FAILSAFE and Stream("level") in acts
    assert of(acts, SetMode) == [SetMode(PX4.safe_mode("hold"))]
    assert replace(obs(0.0), vehicle_problem=None).vehicle_problem is None


def test_a_deferred_request_is_not_confirmed_by_a_mode_someone_else_chose():
    # Bundled battery, reboot: the restarted PX4 came up in AUTO.LOITER, which is our
    # "hold"; the deferred (never sent) request read it as "AUTO.LOITER confirmed".
    seq, t = flying()
    old = hb(OFFBOARD, True, wall_s=t)
    seq.step(obs(t + 0.5, heartbeat=old, link_age_s=0.5, last_rx_wall_s=t))
    assert seq.phase == Phase.FAILSAFE and seq.mode_req is not None
    assert seq.mode_req.attempts == 0  # deferred
    hold = PX4.custom_mode("AUTO.LOITER")
    seq.step(obs(t + 3.0, heartbeat=old, link_age_s=0.01))  # link back, old heartbeat
    fin = []
    for k in range(12):  # a fresh heartbeat, armed, in AUTO.LOITER
        now = t + 3.1 + 0.1 * k
        fin += of(
            seq.step(obs(now, heartbeat=hb(hold, True, now, CRITICAL), link_age_s=0.01)), Finish
        )
    (f,) = fin
    assert f.chosen_by == CHOSEN_BY_FAILSAFE and f.safe == "AUTO.LOITER", f
