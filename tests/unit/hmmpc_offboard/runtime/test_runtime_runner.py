"""The runner against a scripted fake autopilot over the in-memory MAVLink link.

GIVEN a fake PX4 / ArduCopter (tests/fakes/fake_autopilot.py, written from docs/protocol.md)
WHEN the runner flies a short mission, or a failure is scripted
THEN every state change is confirmed from the heartbeat, refusals are bounded and reported,
and every failsafe ends in a confirmed safe mode. Deterministic: the runner's wall clock is
the fake's simulated time. No sockets.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from fakes.controllers import FailingController
from fakes.fake_autopilot import (
    AC_BRAKE,
    AC_GUIDED,
    AC_LAND,
    PX4_HOLD,
    PX4_LAND,
    PX4_OFFBOARD,
    PX4_POSCTL,
    PX4_RTL,
    FakeAutopilot,
    Script,
)

from hmmpc_offboard.control.factory import build_controller
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.config import FailsafeConfig, Geofence, LimitsConfig, RunnerConfig
from hmmpc_offboard.runtime.flightlog import FlightLog, read_log
from hmmpc_offboard.runtime.missions import Mission
from hmmpc_offboard.runtime.runner import LOG_COLUMNS, Phase, Runner
from hmmpc_offboard.trajectory import Helix, Hover

MODEL = NominalModel(1.0, 9.80665, np.array([0.01, 0.01, 0.02]), 20.0, np.array([0.5, 0.5, 0.1]),
                     0.03)  # fmt: skip
CFG = RunnerConfig(controller="px4", fallback="none", settle_s=1.0)
HOVER = Mission("hover", Hover((0.0, 0.0, -3.0)), 4.0)


def fly(personality="px4", script=None, cfg=CFG, mission=HOVER, factory=None, log=None,
        each=None, t_max=120.0):  # fmt: skip
    ap = FakeAutopilot(personality, script or Script())
    runner = Runner(ap.make_link(), MODEL, mission, cfg, wall=ap.wall, log=log,
                    controller_factory=factory)  # fmt: skip
    runner.setup()
    while runner.step(0.002):
        if each is not None:
            each(runner, ap)
        assert ap.t < t_max, f"run did not end: {runner.phase.name}, {runner.events[-5:]}"
    runner.close()
    return runner.result, runner, ap


def commands(ap, cmd):
    return [r for c, r in ap.acks_sent if c == cmd]


def test_px4_full_mission_completes_with_every_step_confirmed(tmp_path):
    log = FlightLog(tmp_path / "f.csv", LOG_COLUMNS, wall=lambda: 0.0)
    res, runner, ap = fly(log=log)
    assert res.ok and res.outcome == "completed", res
    assert (res.safe_mode, res.confirmed) == ("AUTO.LAND", True)
    assert not ap.armed and ap.custom_mode == PX4_LAND
    # proof of life before the switch: >= 1 s of setpoints at 100 Hz outside OFFBOARD
    assert ap.sp_ignored >= 100
    modes = [cm for _, cm in ap.mode_log]
    assert modes == [PX4_OFFBOARD, PX4_LAND]
    assert commands(ap, 176) == [0, 0, 0, 0]  # two requests, each ACKed twice (PX4 v1.17)
    assert res.stats["duplicate_acks"] == 2
    assert res.stats["missed_ticks"] == 0
    names = [e for _, e in runner.events]
    assert "OFFBOARD confirmed by heartbeat" in names and "armed (heartbeat)" in names
    # the hover-thrust estimator found the true 0.42 from MPC_THR_HOVER = 0.5
    assert res.stats["hover_thrust"] == pytest.approx(0.42, abs=0.01)
    assert res.mission_rmse_m is not None and max(res.mission_rmse_m) < 0.1
    cols = read_log(tmp_path / "f.csv")
    assert len(cols["t_s"]) >= res.stats["ticks"] > 1500  # one row per tick (stats: streaming)
    assert np.nanmax(cols["phase"]) == Phase.LAND
    assert np.all(np.diff(cols["t_s"]) > 0)


def test_ardupilot_full_mission_in_guided_lands_in_land():
    res, _, ap = fly("ardupilot")
    assert res.ok, res
    assert [cm for _, cm in ap.mode_log] == [AC_GUIDED, AC_LAND]
    assert res.stats["duplicate_acks"] == 0


@pytest.mark.slow
def test_hmmpc_flies_the_helix_start_over_the_simulated_link():
    helix = Mission("helix", Helix(duration_s=100.0), 8.0)
    cfg = replace(CFG, controller="hmmpc", fallback="hinf")
    res, _, _ = fly(cfg=cfg, mission=helix)
    assert res.ok, res
    assert max(res.mission_rmse_m) < 0.15
    assert not res.stats["fallback_used"]


def test_ardupilot_without_guid_options_bit_3_is_refused_before_anything_streams():
    res, _runner, ap = fly("ardupilot", Script(guid_options=0))
    assert res.outcome == "refused"
    assert "GUID_OPTIONS" in res.reason and "climb-rate" in res.reason
    assert ap.sp_count == 0 and not ap.armed


def test_ardupilot_climb_rate_mode_flies_knowingly():
    thrusts = []

    def each(r, ap):
        if r.phase == Phase.MISSION:
            thrusts.append(ap.sp_thrust)

    cfg = replace(CFG, ardupilot_thrust="climb-rate")
    res, runner, _ = fly("ardupilot", Script(guid_options=0), cfg=cfg, each=each)
    assert res.ok, res
    assert runner.climb_rate_mode
    assert any("climb-rate thrust mode" in e for _, e in runner.events)
    assert np.median(thrusts) == pytest.approx(0.5, abs=0.02)  # 0.5 = hold altitude
    assert res.mission_rmse_m[2] < 0.1


def test_refused_offboard_is_reported_after_bounded_attempts():
    res, _, ap = fly(script=Script(refuse_offboard=True))
    assert res.outcome == "refused"
    assert "OFFBOARD" in res.reason and "TEMPORARILY_REJECTED" in res.reason
    assert len(commands(ap, 176)) == 3  # mode_attempts, then it gives up
    assert not ap.armed
    assert ap.t < 15.0


def test_refused_arm_is_reported_with_the_autopilot_text():
    res, _, ap = fly(script=Script(refuse_arm=True))
    assert res.outcome == "refused"
    assert "arming refused after 3 attempts" in res.reason
    assert "Resolve system health failures first" in res.reason
    # Three ARMs, then one DISARM whose heartbeat confirms it is disarmed (an ARM may take
    # effect late: after any arm command the runner checks rather than assumes).
    assert commands(ap, 400) == [1, 1, 1, 0]
    assert not ap.armed and res.confirmed and res.safe_mode == "disarm"


def _assert_safe(res, ap, mode_cm, name):
    assert res.outcome == "failsafe", res
    assert (res.safe_mode, res.confirmed) == (name, True), res
    assert ap.custom_mode == mode_cm


def test_position_telemetry_stale_requests_and_confirms_hold():
    res, _, ap = fly(script=Script(drop_position_after_s=9.0))
    _assert_safe(res, ap, PX4_HOLD, "AUTO.LOITER")
    assert "telemetry stale" in res.reason and "position" in res.reason


def test_all_telemetry_stale_keeps_a_level_setpoint_flowing_until_hold_is_confirmed():
    res, _, ap = fly(script=Script(drop_all_telemetry_after_s=9.0))
    _assert_safe(res, ap, PX4_HOLD, "AUTO.LOITER")
    assert ap.sp_mask == 7  # the level attitude, not the controller's rates


def test_link_lost_px4_accepts_its_own_rtl_failsafe_when_the_link_returns():
    res, _, ap = fly(script=Script(cut_link_at_s=(9.0, 13.0)))
    assert res.outcome == "link_lost", res
    assert (res.safe_mode, res.confirmed) == ("AUTO.RTL", True)
    assert ap.custom_mode == PX4_RTL  # PX4's offboard-loss failsafe, not fought


def test_link_lost_ardupilot_stays_guided_so_the_runner_requests_brake():
    res, _, ap = fly("ardupilot", Script(cut_link_at_s=(9.0, 13.0)))
    assert res.outcome == "link_lost", res
    assert (res.safe_mode, res.confirmed) == ("BRAKE", True)
    assert ap.custom_mode == AC_BRAKE


def test_link_never_back_gives_up_unconfirmed():
    cfg = replace(CFG, failsafe=FailsafeConfig(link_give_up_s=3.0))
    res, _, _ = fly(script=Script(cut_link_at_s=(9.0, 1e9)), cfg=cfg)
    assert res.outcome == "link_lost" and not res.confirmed
    assert "own failsafe" in res.reason


def test_failing_solver_switches_to_the_fallback_which_completes_the_mission():
    cfg = replace(CFG, fallback="pid")

    def factory(name):
        inner = build_controller("px4" if name == "px4" else name, MODEL, output="rate")
        return FailingController(inner, 3.0) if name == "px4" else inner

    res, runner, _ = fly(cfg=cfg, factory=factory)
    assert res.ok, res
    assert res.stats["fallback_used"]
    assert any("switching to pid" in e for _, e in runner.events)


def test_non_finite_controller_without_a_working_fallback_ends_in_hold():
    def factory(name):
        return FailingController(build_controller("px4", MODEL, output="rate"), 3.0, nan=True)

    res, _, ap = fly(cfg=replace(CFG, fallback="pid"), factory=factory)
    _assert_safe(res, ap, PX4_HOLD, "AUTO.LOITER")
    assert "controller failing" in res.reason
    assert res.stats["fallback_used"]


@pytest.mark.parametrize(
    ("limits", "word"),
    [(LimitsConfig(max_rate_rad_s=7.0), "body rate"), (LimitsConfig(max_rate_rad_s=30.0), "tilt")],
)
def test_rate_or_tilt_beyond_limits_ends_in_hold(limits, word):
    res, _, ap = fly(script=Script(kick_rate_at_s=9.0), cfg=replace(CFG, limits=limits))
    _assert_safe(res, ap, PX4_HOLD, "AUTO.LOITER")
    assert word in res.reason


@pytest.mark.parametrize("kind", ["cylinder", "box"])
def test_geofence_breach_ends_in_hold(kind):
    fence = Geofence(kind=kind, radius_m=1.0, north_m=(-1.0, 1.0), east_m=(-1.0, 1.0))
    res, _, ap = fly(script=Script(push_at=(10.0, 10.0)), cfg=replace(CFG, geofence=fence))
    _assert_safe(res, ap, PX4_HOLD, "AUTO.LOITER")
    assert "geofence" in res.reason


def test_mission_outside_the_geofence_is_refused_at_setup():
    fence = Geofence(kind="cylinder", radius_m=1.0)
    helix = Mission("helix", Helix(), 10.0)
    ap = FakeAutopilot()
    runner = Runner(ap.make_link(), MODEL, helix, replace(CFG, geofence=fence), wall=ap.wall)
    with pytest.raises(ConfigError, match="leaves the geofence"):
        runner.setup()


def test_pilot_mode_change_stops_streaming_at_the_first_heartbeat_showing_it():
    res, _, ap = fly(script=Script(pilot_mode_at=(10.0, PX4_POSCTL)))
    assert res.outcome == "pilot", res
    assert (res.safe_mode, res.confirmed) == ("POSCTL", True)
    assert ap.custom_mode == PX4_POSCTL  # never fought
    _t_hb, _, n_at_hb = next(h for h in ap.hb_log if h[1] == PX4_POSCTL)
    assert ap.sp_count == n_at_hb  # not one setpoint after the heartbeat showing the change
    assert commands(ap, 176) == [0, 0]  # it requested nothing after OFFBOARD


@pytest.mark.slow
def test_ctrl_c_lands_and_a_second_ctrl_c_holds_and_exits():
    def once(r, ap):
        if r.phase == Phase.MISSION and r.interrupts == 0 and not hasattr(r, "_hit"):
            r._hit = True
            r.interrupt()

    res, _, ap = fly(each=once)
    assert res.outcome == "interrupted" and res.safe_mode == "AUTO.LAND" and res.confirmed
    assert not ap.armed

    def twice(r, ap):
        if r.phase == Phase.MISSION and not hasattr(r, "_hit"):
            r._hit = True
            r.interrupt()
        elif r.phase == Phase.LAND and not hasattr(r, "_hit2"):
            r._hit2 = True
            r.interrupt()

    res, _, ap = fly(each=twice)
    assert res.outcome == "interrupted" and res.safe_mode == "AUTO.LOITER"
    assert not res.confirmed
    assert "second Ctrl-C" in res.reason


@pytest.mark.slow
def test_waits_for_the_prearm_checks_before_streaming_and_arming():
    first = {}

    def each(r, ap):
        if ap.sp_count and "t" not in first:
            first["t"] = ap.t

    res, _, ap = fly(script=Script(ready_at_s=20.0), each=each)
    assert res.ok, res
    assert first["t"] >= 20.0
    assert commands(ap, 400) == [0]  # waited for the boot: the first ARM was accepted


def test_already_armed_vehicle_is_not_taken_over():
    ap = FakeAutopilot()
    ap.armed = True
    runner = Runner(ap.make_link(), MODEL, HOVER, CFG, wall=ap.wall)
    runner.setup()
    while runner.step(0.002):
        assert ap.t < 30
    assert runner.result.outcome == "aborted" and "already armed" in runner.result.reason
    assert ap.sp_count == 0


def test_tick_grid_is_100_hz_of_autopilot_time():
    res, runner, _ap = fly()
    assert res.stats["max_tick_interval_s"] == pytest.approx(0.01, abs=0.0011)
    assert runner.grid.period_s == 0.01
    assert not math.isnan(res.stats["latency_median_s"])


def test_progress_is_finite_even_before_any_telemetry_arrives():
    reports: list[dict] = []
    ap = FakeAutopilot("px4", Script(drop_all_telemetry_after_s=0.0))  # heartbeats only
    runner = Runner(ap.make_link(), MODEL, HOVER, CFG, wall=ap.wall, progress=reports.append)
    runner.setup()
    while runner.step(0.002):
        assert ap.t < 120.0
    runner.close()
    assert runner.result.outcome == "aborted", runner.result
    assert len(reports) > 5 and {r["phase"] for r in reports} == {"WAIT_ESTIMATE"}
    assert all(math.isfinite(r["t_s"]) for r in reports)  # was "t -inf s"
