"""The runner against the bundled SITL over the simulated (in-memory) MAVLink link.

No sockets, no threads: `InProcessSitl` steps the bridge's SimCore + Endpoint whenever the
runner's transport waits, on simulated time. Both personalities; the failsafes that the
bridge can produce on its own (pilot mode switch, telemetry stopped through the real
SET_MESSAGE_INTERVAL path, link cut, geofence, tilt).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pytest

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.config import Geofence, LimitsConfig, RunnerConfig
from hmmpc_offboard.runtime.missions import Mission
from hmmpc_offboard.runtime.runner import Phase, Runner
from hmmpc_offboard.runtime.simlink import InProcessSitl
from hmmpc_offboard.trajectory import Helix, Hover, Step
from sim_bridge.bridge import BridgeConfig

ROOT = Path(__file__).resolve().parents[4]
VEHICLE = load_vehicle(ROOT / "configs/vehicles/paper_quad.toml")
MODEL = NominalModel.from_params(VEHICLE)
CFG = RunnerConfig(controller="hmmpc", settle_s=1.0, takeoff_speed_m_s=1.5)
HOVER = Mission("hover", Hover((0.0, 0.0, -3.0)), 3.0)


def fly(personality="px4", cfg=CFG, mission=HOVER, params=None, each=None, t_max=150.0):
    if personality == "ardupilot" and params is None:
        params = {"GUID_OPTIONS": 8}
    sitl = InProcessSitl(VEHICLE, config=BridgeConfig(personality=personality, seed=2),
                         params=params)  # fmt: skip
    runner = Runner(sitl.make_link(), MODEL, mission, cfg, wall=sitl.wall)
    runner.setup()
    while runner.step(0.002):
        if each is not None:
            each(runner, sitl)
        assert sitl.t_s < t_max, runner.events[-5:]
    runner.close()
    return runner.result, runner, sitl


def mode_name(runner, sitl):
    return runner.profile.mode_name(sitl.core.autopilot.heartbeat(sitl.t_s)[3])


@pytest.mark.slow
def test_px4_helix_with_hmmpc_completes_and_lands_disarmed():
    res, _runner, sitl = fly(mission=Mission("helix", Helix(), 10.0))
    assert res.ok, res
    assert max(res.mission_rmse_m) < 0.1
    assert res.stats["missed_ticks"] == 0
    assert res.stats["duplicate_acks"] >= 1  # the bridge ACKs DO_SET_MODE twice, as v1.17
    hb = sitl.core.autopilot.heartbeat(sitl.t_s)
    assert not hb[2] & 128  # disarmed


@pytest.mark.parametrize(("personality", "mask"), [("px4", 3), ("ardupilot", 0)])
def test_attitude_output_sends_its_feed_forward_and_the_bridge_reads_it(personality, mask):
    """Over pymavlink an attitude output goes out with the feed-forward its autopilot reads
    (PX4: the yaw rate, mask 3; ArduCopter: the body rates, mask 0), and the bundled SITL
    takes it as the real ones do (`docs/protocol.md`): every setpoint in flight has it."""
    seen: list[tuple[int, object, float]] = []

    def each(runner, sitl):
        sp = sitl.core.autopilot.setpoint
        if runner.phase == Phase.MISSION and sp is not None:
            seen.append((sp.raw_type_mask, sp.rates, sp.yaw_ff))

    cfg = replace(CFG, output="attitude")
    res, runner, _ = fly(personality, cfg=cfg, mission=Mission("helix", Helix(), 4.0), each=each)
    assert res.ok, res
    assert runner.attitude_mask == mask
    assert seen and {m for m, _, _ in seen} == {mask}
    if personality == "px4":
        assert all(r is None and math.isfinite(y) for _, r, y in seen)  # yaw rate alone
        assert max(abs(y) for _, _, y in seen) > 0.1  # the helix turns at 0.157 rad/s
    else:
        assert all(r is not None for _, r, _ in seen)
        assert max(abs(float(r[2])) for _, r, _ in seen) > 0.1


def test_ardupilot_guided_completes_once_guid_options_bit_3_is_set():
    res, runner, sitl = fly("ardupilot")
    assert res.ok, res
    # ArduCopter refuses GUIDED and sends no local position until its EKF origin is set:
    # the runner waits for the estimate, so GUIDED is asked for once, and accepted.
    texts = [e for _, e in runner.events]
    assert not any("requires position" in e for e in texts)
    assert any("EKF3 IMU0 is using GPS" in e for e in texts)
    assert not any("Ready for takeoff" in e for e in texts)
    t_prestream = next(t for t, e in runner.events if e == "phase PRESTREAM")
    assert t_prestream >= sitl.core.autopilot.boot_time_s
    assert sum(e.startswith("request GUIDED") for e in texts) == 1


def test_ardupilot_default_guid_options_is_refused_with_instructions():
    res, _, _ = fly("ardupilot", params={})
    assert res.outcome == "refused" and "GUID_OPTIONS" in res.reason


@pytest.mark.slow
def test_px4_refused_arm_without_gcs_heartbeat_is_reported_not_retried_forever():
    # NAV_DLL_ACT > 0 and our heartbeat announcing an onboard computer, not a GCS.
    sitl = InProcessSitl(VEHICLE, config=BridgeConfig(seed=2), params={"NAV_DLL_ACT": 2})
    cfg = replace(CFG, failsafe=replace(CFG.failsafe, prearm_timeout_s=15.0))
    runner = Runner(sitl.make_link(heartbeat_type="onboard"), MODEL, HOVER, cfg, wall=sitl.wall)
    res = runner.run()
    assert res.outcome == "refused", res
    assert "pre-arm checks did not pass within 15 s" in res.reason
    assert "TEMPORARILY_REJECTED" in res.reason  # the one probe ARM
    assert "ground control" in res.reason  # ... and what the autopilot said
    assert sitl.t_s < 60  # bounded: boot + 15 s, then it gives up
    # PX4 said it three ways: the health-check EVENT, its "Preflight Fail" text twin and
    # Commander's refusal (EVENT + chunked STATUSTEXT); each text is logged once.
    said = [e for _, e in runner.events if e.startswith("autopilot: ")]
    assert said.count("autopilot: No connection to the ground control station") == 1
    assert said.count("autopilot: Preflight Fail: No connection to the ground control station") == 1
    assert said.count("autopilot: Arming denied: Resolve system health failures first") == 1


@pytest.mark.slow
def test_pilot_mode_switch_hands_over_at_once():
    def each(r, sitl):
        if r.phase == Phase.MISSION and not hasattr(r, "_done"):
            r._done = True
            # what a GCS's DO_SET_MODE does inside the autopilot: AUTO.LOITER
            sitl.core.autopilot.command(sitl.t_s, 176, (1.0, 4.0, 3.0, 0, 0, 0, 0))

    res, runner, sitl = fly(each=each)
    assert res.outcome == "pilot" and res.safe_mode == "AUTO.LOITER" and res.confirmed
    assert mode_name(runner, sitl) == "AUTO.LOITER"


@pytest.mark.slow
def test_position_stream_stopped_triggers_the_stale_failsafe_and_hold():
    def each(r, sitl):
        if r.phase == Phase.MISSION and not hasattr(r, "_done"):
            r._done = True
            r.link.set_message_interval(32, 0)  # LOCAL_POSITION_NED off
            r._pending_odom = True
        elif getattr(r, "_pending_odom", False) and r.link._pending[511].done:
            r._pending_odom = False
            r.link.set_message_interval(331, 0)  # and ODOMETRY

    res, runner, sitl = fly(each=each)
    assert res.outcome == "failsafe" and res.confirmed, res
    assert "telemetry stale" in res.reason
    assert mode_name(runner, sitl) == "AUTO.LOITER"


def test_link_cut_px4_goes_rtl_by_itself_and_the_runner_accepts_it():
    def each(r, sitl):
        if r.phase == Phase.MISSION and not hasattr(r, "_cut"):
            r._cut = sitl.t_s
            sitl.client_end.drop_rx = sitl.client_end.drop_tx = True
        elif hasattr(r, "_cut") and sitl.t_s - r._cut > 4.0:
            sitl.client_end.drop_rx = sitl.client_end.drop_tx = False

    res, runner, sitl = fly(each=each)
    assert res.outcome == "link_lost" and res.confirmed, res
    assert res.safe_mode == "AUTO.RTL" == mode_name(runner, sitl)


def test_geofence_breach_holds():
    # origin "local": the fence (radius 2 m around the take-off point) cannot be checked
    # before flight, and the transition to (4, 0) crosses it.
    far = Mission("far", Hover((4.0, 0.0, -3.0)), 3.0, origin="local")
    res, runner, sitl = fly(cfg=replace(CFG, geofence=Geofence(radius_m=2.0)), mission=far)
    assert res.outcome == "failsafe" and res.confirmed and "geofence" in res.reason, res
    assert mode_name(runner, sitl) == "AUTO.LOITER"


@pytest.mark.slow
def test_tilt_beyond_the_limit_holds():
    step = Mission("step", Step((0, 0, -3.0), (4.0, 0, -3.0), 1.0), 5.0)
    res, runner, sitl = fly(cfg=replace(CFG, limits=LimitsConfig(max_tilt_deg=8.0)), mission=step)
    assert res.outcome == "failsafe" and res.confirmed and "tilt" in res.reason, res
    assert mode_name(runner, sitl) == "AUTO.LOITER"


@pytest.mark.slow
def test_ardupilot_link_cut_stays_guided_so_the_runner_requests_brake():
    def each(r, sitl):
        if r.phase == Phase.MISSION and not hasattr(r, "_cut"):
            r._cut = sitl.t_s
            sitl.client_end.drop_rx = sitl.client_end.drop_tx = True
        elif hasattr(r, "_cut") and sitl.t_s - r._cut > 5.0:
            sitl.client_end.drop_rx = sitl.client_end.drop_tx = False

    res, runner, sitl = fly("ardupilot", each=each)
    assert res.outcome == "link_lost" and res.confirmed, res
    assert res.safe_mode == "BRAKE" == mode_name(runner, sitl)
