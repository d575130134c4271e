"""Ground truth in the runtime: decoded, logged and scored, never used for control.

GIVEN the bundled SITL on the in-memory link (no sockets) and ``ground_truth = true``, WHEN
the runner flies, THEN the log carries ``truth_*`` columns from HIL_STATE_QUATERNION mapped
into the local frame through HOME_POSITION, `RunResult.truth_rmse_m` scores the true
trajectory, and corrupting the truth changes nothing the runner sends.
"""

from __future__ import annotations

import math
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as ml

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.mavlink.decode import GroundTruth, HomePosition, decode
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.flightlog import FlightLog, read_log
from hmmpc_offboard.runtime.missions import Mission
from hmmpc_offboard.runtime.runner import LOG_COLUMNS, Phase, Runner
from hmmpc_offboard.runtime.simlink import InProcessSitl
from hmmpc_offboard.trajectory import Helix
from sim_bridge.bridge import BridgeConfig
from sim_bridge.link import ned_to_geo

ROOT = Path(__file__).resolve().parents[4]
VEHICLE = load_vehicle(ROOT / "configs/vehicles/paper_quad.toml")
MODEL = NominalModel.from_params(VEHICLE)
CFG = RunnerConfig(controller="hmmpc", settle_s=1.0, takeoff_speed_m_s=1.5, ground_truth=True)
MISSION = Mission("helix", Helix(), 4.0)


def test_decode_hil_state_quaternion_to_si_and_into_the_local_frame():
    pos = np.array([3.0, -4.0, -10.0])
    lat, lon, alt = ned_to_geo(pos)
    m = ml.MAVLink_hil_state_quaternion_message(
        2_500_000, (0.0, 1.0, 0.0, 0.0), 0.1, 0.2, 0.3, lat, lon, round(alt * 1000),
        150, -20, 5, 480, 500, 0, -102, 1000,
    )  # fmt: skip
    g = decode(m)
    assert isinstance(g, GroundTruth)
    assert g.t_s == 2.5
    assert g.vel_ned == pytest.approx([1.5, -0.2, 0.05])
    assert g.accel_ned_m_s2 == pytest.approx([0.0, -1.0003, 9.80665], abs=1e-3)  # mG -> m/s^2
    assert g.true_airspeed_m_s == 5.0
    h_lat, h_lon, h_alt = ned_to_geo(np.zeros(3))
    home = decode(
        ml.MAVLink_home_position_message(
            h_lat, h_lon, round(h_alt * 1000), 0.0, 0.0, 0.0, (1, 0, 0, 0), 0, 0, 0, 0
        )
    )
    assert isinstance(home, HomePosition)
    # degE7 resolution: ~1.1 cm north, ~0.8 cm east at the SITL home.
    assert g.local_ned(home) == pytest.approx(pos, abs=0.012)
    # A home elsewhere in the local frame shifts the mapping with it.
    home2 = HomePosition(home.lat_deg, home.lon_deg, home.alt_m, np.array([1.0, 2.0, 0.5]))
    assert g.local_ned(home2) == pytest.approx(pos + np.array([1.0, 2.0, 0.5]), abs=0.012)


def fly(cfg: RunnerConfig, log_path: Path | None = None, corrupt_truth: bool = False):
    sitl = InProcessSitl(VEHICLE, config=BridgeConfig(seed=5))
    if corrupt_truth:
        honest = sitl.core.truth

        def lying():
            g = honest()
            yaw90 = np.array([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])
            off = np.array([5.0, -3.0, 1.0])
            return replace(g, pos_ned=g.pos_ned + off, vel_ned=g.vel_ned + 2.0,
                           q_ned_frd=yaw90, omega_frd=g.omega_frd + 1.0)  # fmt: skip

        sitl.core.truth = lying
    link = sitl.make_link()
    sent: list[tuple] = []
    send = link.send_attitude_target

    def record(target, t_ms):
        sent.append((t_ms, target))
        return send(target, t_ms)

    link.send_attitude_target = record
    log = FlightLog(log_path, LOG_COLUMNS, wall=sitl.wall) if log_path else None
    runner = Runner(link, MODEL, MISSION, cfg, log=log, wall=sitl.wall)
    runner.setup()
    while runner.step(0.002):
        assert sitl.t_s < 120.0, runner.events[-5:]
    runner.close()
    return runner.result, runner, sent


@pytest.mark.slow
def test_runner_logs_and_scores_the_true_trajectory(tmp_path):
    res, runner, _ = fly(CFG, tmp_path / "f.csv")
    assert res.ok, res
    assert runner.truth.samples > 500
    # The bridge stamps its truth as PX4 SIH does (time_usec = 0): aligned on arrival.
    assert res.stats["truth_stamped_on_arrival"] == runner.truth.samples
    assert res.stats["truth_mission_samples"] > 0.9 * res.stats["mission_samples"]
    assert res.truth_rmse_m is not None and max(res.truth_rmse_m) < 0.1
    cols = read_log(tmp_path / "f.csv")
    mission = cols["phase"] == int(Phase.MISSION)
    truth = np.stack([cols[f"truth_pos_{a}_m"][mission] for a in "ned"], axis=1)
    est = np.stack([cols[f"pos_{a}_m"][mission] for a in "ned"], axis=1)
    assert np.isfinite(truth).all()
    # The estimate carries a correlated ~1 cm error: close to, but not, the truth.
    diff = np.linalg.norm(truth - est, axis=1)
    assert 0.001 < np.median(diff) < 0.06
    assert np.isfinite(cols["truth_err_m"][mission]).all()
    assert np.isfinite(cols["truth_vel_n_m_s"][mission]).all()


@pytest.mark.slow
def test_control_uses_only_the_estimate_never_the_truth():
    honest, _, sent_a = fly(CFG)
    lying, _, sent_b = fly(CFG, corrupt_truth=True)
    assert honest.ok and lying.ok
    # Truth 5 m off, wrong velocity, attitude and rates: every setpoint is bit-identical.
    assert len(sent_a) == len(sent_b) > 1000
    assert sent_a == sent_b
    assert honest.mission_rmse_m == lying.mission_rmse_m
    # ... while the truth-based score does see the lie.
    assert np.linalg.norm(lying.truth_rmse_m) > 5.0 > 50 * np.linalg.norm(honest.truth_rmse_m)


@pytest.mark.slow
def test_without_ground_truth_nothing_is_requested_and_the_columns_stay_empty(tmp_path):
    cfg = replace(CFG, ground_truth=False)
    res, runner, _ = fly(cfg, tmp_path / "f.csv")
    assert res.ok and res.truth_rmse_m is None and runner.truth.samples == 0
    cols = read_log(tmp_path / "f.csv")
    assert np.isnan(cols["truth_pos_n_m"]).all()


def test_truth_without_a_time_of_its_own_decodes_with_nan_time():
    mav = ml.MAVLink(None, srcSystem=1, srcComponent=1)
    m = ml.MAVLink_hil_state_quaternion_message(
        0, (1.0, 0.0, 0.0, 0.0), 0, 0, 0, 0, 0, 584000, 0, 0, 0, 0, 0, 0, 0, 0
    )
    m.pack(mav)
    g = decode(m)
    assert isinstance(g, GroundTruth) and math.isnan(g.t_s)
