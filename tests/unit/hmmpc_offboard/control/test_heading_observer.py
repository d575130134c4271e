"""The position MPC's disturbance observer with a heading-frame part
(`PositionMPCConfig.disturbance_heading_tau_s`): a push fixed in the vehicle's heading frame
(an autopilot's tilt-estimate error) while the heading turns, as on the paper's helix."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.control.position import PositionMPC, PositionMPCConfig
from hmmpc_offboard.frames import quat_from_euler
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.config import load_runner_config
from hmmpc_offboard.types import Reference, VehicleState

ROOT = Path(__file__).resolve().parents[4]
YAW_RATE = 2.0 * math.pi * 0.025  # the paper helix' heading rate, rad/s
PUSH_HEADING = np.array([0.15, -0.10])  # forward, right [m/s^2]: a ~0.018 rad tilt error


def _model() -> NominalModel:
    # The point mass below has no drag: neither has the model (drag feed-forward off).
    model = NominalModel.from_params(load_vehicle(ROOT / "configs/vehicles/px4_sih_quadx.toml"))
    return replace(model, drag_linear_n_s_m=(0.0, 0.0, 0.0))


def _fly(cfg: PositionMPCConfig, yaw_rate: float, t_end: float = 80.0) -> tuple[float, np.ndarray]:
    """A point mass flown by the MPC's acceleration command (ideal attitude), pushed by a
    disturbance fixed in the heading frame while the heading turns at ``yaw_rate``. Returns
    the RMS position error over the last 30 s and the final disturbance estimate (NED)."""
    mpc = PositionMPC(_model(), cfg)
    dt = mpc.dt
    pos, vel = np.zeros(3), np.zeros(3)
    errs = []
    for k in range(round(t_end / dt)):
        t = k * dt
        yaw = yaw_rate * t
        c, s = math.cos(yaw), math.sin(yaw)
        push = np.array([c * PUSH_HEADING[0] - s * PUSH_HEADING[1],
                         s * PUSH_HEADING[0] + c * PUSH_HEADING[1], 0.0])  # fmt: skip
        state = VehicleState(t, pos.copy(), vel.copy(), quat_from_euler(0.0, 0.0, yaw))
        mpc.update(state, Reference(t, yaw_rad=yaw, yaw_rate_rad_s=yaw_rate), t)
        acc = np.asarray(mpc._u_prev) + push  # the commanded acceleration (gravity in it)
        vel = vel + dt * acc
        pos = pos + dt * vel
        if t > t_end - 30.0:
            errs.append(np.linalg.norm(pos[:2]))
    return float(np.sqrt(np.mean(np.square(errs)))), mpc.d_hat.copy()


def test_heading_part_off_is_the_ned_observer_exactly() -> None:
    a, da = _fly(PositionMPCConfig(disturbance_tau_s=3.0), YAW_RATE, t_end=20.0)
    b, db = _fly(PositionMPCConfig(disturbance_tau_s=3.0, disturbance_heading_tau_s=0.0),
                 YAW_RATE, t_end=20.0)  # fmt: skip
    assert a == b and np.array_equal(da, db)


def test_heading_part_takes_out_a_push_that_turns_with_the_vehicle() -> None:
    ned, _ = _fly(PositionMPCConfig(disturbance_tau_s=3.0), YAW_RATE)
    both, d_hat = _fly(PositionMPCConfig(disturbance_tau_s=3.0, disturbance_heading_tau_s=3.0),
                       YAW_RATE)  # fmt: skip
    # The NED-only observer lags the turning push by ~25 deg and leaves centimetres of error.
    assert ned > 0.02
    assert both < 0.2 * ned
    yaw = YAW_RATE * 80.0
    c, s = math.cos(yaw), math.sin(yaw)
    push_now = [
        c * PUSH_HEADING[0] - s * PUSH_HEADING[1],
        s * PUSH_HEADING[0] + c * PUSH_HEADING[1],
    ]
    np.testing.assert_allclose(d_hat[:2], push_now, atol=0.01)
    assert d_hat[2] == 0.0


def test_smoothed_in_their_own_frames_the_parts_still_take_out_the_turning_push() -> None:
    ned, _ = _fly(PositionMPCConfig(disturbance_tau_s=3.0, disturbance_smooth_s=1.0), YAW_RATE)
    both, _ = _fly(PositionMPCConfig(disturbance_tau_s=3.0, disturbance_heading_tau_s=3.0,
                                     disturbance_smooth_s=1.0), YAW_RATE)  # fmt: skip
    assert both < 0.2 * ned


def test_at_a_fixed_heading_both_parts_share_one_push() -> None:
    err, d_hat = _fly(PositionMPCConfig(disturbance_tau_s=3.0, disturbance_heading_tau_s=3.0), 0.0)
    assert err < 0.005
    np.testing.assert_allclose(d_hat[:2], PUSH_HEADING, atol=0.005)


def _command_noise(smooth_s: float) -> tuple[float, np.ndarray]:
    """Hover on a velocity estimate with white noise (0.02 m/s) and a constant push: the
    std of the commanded horizontal acceleration, and the final disturbance estimate."""
    # A soft loop, as hmmpc_px4.toml's: there the observer is much of the command's noise.
    cfg = PositionMPCConfig(disturbance_tau_s=2.0, disturbance_smooth_s=smooth_s,
                            r_acc=(40.0, 40.0, 0.1))  # fmt: skip
    mpc = PositionMPC(_model(), cfg)
    rng = np.random.default_rng(5)
    dt, pos, vel, cmd = mpc.dt, np.zeros(3), np.zeros(3), []
    push = np.array([0.1, -0.05, 0.0])
    for k in range(round(60.0 / dt)):
        t = k * dt
        noisy = vel + np.array([*rng.normal(0.0, 0.02, 2), 0.0])
        mpc.update(VehicleState(t, pos.copy(), noisy), Reference(t), t)
        acc = np.asarray(mpc._u_prev) + push
        vel, pos = vel + dt * acc, pos + dt * (vel + dt * acc)
        if t > 20.0:
            cmd.append(mpc._u_prev[0])
    return float(np.std(cmd)), mpc.d_hat.copy()


def test_smoothing_the_observer_output_calms_the_command_and_keeps_the_estimate() -> None:
    raw, d_raw = _command_noise(0.0)
    calm, d_calm = _command_noise(1.0)
    assert calm < 0.8 * raw
    np.testing.assert_allclose(d_calm[:2], [0.1, -0.05], atol=0.02)
    np.testing.assert_allclose(d_raw[:2], [0.1, -0.05], atol=0.03)


def _observer_noise_and_error(cfg: PositionMPCConfig) -> tuple[float, float]:
    """A point mass in hover flown by the MPC: the std of the disturbance estimate's
    0.3-1 Hz part under velocity-estimate noise there (sines of 1 cm/s), and the RMS
    position error under a slow push (0.02 Hz, 0.1 m/s^2), each on its own."""
    freqs = np.array([0.3, 0.45, 0.6, 0.8, 1.0])
    out = []
    for noisy in (True, False):
        mpc = PositionMPC(_model(), cfg)
        dt, pos, vel, d, err = mpc.dt, np.zeros(3), np.zeros(3), [], []
        for k in range(round(120.0 / dt)):
            t = k * dt
            noise = 0.01 * float(np.sum(np.sin(2.0 * math.pi * freqs * t + freqs))) * noisy
            push = 0.0 if noisy else 0.1 * math.sin(2.0 * math.pi * 0.02 * t)
            state = VehicleState(t, pos.copy(), vel + np.array([noise, 0.0, 0.0]))
            mpc.update(state, Reference(t), t)
            acc = np.asarray(mpc._u_prev) + np.array([push, 0.0, 0.0])
            acc[2] = 0.0
            vel, pos = vel + dt * acc, pos + dt * (vel + dt * acc)
            if t > 60.0:
                d.append(mpc.d_hat[0])
                err.append(pos[0])
        out.append(float(np.std(d)) if noisy else float(np.sqrt(np.mean(np.square(err)))))
    return out[0], out[1]


def test_hmmpc_px4s_two_stage_observer_passes_less_noise_for_the_same_error() -> None:
    """`hmmpc_px4.toml`'s observer: NED 3 s + heading 1.5 s (1 s together at a fixed
    heading), its output smoothed 1 s, against one stage of 2 s (NED 6 s + heading 3 s,
    the design before): about the same low-frequency lag (the time constants' sum) and
    so the same error under a slow push, a third of the estimate's noise power at 0.3-1 Hz
    (where, through the observer, EKF2's position noise became pitch rate PX4's own
    controller does not have)."""
    px4 = load_runner_config(ROOT / "configs/controllers/hmmpc_px4.toml").position.mpc_config()
    assert px4.disturbance_smooth_s > 0.0
    one_stage = PositionMPCConfig(disturbance_tau_s=6.0, disturbance_heading_tau_s=3.0,
                                  r_acc=px4.r_acc, q_pos=px4.q_pos, q_vel=px4.q_vel,
                                  rd_acc=px4.rd_acc)  # fmt: skip
    noise_1, err_1 = _observer_noise_and_error(one_stage)
    noise_2, err_2 = _observer_noise_and_error(px4)
    # Measured: 0.57x the noise (std), the error 1.01x.
    assert noise_2 < 0.65 * noise_1
    assert err_2 < 1.1 * err_1
