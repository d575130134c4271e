"""Take-off: nothing winds up on the ground, and the yaw turns only once airborne.

GIVEN a vehicle that boots pointing opposite the mission's start heading (ArduCopter SITL's
home heading was -88 deg, the helix starts at +90 deg: a 178 deg turn; a take-off flew it on
the ground and flipped at lift-off), WHEN the runner takes off, THEN the yaw reference stays
where the vehicle points until lift-off and then turns no faster than its rate limit, the
position loop's disturbance observer holds while the vehicle is on the ground, and the
flight completes level.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.frames import wrap_pi
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.flightlog import FlightLog, read_log
from hmmpc_offboard.runtime.missions import Mission, Takeoff
from hmmpc_offboard.runtime.runner import LOG_COLUMNS, Phase, Runner
from hmmpc_offboard.runtime.simlink import InProcessSitl
from hmmpc_offboard.trajectory import Helix
from sim_bridge.bridge import BridgeConfig

ROOT = Path(__file__).resolve().parents[4]
VEHICLE = load_vehicle(ROOT / "configs/vehicles/x500.toml")
MODEL = NominalModel.from_params(VEHICLE)
CFG = RunnerConfig(controller="hmmpc", settle_s=1.0, takeoff_speed_m_s=1.5)
MISSION = Mission("helix", Helix(), 6.0)  # starts heading +90 deg (along its velocity)


def test_the_take_off_yaw_waits_for_lift_off_then_turns_within_its_rate():
    tk = Takeoff(np.zeros(3), np.array([0.0, 0.0, -5.0]), -1.54, 1.57, 1.0, 0.8)
    ts = np.linspace(0.0, 20.0, 4001)
    # On the ground (no lift-off yet) the yaw is held, however long it takes.
    assert all(tk.at(t, None).yaw_rad == -1.54 for t in ts)
    t_air = 2.0
    yaw = np.array([tk.at(t, t_air).yaw_rad for t in ts])
    rate = np.array([tk.at(t, t_air).yaw_rate_rad_s for t in ts])
    assert np.all(yaw[ts <= t_air] == -1.54)
    assert np.max(np.abs(rate)) <= 0.8 + 1e-9
    assert yaw[-1] == pytest.approx(wrap_pi(1.57), abs=1e-9)
    # The take-off ends after both the climb and the turn.
    end = tk.end_s(t_air)
    assert end is not None and end >= t_air + abs(wrap_pi(1.57 + 1.54)) / 0.8
    assert tk.end_s(None) is None
    # The climb itself is the quintic of old: positions unchanged by the yaw plan.
    assert tk.at(1.3, t_air).pos_ned == pytest.approx(tk.climb.at(1.3).pos_ned)


def test_the_take_off_goes_straight_up_and_across_only_once_airborne():
    start = np.array([2.0, 0.0, -5.0])  # the helix's start: 2 m aside, 5 m up
    tk = Takeoff(np.zeros(3), start, 0.0, 0.0, 1.0)
    ts = np.linspace(0.0, 30.0, 3001)
    # Not airborne (however long): the reference only climbs, never moves sideways.
    aside = [np.linalg.norm(tk.at(t, None).pos_ned[:2]) for t in ts]
    assert max(aside) == 0.0
    assert tk.at(30.0, None).pos_ned[2] == pytest.approx(-5.0)
    # Airborne at 1 s: across only after the climb, and the take-off ends at the start.
    refs = [tk.at(t, 1.0) for t in ts]
    climb_done = tk.T
    assert all(
        np.linalg.norm(r.pos_ned[:2]) == 0.0
        for t, r in zip(ts, refs, strict=True)
        if t <= climb_done
    )
    end = tk.end_s(1.0)
    assert end is not None and tk.at(end, 1.0).pos_ned == pytest.approx(start)
    # Continuous where the climb hands over to the move across.
    gap = np.linalg.norm(tk.at(climb_done + 1e-6, 1.0).pos_ned - tk.at(climb_done, 1.0).pos_ned)
    assert gap < 1e-6


@pytest.mark.slow
@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_a_take_off_heading_opposite_the_mission_completes_level(tmp_path, personality):
    params = {"GUID_OPTIONS": 8} if personality == "ardupilot" else None
    cfg = BridgeConfig(personality=personality, seed=2, initial_yaw_rad=math.radians(-88.0))
    sitl = InProcessSitl(VEHICLE, config=cfg, params=params)
    log = FlightLog(tmp_path / "f.csv", LOG_COLUMNS, wall=sitl.wall)
    runner = Runner(sitl.make_link(), MODEL, MISSION, CFG, log=log, wall=sitl.wall)
    d_hats = []
    update = runner._factory

    def factory(name):
        ctrl = update(name)
        inner = ctrl.update

        def spy(state, ref, t):
            out = inner(state, ref, t)
            d_hats.append((runner.phase, runner.track.t_air, ctrl.position.d_hat.copy()))
            return out

        ctrl.update = spy
        return ctrl

    runner._factory = factory
    runner.setup()
    while runner.step(0.002):
        assert sitl.t_s < 180.0, runner.events[-5:]
    runner.close()
    res = runner.result
    assert res is not None and res.outcome == "completed", res
    assert any("lift-off" in e for _, e in runner.events), runner.events
    # On the ground the observer held (it starts at zero after the take-off's reset).
    grounded = [d for ph, t_air, d in d_hats if ph == Phase.TAKEOFF and t_air is None]
    assert grounded and all(np.all(d == 0.0) for d in grounded)
    cols = read_log(tmp_path / "f.csv")
    take = cols["phase"] == int(Phase.TAKEOFF)
    yaw_ref = cols["ref_yaw_rad"][take]
    alt = -(cols["pos_d_m"][take] - cols["pos_d_m"][take][0])
    on_ground = alt < 0.05
    # The yaw reference does not move while the vehicle has not climbed ...
    assert np.ptp(yaw_ref[on_ground]) < 1e-9
    # ... and it gets to the mission's heading in the air, tracked within 20 deg throughout.
    err = np.abs(wrap_pi(cols["yaw_rad"][take] - yaw_ref))
    assert np.nanmax(err) < math.radians(20.0)
    tilt = np.hypot(cols["roll_rad"], cols["pitch_rad"])
    flying = np.isin(cols["phase"], [int(Phase.TAKEOFF), int(Phase.MISSION)])
    assert np.nanmax(tilt[flying]) < math.radians(25.0)
