"""The PX4-style loops and the cascade guards in Python floats equal their vector forms bit
for bit (the forms they replaced), edge values (inf, NaN, saturation, signed zeros) too."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.control import cascade as cas
from hmmpc_offboard.control.pid import (
    AttitudeP,
    PositionPID,
    RatePID,
    attitude_from_thrust_vector,
)
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.types import (
    AttitudeSetpoint,
    RateSetpoint,
    Reference,
    TorqueCommand,
    VehicleState,
)

_VEHICLE = Path(__file__).resolve().parents[4] / "configs/vehicles/paper_quad.toml"
_INV = 1.0 / math.radians(400.0) ** 2


def _same(a: object, b: object) -> bool:
    return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True) and np.array_equal(
        np.signbit(np.asarray(a, float)), np.signbit(np.asarray(b, float))
    )


class _OldRate:
    """RatePID.update as a per-axis loop with min/max (the previous form)."""

    def __init__(self, pid: RatePID) -> None:
        self.p = pid
        self.int, self.last, self.t_last, self.acc = [0.0] * 3, None, None, [0.0] * 3

    def update(self, omega_a: np.ndarray, w_sp_a: np.ndarray, t: float) -> list[float]:
        g, p = self.p.gains, self.p
        omega, w_sp = omega_a.tolist(), w_sp_a.tolist()
        dt = 0.0 if self.t_last is None else min(max(t - self.t_last, 0.0), 0.05)
        alpha = dt / (dt + 1.0 / (2 * math.pi * g.dterm_cutoff_hz)) if dt > 0 else 0.0
        out = [0.0] * 3
        for i in range(3):
            if dt > 0 and self.last is not None:
                self.acc[i] += alpha * ((omega[i] - self.last[i]) / dt - self.acc[i])
            err = w_sp[i] - omega[i]
            u = p._kp_l[i] * err + self.int[i] - p._kd_l[i] * self.acc[i]
            if dt > 0:
                f = max(0.0, 1.0 - err * err * _INV)
                self.int[i] = min(
                    max(self.int[i] + f * dt * p._ki_l[i] * err, -g.int_lim), g.int_lim
                )
            out[i] = min(max(u, -1.0), 1.0) * p._tmax_l[i]
        self.last, self.t_last = omega, t
        return out


def test_rate_pid_matches_the_loop_form() -> None:
    rng = np.random.default_rng(0)
    pid = RatePID(np.array([0.4, 0.5, 0.2]))
    old = _OldRate(pid)
    specials = [0.0, -0.0, 1e3, -1e3, math.inf, math.nan, 30.0]
    for k in range(3000):
        omega = rng.normal(0.0, 2.0, 3)
        w_sp = rng.normal(0.0, 8.0, 3)
        if k % 97 == 5:
            omega[k % 3] = specials[k % len(specials)]
        if k % 89 == 7:
            w_sp[(k + 1) % 3] = specials[(k // 3) % len(specials)]
        t = 0.004 * k + (0.01 if k % 50 == 0 else 0.0)
        if k == 1500:  # a restart: everything finite again
            pid.reset()
            old = _OldRate(pid)
        st = VehicleState(t, omega_frd=omega)
        got = pid.update(st, RateSetpoint(w_sp, 5.0), t).tau_frd
        want = old.update(omega, w_sp, t)
        assert _same(got, want), k


def test_attitude_p_matches_min_max() -> None:
    rng = np.random.default_rng(1)
    law = AttitudeP()
    kp, mx = law._kp_l, law._max_l
    from hmmpc_offboard.frames import px4_attitude_error

    for k in range(2000):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q_sp = rng.normal(size=4)
        q_sp /= np.linalg.norm(q_sp)
        ff = [0.0, -0.0, math.nan, 50.0, rng.normal()][k % 5]
        got = law.update(VehicleState(0.0, q_ned_frd=q), AttitudeSetpoint(q_sp, 5.0, ff), 0.0)
        e = px4_attitude_error(q, q_sp, law.gains.yaw_weight).tolist()
        want = [
            min(max(kp[0] * e[0], -mx[0]), mx[0]),
            min(max(kp[1] * e[1], -mx[1]), mx[1]),
            min(max(kp[2] * e[2] + ff, -mx[2]), mx[2]),
        ]
        assert _same(got.omega_frd, want), k


class _OldPosition:
    """PositionPID.update in numpy vectors (the previous form)."""

    def __init__(self, pid: PositionPID) -> None:
        self.p = pid
        self.int, self.t_last = np.zeros(3), None
        self.vel_last, self.acc_f = np.zeros(3), np.zeros(3)

    def update(self, s: VehicleState, ref: Reference, t: float) -> tuple[np.ndarray, float]:
        p, g = self.p, self.p.gains
        dt = 0.0 if self.t_last is None else min(max(t - self.t_last, 0.0), 0.1)
        self.t_last = t
        vel_sp = ref.vel_ned + p._kp * (ref.pos_ned - s.pos_ned)
        vxy = math.hypot(vel_sp[0], vel_sp[1])
        if vxy > g.vel_xy_max_m_s:
            vel_sp[:2] *= g.vel_xy_max_m_s / vxy
        vel_sp[2] = min(max(vel_sp[2], -g.vel_z_max_m_s), g.vel_z_max_m_s)
        err = vel_sp - s.vel_ned
        if dt > 0:
            acc = (s.vel_ned - self.vel_last) / dt
            a = dt / (dt + 1.0 / (2 * math.pi * 5.0))
            self.acc_f += a * (acc - self.acc_f)
        self.vel_last = s.vel_ned.copy()
        acc_sp = ref.acc_ned + p._kpv * err + self.int - p._kdv * self.acc_f
        f = p.model.mass_kg * (acc_sp - p._g_ned)
        f[2] = min(f[2], -p._thrust_min_n)
        q_sp, thrust = attitude_from_thrust_vector(f, ref.yaw_rad, g.tilt_max_rad)
        sat = thrust >= p.model.max_thrust_n
        thrust = min(thrust, p.model.max_thrust_n)
        if dt > 0 and not sat and not p.grounded:
            lim = g.int_acc_max_m_s2
            self.int = np.minimum(np.maximum(self.int + p._kiv * err * dt, -lim), lim)
        return q_sp, thrust


def test_position_pid_matches_the_vector_form() -> None:
    rng = np.random.default_rng(2)
    pid = PositionPID(NominalModel.from_params(load_vehicle(_VEHICLE)))
    old = _OldPosition(pid)
    for k in range(2000):
        t = 0.02 * k
        pos = rng.normal(0.0, 3.0 if k % 7 else 30.0, 3)
        vel = rng.normal(0.0, 2.0, 3)
        ref = Reference(
            t,
            pos_ned=rng.normal(0.0, 3.0, 3),
            vel_ned=rng.normal(0.0, 1.0, 3),
            acc_ned=rng.normal(0.0, 3.0 if k % 11 else 40.0, 3),
            yaw_rad=rng.normal(),
        )
        s = VehicleState(t, pos, vel)
        got = pid.update(s, ref, t)
        q_sp, thrust = old.update(s, ref, t)
        assert _same(got.q_ned_frd, q_sp) and _same(got.thrust_n, thrust), k


_GOOD_STATE = VehicleState(1.0, np.ones(3), np.ones(3), np.array([1.0, 0, 0, 0]), np.ones(3))
_GOOD_REF = Reference(1.0, np.ones(3), np.ones(3), np.ones(3), 0.5, 0.1)


@pytest.mark.parametrize("field", ["t_s", "pos_ned", "vel_ned", "q_ned_frd", "omega_frd"])
@pytest.mark.parametrize("val", [0.0, 1e3, 1e200, math.inf, -math.inf, math.nan, 0.7])
def test_the_combined_input_guard_decides_as_the_separate_ones(field: str, val: float) -> None:
    for ref_field in ["t_s", "pos_ned", "vel_ned", "acc_ned", "yaw_rad", "yaw_rate_rad_s"]:
        kw = {f: getattr(_GOOD_STATE, f) for f in _GOOD_STATE.__slots__}
        x = kw[field]
        kw[field] = val if np.isscalar(x) else np.full(len(x), val)
        s = VehicleState(**kw)
        rkw = {f: getattr(_GOOD_REF, f) for f in _GOOD_REF.__slots__}
        rx = rkw[ref_field]
        rkw[ref_field] = val * 1.1 if np.isscalar(rx) else np.full(len(rx), val)
        r = Reference(**rkw)
        for ss, rr in ((s, _GOOD_REF), (_GOOD_STATE, r), (s, r)):
            want = cas._state_finite(ss) and cas._ref_finite(rr)
            assert cas._inputs_finite(ss, rr) == want


@pytest.mark.parametrize("val", [0.0, 1e3, 1e200, math.inf, -math.inf, math.nan])
def test_the_output_guard_decides_as_the_general_one(val: float) -> None:
    v3, v4 = np.full(3, val), np.array([1.0, val, 0.0, 0.0])
    for cmd in (
        TorqueCommand(v3, 1.0),
        TorqueCommand(np.ones(3), val),
        RateSetpoint(v3, 1.0),
        AttitudeSetpoint(v4, 1.0),
        AttitudeSetpoint(np.array([1.0, 0, 0, 0]), 1.0, val),
        AttitudeSetpoint(np.array([1.0, 0, 0, 0]), val),
        RateSetpoint(np.full(4, val), 1.0),  # an odd length: the general path
        "not a command",
    ):
        assert cas._output_finite(cmd) == cas._finite(cmd)
