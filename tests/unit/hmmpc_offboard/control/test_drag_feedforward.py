"""The position MPC's feed-forward: drag (`PositionMPCConfig.drag_feedforward`): the vehicle
file's body drag fed forward along the reference velocity and taken out of the disturbance
observer's residual, flown on a point mass that has that drag (PX4 SIH's: 1 N s/m on 1 kg)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.control.position import PositionMPC, PositionMPCConfig
from hmmpc_offboard.frames import quat_from_euler
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.types import Reference, VehicleState

ROOT = Path(__file__).resolve().parents[4]
RADIUS_M, SPEED_M_S = 4.0, 3.0


def _model(**drag: tuple[float, float, float]) -> NominalModel:
    model = NominalModel.from_params(load_vehicle(ROOT / "configs/vehicles/px4_sih_quadx.toml"))
    return replace(model, **drag) if drag else model


def _fly(model: NominalModel, cfg: PositionMPCConfig, plant_drag: float) -> tuple[float, float]:
    """A level point mass (body axes = NED) with linear drag ``plant_drag`` N s/m, flown by
    the MPC's acceleration command round a circle at ``SPEED_M_S``. Returns the RMS position
    error and the largest horizontal disturbance estimate over the last 10 s of 20 s."""
    mpc = PositionMPC(model, cfg)
    dt, w = mpc.dt, SPEED_M_S / RADIUS_M
    pos, vel = np.array([RADIUS_M, 0.0, 0.0]), np.array([0.0, SPEED_M_S, 0.0])
    errs, d_max = [], 0.0
    for k in range(round(20.0 / dt)):
        t = k * dt
        c, s = math.cos(w * t), math.sin(w * t)
        ref = Reference(
            t,
            pos_ned=np.array([RADIUS_M * c, RADIUS_M * s, 0.0]),
            vel_ned=np.array([-SPEED_M_S * s, SPEED_M_S * c, 0.0]),
            acc_ned=np.array([-RADIUS_M * w * w * c, -RADIUS_M * w * w * s, 0.0]),
        )
        mpc.update(VehicleState(t, pos.copy(), vel.copy(), quat_from_euler(0.0, 0.0, 0.0)), ref, t)
        if t > 10.0:
            errs.append(np.linalg.norm(pos - ref.pos_ned))
            d_max = max(d_max, float(np.linalg.norm(mpc.d_hat[:2])))
        acc = np.asarray(mpc._u_prev) - plant_drag / model.mass_kg * vel
        pos = pos + dt * vel + 0.5 * dt * dt * acc  # the input held over the tick (ZOH)
        vel = vel + dt * acc
    return float(np.sqrt(np.mean(np.square(errs)))), d_max


def test_known_drag_is_fed_forward_not_estimated() -> None:
    model = _model()
    assert model.drag_linear_n_s_m == (1.0, 1.0, 1.0)  # SIH_KDV
    on, d_on = _fly(model, PositionMPCConfig(drag_feedforward=True), plant_drag=1.0)
    off, d_off = _fly(model, PositionMPCConfig(drag_feedforward=False), plant_drag=1.0)
    # Without it the observer chases 3 m/s^2 of drag turning at 0.75 rad/s and lags it.
    assert d_off > 2.0
    assert off > 0.05
    # With it the observer has (almost) nothing left to estimate and the path is held.
    assert d_on < 0.1
    assert on < 0.2 * off


def test_drag_feedforward_without_drag_in_the_file_changes_nothing() -> None:
    model = _model(drag_linear_n_s_m=(0.0, 0.0, 0.0), drag_quadratic_n_s2_m2=(0.0, 0.0, 0.0))
    on = _fly(model, PositionMPCConfig(drag_feedforward=True), plant_drag=0.0)
    off = _fly(model, PositionMPCConfig(drag_feedforward=False), plant_drag=0.0)
    assert on == off


def test_drag_is_taken_in_the_body_frame() -> None:
    """Quadratic drag only along body x: seen from a vehicle yawed 90 deg, it acts on NED
    east (body x), not on NED north."""
    model = _model(drag_linear_n_s_m=(0.0, 0.0, 0.0), drag_quadratic_n_s2_m2=(0.5, 0.0, 0.0))
    mpc = PositionMPC(model, PositionMPCConfig(drag_feedforward=True))
    state = VehicleState(0.0, np.zeros(3), np.zeros(3), quat_from_euler(0.0, 0.0, math.pi / 2))
    a_n = mpc._drag_acc(state, [2.0, 0.0, 0.0])
    a_e = mpc._drag_acc(state, [0.0, 2.0, 0.0])
    assert np.allclose(a_n, 0.0, atol=1e-12)
    assert np.allclose(a_e, [0.0, -0.5 * 4.0 / model.mass_kg, 0.0])


def test_increment_weight_does_not_damp_the_reference_own_change() -> None:
    """``rd_reference_relative``: on a circle the feed-forward turns every tick; weighing the
    command's change itself makes it lag the feed-forward (a steady error)."""
    model = _model()
    rel, _ = _fly(model, PositionMPCConfig(rd_reference_relative=True), plant_drag=1.0)
    raw, _ = _fly(model, PositionMPCConfig(rd_reference_relative=False), plant_drag=1.0)
    assert rel < 0.7 * raw
