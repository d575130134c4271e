"""Controller loops: limits hold in closed loop, fallbacks are taken, outputs stay finite."""

import math

import numpy as np
import pytest

from hmmpc_offboard.control.attitude import AngleLoop, AngleLoopConfig
from hmmpc_offboard.control.factory import CONTROLLERS, build_controller
from hmmpc_offboard.control.rate import RateMPC, RateMPCConfig
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.evaluation.simulate import TorquePulses, simulate
from hmmpc_offboard.frames import quat_from_euler
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.trajectory import Helix, Step
from hmmpc_offboard.types import (
    AttitudeSetpoint,
    RateSetpoint,
    Reference,
    TorqueCommand,
    VehicleState,
)


@pytest.fixture(scope="module")
def model(paper_params):
    return NominalModel.from_params(paper_params)


def _finite(cmd):
    vec = {TorqueCommand: "tau_frd", RateSetpoint: "omega_frd", AttitudeSetpoint: "q_ned_frd"}
    return bool(np.all(np.isfinite(getattr(cmd, vec[type(cmd)])))) and math.isfinite(cmd.thrust_n)


@pytest.mark.parametrize("name", CONTROLLERS)
@pytest.mark.parametrize("output", ["torque", "rate", "attitude"])
def test_no_controller_outputs_non_finite_values(name, output, model):
    if name == "adrc" and output == "rate":
        with pytest.raises(ConfigError, match="no body-rate output"):
            build_controller(name, model, output=output)
        return
    ctrl = build_controller(name, model, output=output)
    ref = Reference(t_s=0.0, pos_ned=np.array([0.0, 0.0, -5.0]))
    bad_states = [
        VehicleState(t_s=0.0, pos_ned=np.array([np.nan, 0.0, -5.0])),
        VehicleState(t_s=0.004, q_ned_frd=np.array([np.nan] * 4)),
        VehicleState(t_s=0.008, omega_frd=np.array([np.inf, 0.0, 0.0])),
        VehicleState(t_s=0.012, vel_ned=np.array([1e308, -1e308, 0.0])),
    ]
    for st in bad_states:
        assert _finite(ctrl.update(st, ref, st.t_s))
    bad_ref = Reference(t_s=0.02, pos_ned=np.array([0.0, np.nan, 0.0]), yaw_rad=np.nan)
    good = VehicleState(t_s=0.02, pos_ned=np.array([0.0, 0.0, -5.0]))
    for k in range(30):
        t = 0.02 + 0.004 * k
        assert _finite(ctrl.update(good, bad_ref if k % 3 == 0 else ref, t))
    assert ctrl.rejected_input_count == len(bad_states) + 10
    # the loops were never poisoned: a vehicle 1 m below the reference is told to climb
    low = VehicleState(t_s=1.0, pos_ned=np.array([0.0, 0.0, -4.0]))
    for k in range(60):
        ctrl.update(low, ref, 1.0 + 0.004 * k)
    assert ctrl.attitude_sp.thrust_n > model.hover_thrust_n


def test_angle_loop_falls_back_to_hinf_law_when_solver_is_capped():
    loop = AngleLoop(AngleLoopConfig(max_iter=1, mpc_form="prestabilised"), mode="hmmpc")
    st = VehicleState(t_s=0.0, q_ned_frd=quat_from_euler(0.2, -0.1, 0.0))
    sp = AttitudeSetpoint(q_ned_frd=np.array([1.0, 0, 0, 0]), thrust_n=6.8)
    out = loop.update(st, sp, 0.0)
    assert loop.fallback_count == 1
    assert loop.last_info.fallback and not loop.last_info.ok
    x = np.concatenate([-np.array([-0.2, 0.1, 0.0]), np.zeros(3)])
    expected = np.clip(-loop.design.k_hinf @ x, -loop.rate_max, loop.rate_max)
    # the small-angle state of a 0.2/-0.1 rad ZYX attitude is close to [0.2, -0.1, ~0.01]
    assert out.omega_frd == pytest.approx(expected, abs=0.15)
    assert np.any(np.abs(out.omega_frd) > 0.1)  # it did act, not zero


def test_angle_mpc_matches_hinf_law_direction_when_solved():
    loop = AngleLoop(mode="hmmpc")
    st = VehicleState(t_s=0.0, q_ned_frd=quat_from_euler(0.05, 0.0, 0.0))
    sp = AttitudeSetpoint(q_ned_frd=np.array([1.0, 0, 0, 0]), thrust_n=6.8)
    for k in range(5):
        out = loop.update(st, sp, 0.004 * k)
    assert loop.last_info.ok
    assert out.omega_frd[0] < -0.05  # rolls back towards level


def test_rate_mpc_falls_back_and_stays_within_torque_limits(model):
    # A 10 rad/s rate error saturates the torque bounds, so the QP must run; one
    # iteration cannot solve it and the LQR fallback acts, still within the limits.
    rate = RateMPC(model, RateMPCConfig(max_iter=1))
    w = np.array([10.0, -10.0, 5.0])
    out = rate.update(VehicleState(t_s=0.0, omega_frd=w), RateSetpoint(np.zeros(3), 6.8), 0.0)
    assert rate.fallback_count == 1 and rate.last_info.fallback
    gyro = np.abs(np.cross(w, model.inertia_kg_m2 * w))
    assert np.all(np.abs(out.tau_frd) <= rate.tau_max + gyro + 1e-12)
    assert np.all(np.abs(out.tau_frd - np.cross(w, model.inertia_kg_m2 * w)) > 0.1 * rate.tau_max)


def test_rate_mpc_skips_the_qp_only_when_no_limit_binds(model):
    rate = RateMPC(model)
    small = VehicleState(t_s=0.0, omega_frd=np.array([0.05, -0.05, 0.02]))
    rate.update(small, RateSetpoint(np.zeros(3), 6.8), 0.0)
    assert rate.last_info.status == "unconstrained_optimum"
    big = VehicleState(t_s=0.004, omega_frd=np.array([10.0, -10.0, 5.0]))
    rate.update(big, RateSetpoint(np.zeros(3), 6.8), 0.004)
    assert rate.last_info.status in ("solved", "solved_inaccurate")


@pytest.mark.parametrize("name", ["hmmpc", "mpc", "hinf"])
def test_limits_respected_in_closed_loop(name, paper_params, model):
    ctrl = build_controller(name, model)
    pulses = TorquePulses(((1.0, 0.5, (0.08, -0.08, 0.03), (0.0, 0.0, 0.0)),))
    res = simulate(
        ctrl,
        paper_params,
        Step(end_ned=(3.0, -2.0, -6.0), t_step_s=0.2),
        duration_s=4.0,
        rng=np.random.default_rng(0),
        disturbance=pulses,
    )
    att = ctrl.attitude
    assert np.all(np.abs(res.omega_sp_frd) <= att.rate_max + 1e-9)
    tau_lim = ctrl.rate.tau_max
    gyro = np.abs(np.cross(res.omega_frd, model.inertia_kg_m2 * res.omega_frd))
    assert np.all(np.abs(res.tau_cmd_nm) <= tau_lim + gyro + 1e-9)
    tilt = np.degrees(
        np.arccos(
            np.clip(1 - 2 * (res.q_sp_ned_frd[:, 1] ** 2 + res.q_sp_ned_frd[:, 2] ** 2), -1, 1)
        )
    )
    assert tilt.max() <= np.degrees(ctrl.position.tilt_max_rad) + 1e-6
    assert abs(res.pos_ned[-1, 0] - 3.0) < 0.3


@pytest.mark.parametrize("name", CONTROLLERS)
def test_every_controller_tracks_the_helix(name, paper_params, model):
    ctrl = build_controller(name, model)
    res = simulate(ctrl, paper_params, Helix(), duration_s=10.0, rng=np.random.default_rng(1))
    assert np.all(res.position_rmse_m() < 0.1), res.position_rmse_m()


def _summed_afresh(pulses: TorquePulses, t: float) -> tuple[np.ndarray, np.ndarray]:
    f, tau = np.zeros(3), np.zeros(3)
    for t0, dur, tq, fo in pulses.pulses:
        if t0 <= t < t0 + dur:
            tau += tq
            f += fo
    return f, tau


def test_torque_pulses_reuse_equals_summing_afresh():
    # Overlapping pulses, edges on and off the query grid: the cached interval arrays are
    # bit for bit the sums the old per-call loop made, and read-only.
    pulses = TorquePulses(
        (
            (0.1, 0.3, (0.1, -0.2, 0.3), (1.0, 0.0, -0.5)),
            (0.3, 0.25, (-0.05, 0.07, -0.0), (0.0, 2.0, 0.0)),
            (0.9, 0.004, (0.2, 0.2, 0.2), (0.0, 0.0, 0.0)),
        )
    )
    times = [k * 0.004 for k in range(300)] + [0.1, 0.4, 0.3, 0.55, 0.9, 0.904, 0.0, 1e9]
    for t in times:
        f, tau = pulses.wrench(t)
        f_ref, tau_ref = _summed_afresh(pulses, t)
        assert f.tobytes() == f_ref.tobytes() and tau.tobytes() == tau_ref.tobytes(), t
        assert not f.flags.writeable and not tau.flags.writeable


def test_slot_constructor_builds_the_same_frozen_value():
    from hmmpc_offboard.types import Reference, SolveInfo, TorqueCommand, slot_constructor

    p, v = np.array([1.0, 2.0, 3.0]), np.array([0.1, 0.2, 0.3])
    j = np.zeros(3)
    ref = slot_constructor(Reference)(0.5, p, v, v, 0.2, 0.1, j, None)
    assert ref == Reference(0.5, p, v, v, 0.2, 0.1, j) or ref.pos_ned is p
    assert (ref.t_s, ref.yaw_rad, ref.yaw_rate_rad_s, ref.acc_ned is v) == (0.5, 0.2, 0.1, True)
    cmd = slot_constructor(TorqueCommand)(v, 4.0)
    assert type(cmd) is TorqueCommand and cmd.tau_frd is v and cmd.thrust_n == 4.0
    with pytest.raises(AttributeError):
        cmd.thrust_n = 1.0  # type: ignore[misc]
    assert slot_constructor(SolveInfo)("solved", True, 3, 1e-5, False) == SolveInfo(
        "solved", True, 3, 1e-5, False
    )
