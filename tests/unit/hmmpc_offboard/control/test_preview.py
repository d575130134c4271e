"""Issue 22: the position MPC's preview, the flatness feed-forward down the cascade and the
limits derived from the airframe."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hmmpc_common.quat import quat_conj, quat_mul
from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.control.attitude import AngleLoop, AngleLoopConfig
from hmmpc_offboard.control.factory import ControllerSpec, build_controller
from hmmpc_offboard.control.flatness import airframe_limits, attitude_rates, limit_force
from hmmpc_offboard.control.mpc import IncrementalMPC, MPCSpec
from hmmpc_offboard.control.position import PositionMPC, PositionMPCConfig
from hmmpc_offboard.evaluation.simulate import simulate
from hmmpc_offboard.model import NominalModel, translational_model, zoh
from hmmpc_offboard.trajectory import Helix
from hmmpc_offboard.types import AttitudeSetpoint, Reference, ReferencePreview, VehicleState

ROOT = Path(__file__).resolve().parents[4]
# The agile settings, off by default until flown on the real autopilots (position.py).
AGILE = PositionMPCConfig(tilt_max_rad=None, preview_horizon=50, rate_feedforward=True)
X500 = load_vehicle(ROOT / "configs/vehicles/x500.toml")


def _model(tw: float = 1.74) -> NominalModel:
    m = NominalModel.from_params(X500)
    return replace(m, max_thrust_n=tw * m.hover_thrust_n)


class Figure8:
    """4 m x 2 m lemniscate of Gerono at a peak speed, 10 m up (the issue's case)."""

    def __init__(self, speed: float) -> None:
        self.w = speed / math.hypot(2.0, 2.0)

    def at(self, t: float) -> Reference:
        w = self.w
        s1, c1, s2, c2 = math.sin(w * t), math.cos(w * t), math.sin(2 * w * t), math.cos(2 * w * t)
        return Reference(
            t_s=t,
            pos_ned=np.array([2 * s1, s2, -10.0]),
            vel_ned=np.array([2 * w * c1, 2 * w * c2, 0.0]),
            acc_ned=np.array([-2 * w * w * s1, -4 * w * w * s2, 0.0]),
            jerk_ned=np.array([-2 * w**3 * c1, -8 * w**3 * c2, 0.0]),
        )


class Previewed:
    """A source whose references carry the preview on the grid the controller asks for."""

    def __init__(self, source, request) -> None:
        self.source, self.request = source, request

    def at(self, t: float) -> Reference:
        ref = self.source.at(t)
        if self.request is None:
            return ref
        dt, n = self.request
        rows = [self.source.at(t + k * dt) for k in range(n)]
        pv = ReferencePreview(
            t, dt, *(np.array([getattr(r, a) for r in rows]) for a in ("pos_ned", "vel_ned",
                                                                        "acc_ned", "yaw_rad"))
        )  # fmt: skip
        return replace(ref, preview=pv)


@pytest.mark.parametrize("tw", [1.5, 1.74, 2.0, 3.0, 6.0, 12.0])
def test_derived_tilt_holds_the_vertical_margin_at_the_thrust_ceiling(tw):
    cfg = AGILE
    lim = airframe_limits(
        _model(tw),
        thrust_max_frac=cfg.thrust_max_frac,
        tilt_max_rad=None,
        vertical_margin=cfg.vertical_margin,
        tilt_cap_rad=cfg.tilt_cap_rad,
    )
    assert 0.0 < lim.tilt_max_rad <= cfg.tilt_cap_rad
    # At the collective ceiling and full tilt, the vertical thrust still holds margin x hover.
    assert cfg.thrust_max_frac * tw * math.cos(lim.tilt_max_rad) >= cfg.vertical_margin - 1e-9
    pos = PositionMPC(_model(tw), AGILE)
    assert pos.tilt_max_rad == pytest.approx(lim.tilt_max_rad)
    # Hover is inside the MPC's input box with room on every side.
    assert np.all(pos.u_min < [0.0, 0.0, 0.0]) and np.all(pos.u_max > [0.0, 0.0, 0.0])


def test_x500_tilt_is_from_its_thrust_to_weight_not_the_old_constant():
    pos = PositionMPC(_model(1.74), replace(AGILE, tilt_cap_rad=1.0))
    assert math.degrees(pos.tilt_max_rad) == pytest.approx(42.7, abs=0.5)
    # The default cap (10 deg below the runner's 50 deg tilt failsafe) binds first.
    assert PositionMPC(_model(1.74), AGILE).tilt_max_rad == PositionMPCConfig().tilt_cap_rad
    assert PositionMPC(_model(1.74), PositionMPCConfig(tilt_max_rad=0.6)).tilt_max_rad == 0.6


def test_limit_force_keeps_the_vertical_part_first():
    t_max, tan_t = 30.0, math.tan(0.7)
    # Asking for far more horizontal force than is left: the vertical part is kept.
    f = limit_force(100.0, -50.0, -20.0, 2.0, t_max, tan_t)
    assert f[2] == pytest.approx(-20.0)
    assert math.sqrt(sum(x * x for x in f)) <= t_max + 1e-9
    assert math.hypot(f[0], f[1]) <= -f[2] * tan_t + 1e-9
    assert f[0] / f[1] == pytest.approx(-2.0)  # direction kept
    # More than the ceiling vertically: clipped to it, nothing left for the horizontal.
    f = limit_force(1.0, 0.0, -40.0, 2.0, t_max, tan_t)
    assert f == pytest.approx((0.0, 0.0, -t_max))
    # Feasible forces pass unchanged.
    assert limit_force(3.0, 4.0, -20.0, 2.0, t_max, tan_t) == (3.0, 4.0, -20.0)


def test_flatness_body_rates_are_the_attitudes_rate_of_change():
    fig, m, g, h = Figure8(4.0), 2.0, 9.80665, 1e-5
    for t in (0.3, 1.1, 2.0):
        qs = []
        for tt in (t, t + h):
            r = fig.at(tt)
            a = r.acc_ned
            f = m * (a - np.array([0.0, 0.0, g]))
            q, _thrust, rates = attitude_rates(*f, 0.0, tuple(r.jerk_ned), 0.0, m)
            qs.append(q)
            if tt == t:
                want = rates
        dq = quat_mul(quat_conj(qs[0]), qs[1])
        omega = 2.0 * np.asarray(dq[1:]) / h * np.sign(dq[0])
        assert omega[:2] == pytest.approx(want[:2], abs=2e-3)


def test_incremental_mpc_input_trajectory_fast_path_is_the_general_path():
    a, b = translational_model()
    ad, bd = zoh(a, b, 0.02)
    spec = MPCSpec(ad, bd, horizon=20, Q=np.ones(6), Rd=0.2, Ru=0.5, u_min=-9.0, u_max=9.0,
                   du_max=1.2)  # fmt: skip
    fast, slow = IncrementalMPC(spec), IncrementalMPC(spec)
    slow._fast = None
    src = Figure8(2.0)
    rows = [src.at(0.5 + 0.02 * k) for k in range(21)]
    x_ref = np.array([np.concatenate([r.pos_ned, r.vel_ned]) for r in rows])
    u_traj = np.array([r.acc_ned for r in rows[:-1]])
    x0 = x_ref[0] + 0.01
    step = [*x0, *u_traj[0], *([0.0] * 15)]  # x0, u_prev, x_ref, u_ref, affine
    u_f, info_f = fast.solve_packed_floats(step, x_ref, u_traj)
    u_s, _ = slow.solve_packed_floats(step, x_ref, u_traj)
    assert info_f.status == "unconstrained_optimum"
    assert u_f == pytest.approx(u_s, abs=1e-9)
    u_g, _ = slow.solve(x0, u_traj[0], x_ref, u_traj)
    assert u_f == pytest.approx(u_g.tolist(), abs=1e-9)
    with pytest.raises(ValueError, match="u_traj"):
        fast.solve_packed_floats(step, x_ref, u_traj[:-1])


def test_position_mpc_asks_for_a_preview_and_falls_back_without_one():
    model = _model()
    pos = PositionMPC(model, AGILE)
    assert pos.preview_request == (0.02, 51)
    assert build_controller("hmmpc", model, position=AGILE).preview_request == (0.02, 51)
    assert build_controller("px4", model).preview_request is None
    assert PositionMPC(model, PositionMPCConfig(preview_horizon=0)).preview_request is None
    # Without a preview the MPC is the extrapolating one, whatever the preview settings.
    src = Helix()
    off = PositionMPC(model, replace(AGILE, preview_horizon=0))
    for k in range(10):
        t = 0.02 * k
        r = src.at(t)
        s = VehicleState(t, pos_ned=r.pos_ned + 0.05, vel_ned=r.vel_ned)
        a, b = pos.update(s, r, t), off.update(s, r, t)
        np.testing.assert_array_equal(a.q_ned_frd, b.q_ned_frd)
    # With one it flies the previewed path (and a preview on another grid is resampled).
    pv_src = Previewed(src, pos.preview_request)
    coarse = Previewed(src, (0.04, 26))
    sp = PositionMPC(model, AGILE).update(s, pv_src.at(0.2), 0.2)
    assert np.isfinite(sp.thrust_n) and sp.rate_ff_frd is not None
    sp2 = PositionMPC(model, AGILE).update(s, coarse.at(0.2), 0.2)
    assert np.allclose(sp.q_ned_frd, sp2.q_ned_frd, atol=1e-3)


@pytest.mark.parametrize("mode", ["hinf", "hmmpc"])
def test_angle_loop_passes_the_body_rate_feed_forward_through(mode):
    loop = AngleLoop(AngleLoopConfig(), mode=mode)
    ff = np.array([0.4, -0.3, 0.1])
    q = np.array([1.0, 0.0, 0.0, 0.0])
    sp = AttitudeSetpoint(q, 20.0, 0.1, ff)
    out = loop.update(VehicleState(0.0, q_ned_frd=q, omega_frd=ff), sp, 0.0)
    # On the reference (no attitude error, already at the feed-forward rates) the setpoint
    # is the feed-forward itself.
    np.testing.assert_allclose(out.omega_frd, ff, atol=1e-9)


@pytest.mark.slow  # two 5 s closed-loop flights
def test_x500_figure8_at_4_m_s_with_preview_tracks_and_8_m_s_is_not_lost():
    model = NominalModel.from_params(X500)
    for speed, bound in ((4.0, 0.05), (8.0, 4.0)):
        ctrl = build_controller("hmmpc", model, position=AGILE)
        src = Previewed(Figure8(speed), ctrl.preview_request)
        res = simulate(ctrl, X500, src, duration_s=5.0, rng=np.random.default_rng(0))
        err = np.linalg.norm(res.pos_ned - res.ref_pos_ned, axis=1)
        assert np.all(np.isfinite(res.pos_ned))
        assert np.sqrt(np.mean(err**2)) < bound, speed
        assert res.pos_ned[:, 2].max() < -5.0  # it stays up


def test_the_agile_defaults():
    # Tilt from the airframe, rate / drag feed-forward, the reference-relative increment
    # weight and a 1 s preview on 10 blocks are the defaults; preview_horizon 0 turns it off.
    cfg = PositionMPCConfig()
    assert cfg.tilt_max_rad is None and (cfg.preview_horizon, cfg.preview_blocks) == (50, 10)
    assert cfg.rate_feedforward and cfg.drag_feedforward and cfg.rd_reference_relative
    assert build_controller("hmmpc", _model()).preview_request == (0.02, 51)
    spec = ControllerSpec("hmmpc", position=replace(cfg, preview_horizon=0))
    assert build_controller(spec, _model()).preview_request is None


def test_the_preview_is_asked_for_only_on_the_position_loops_ticks():
    ctrl = build_controller("hmmpc", _model())
    hover = Reference(0.0, pos_ned=np.array([0.0, 0.0, -5.0]))
    assert ctrl.preview_due(0.0) == (0.02, 51)  # nothing flown yet: the first tick is one
    dt, n = ctrl.preview_due(0.0)
    z = np.zeros((n, 3))
    pv = ReferencePreview(0.0, dt, np.tile(hover.pos_ned, (n, 1)), z, z, np.zeros(n))
    state = VehicleState(0.0, pos_ned=hover.pos_ned)
    ctrl.update(state, Reference(0.0, pos_ned=hover.pos_ned, preview=pv), 0.0)
    asked = [ctrl.preview_due(k * 0.004) is not None for k in range(1, 11)]
    # The angle / rate loops' ticks between (250 Hz) need none; the next 50 Hz tick does.
    assert asked[:4] == [False] * 4 and asked[4]
