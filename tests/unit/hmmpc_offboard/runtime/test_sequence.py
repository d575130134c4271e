"""The flight sequence alone: observations in, actions out, time injected (no link, no clock)."""

from __future__ import annotations

import math

from hmmpc_offboard.mavlink.profiles import make_profile
from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.phases import Phase
from hmmpc_offboard.runtime.sequence import (
    Arm,
    BeginTakeoff,
    CommandView,
    Enter,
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
HOLD = PX4.custom_mode(PX4.safe_mode("hold"))
STANDBY = 3


def hb(mode: int = HOLD, armed: bool = False, wall_s: float = 0.0) -> HeartbeatView:
    return HeartbeatView(mode, armed, STANDBY, wall_s)


def obs(now: float, **kw) -> Observation:
    kw.setdefault("heartbeat", hb(wall_s=now))
    kw.setdefault("estimate_ok", True)
    kw.setdefault("wall_s", now)
    return Observation(now_s=now, **kw)


def kinds(actions) -> list[str]:
    return [type(a).__name__ for a in actions]


def of(actions, cls):
    return [a for a in actions if isinstance(a, cls)]


def to_flying(seq: FlightSequence) -> float:
    """Drive a sequence from connection to TAKEOFF; returns the time reached."""
    seq.connected(PX4, obs(0.0))
    acts = seq.step(obs(0.1))
    assert Stream("idle", True) in acts and Enter(Phase.PRESTREAM) in acts
    acts = seq.on_tick(obs(0.2, phase_age_t_s=seq.cfg.prestream_s))
    assert SetMode("OFFBOARD") in acts and seq.phase == Phase.SET_MODE
    acts = seq.step(obs(0.3, heartbeat=hb(OFFBOARD)))
    assert Enter(Phase.ARM) in acts and Arm(True) in acts
    acts = seq.step(obs(0.4, heartbeat=hb(OFFBOARD, armed=True)))
    assert of(acts, BeginTakeoff) and seq.phase == Phase.TAKEOFF
    return 0.4


def test_a_whole_flight_is_a_sequence_of_observations():
    seq = FlightSequence(RunnerConfig())
    t = to_flying(seq)
    acts = seq.on_schedule("mission", obs(t + 5, heartbeat=hb(OFFBOARD, True), t_s=12.0))
    assert seq.phase == Phase.MISSION and Enter(Phase.MISSION) in acts
    acts = seq.mission_complete(obs(t + 30, heartbeat=hb(OFFBOARD, True)))
    assert kinds(acts)[:2] == ["Say", "Hold"] and SetMode(PX4.land_mode) in acts
    assert seq.phase == Phase.LAND and seq.streaming  # until the land mode is confirmed
    acts = seq.step(obs(t + 31, heartbeat=hb(LAND, True)))
    assert Stream(None) in acts and not seq.streaming
    acts = seq.step(obs(t + 40, heartbeat=hb(LAND, False)))
    assert of(acts, Finish) == [Finish("completed", "mission complete", PX4.land_mode, True)]
    assert seq.done and seq.step(obs(t + 41)) == []


def test_the_same_observations_give_the_same_actions():
    def run() -> list:
        seq = FlightSequence(RunnerConfig())
        out = [*seq.connected(PX4, obs(0.0))]
        for k in range(1, 40):
            mode = OFFBOARD if k > 10 else HOLD
            o = obs(0.5 * k, heartbeat=hb(mode, armed=k > 20), phase_age_t_s=0.5 * k)
            out += seq.on_tick(o) + seq.step(o)
        return out

    assert run() == run()


def test_a_mode_we_did_not_ask_for_stops_the_stream_and_hands_over():
    seq = FlightSequence(RunnerConfig())
    t = to_flying(seq)
    acts = seq.on_heartbeat(obs(t + 1, heartbeat=hb(HOLD, armed=True)))
    assert kinds(acts).index("Stream") < kinds(acts).index("Finish")
    (fin,) = of(acts, Finish)
    assert fin.outcome == "pilot" and fin.confirmed and fin.safe == PX4.safe_mode("hold")
    assert not of(acts, SetMode)  # never fights the pilot


def test_a_refused_mode_is_retried_then_reported_with_its_acks():
    cfg = RunnerConfig()
    seq = FlightSequence(cfg)
    seq.connected(PX4, obs(0.0))
    seq.step(obs(0.1))
    seq.on_tick(obs(0.2, phase_age_t_s=cfg.prestream_s))
    denied = CommandView(True, False, "DENIED")
    sends, fin, now = 1, [], 0.2
    while not fin and now < 60:
        now += 0.05
        acts = seq.step(obs(now, mode_ack=denied, texts="; autopilot: no offboard signal"))
        sends += len(of(acts, SetMode))
        fin = of(acts, Finish)
    assert sends == cfg.failsafe.mode_attempts
    assert fin[0].outcome == "refused" and "DENIED" in fin[0].reason
    assert "no offboard signal" in fin[0].reason
    # Retries are spaced by at least the retry interval, not sent every loop.
    assert now >= 1.0 * (cfg.failsafe.mode_attempts - 1)


def test_an_abort_after_arming_disarms_and_trusts_only_a_newer_heartbeat():
    seq = FlightSequence(RunnerConfig())
    seq.connected(PX4, obs(0.0))
    seq.step(obs(0.1))
    seq.on_tick(obs(0.2, phase_age_t_s=10.0))
    seq.step(obs(0.3, heartbeat=hb(OFFBOARD)))  # -> ARM, ARM sent
    acts = seq.step(obs(0.4, heartbeat=hb(OFFBOARD, wall_s=0.4), stale="attitude 0.6 s old"))
    assert seq.phase == Phase.DISARM and Stream(None) in acts
    acts = seq.step(obs(0.5, heartbeat=hb(OFFBOARD, wall_s=0.45)))
    assert Arm(False) in acts  # the first DISARM leaves at wall 0.5
    # A "disarmed" heartbeat that left before it proves nothing ...
    assert not of(seq.step(obs(0.6, heartbeat=hb(OFFBOARD, False, wall_s=0.49))), Finish)
    # ... one that left after it does.
    (fin,) = of(seq.step(obs(0.7, heartbeat=hb(OFFBOARD, False, wall_s=0.65))), Finish)
    assert fin.outcome == "aborted" and fin.safe == "disarm" and fin.confirmed
    assert "telemetry stale before take-off" in fin.reason


def test_a_lost_link_stops_the_stream_and_asks_for_the_safe_mode_when_it_returns():
    cfg = RunnerConfig()
    seq = FlightSequence(cfg)
    t = to_flying(seq)
    late = cfg.failsafe.link_timeout_s + 0.1
    old = hb(OFFBOARD, True, wall_s=t)
    acts = seq.step(
        obs(t + 2, heartbeat=old, heartbeat_age_s=late, link_age_s=late, last_rx_wall_s=t)
    )
    assert seq.phase == Phase.LINK_LOST and Stream(None) in acts
    # The old heartbeat does not say what the autopilot does now: nothing is requested.
    assert not of(seq.step(obs(t + 3, heartbeat=old, link_age_s=0.1)), SetMode)
    acts = seq.step(obs(t + 4, heartbeat=hb(OFFBOARD, True, wall_s=t + 4), heartbeat_age_s=0.2))
    assert seq.phase == Phase.FAILSAFE and SetMode(PX4.safe_mode(cfg.failsafe.safe_mode)) in acts
    assert Stream("level") in acts


def test_nothing_is_decided_on_wall_time_the_sequence_was_not_given():
    seq = FlightSequence(RunnerConfig())
    seq.connected(PX4, obs(0.0, estimate_ok=False))
    # No healthy estimate: the abort comes exactly when the injected time passes the wait.
    wait = seq.estimate_wait_s()
    assert not of(seq.step(obs(wait - 1e-6, estimate_ok=False)), Finish)
    (fin,) = of(seq.step(obs(wait + 1e-6, estimate_ok=False, estimate_problem="attitude")), Finish)
    assert fin.outcome == "aborted" and "attitude" in fin.reason
    assert math.isclose(wait, 30.0)


def test_a_start_time_holds_the_flight_on_the_ground_until_the_autopilot_clock_reads_it():
    seq = FlightSequence(RunnerConfig(start_at_autopilot_s=20.0))
    seq.connected(PX4, obs(0.0, t_s=5.0))
    for k, t_ap in enumerate((5.0, 12.0, 19.996)):
        assert not of(seq.step(obs(0.1 + k, t_s=t_ap)), Enter), t_ap
        assert seq.phase == Phase.WAIT_ESTIMATE
    assert not of(seq.step(obs(4.0)), Enter)  # no autopilot time yet: it waits too
    acts = seq.step(obs(5.0, t_s=20.0))
    assert Enter(Phase.PRESTREAM) in acts
