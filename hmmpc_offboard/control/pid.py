"""PX4-style cascade baseline: position P / velocity PID -> attitude + thrust; quaternion P
-> body-rate setpoint; rate K-PID (D on the measurement, limited integrator) -> torques.

Mirrors PX4's ``PositionControl``, ``AttitudeControl`` and ``RateControl``
(docs/paper-notes.md#baselines): gains carry PX4's parameter names in their docs and
normalised-torque units for the rate loop (torque = normalised output x per-axis torque
authority from the mixer).

Conventions: NED/FRD, ``q_ned_frd`` [w, x, y, z], SI units; thrust in newtons along -z_FRD.
Pure: no clocks (``t`` is an argument), no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hmmpc_common.configschema import param
from hmmpc_offboard.frames import px4_attitude_error, quat_from_rot
from hmmpc_offboard.model import NominalModel, thrust_bounds
from hmmpc_offboard.types import (
    AttitudeSetpoint,
    RateSetpoint,
    Reference,
    TorqueCommand,
    VehicleState,
    slot_constructor,
)

__all__ = [
    "AttitudeP",
    "AttitudePGains",
    "PositionPID",
    "PositionPIDGains",
    "RatePID",
    "RatePIDGains",
    "attitude_from_thrust_vector",
]


# The loops' outputs built without the frozen dataclasses' per-field ``object.__setattr__``
# (`slot_constructor`): positional, every field given. They run every control tick.
_make_att_sp = slot_constructor(AttitudeSetpoint)
_make_rate_sp = slot_constructor(RateSetpoint)
_make_torque = slot_constructor(TorqueCommand)


def attitude_from_thrust_vector(
    f_ned: np.ndarray, yaw: float, tilt_max_rad: float
) -> tuple[np.ndarray, float]:
    """Desired attitude (``q_ned_frd``) and collective thrust (N) from a desired force vector
    in NED, as PX4's ``bodyzToAttitude``: body z opposite the force, heading from yaw,
    tilt limited to ``tilt_max_rad`` (the vertical component wins).

    In Python floats (it runs on every position-loop tick): the same IEEE operations, in the
    same order, as the vector form ``zb = -f / |f|``, ``x_b = y_c x zb / |.|``,
    ``y_b = zb x x_b``, ``R = [x_b y_b zb]``, ``thrust = -f . zb``."""
    f0, f1, f2 = np.asarray(f_ned, dtype=float).tolist()
    return _attitude_from_force(f0, f1, f2, yaw, tilt_max_rad)


def _attitude_from_force(
    f0: float, f1: float, f2: float, yaw: float, tilt_max_rad: float
) -> tuple[np.ndarray, float]:
    """`attitude_from_thrust_vector` on the force's three floats."""
    norm = math.sqrt(f0**2 + f1**2 + f2**2)
    # Thrust acts along -z_FRD, so the body z axis (in NED) points opposite the force.
    if norm < 1e-6:
        z0, z1, z2 = 0.0, 0.0, 1.0
    else:
        z0, z1, z2 = -f0 / norm, -f1 / norm, -f2 / norm
    if z2 < math.cos(tilt_max_rad):
        horiz = math.hypot(z0, z1)
        s = math.sin(tilt_max_rad) / max(horiz, 1e-9)
        z0, z1, z2 = z0 * s, z1 * s, math.cos(tilt_max_rad)
    y0, y1, y2 = -math.sin(yaw), math.cos(yaw), 0.0
    x0, x1, x2 = y1 * z2 - y2 * z1, y2 * z0 - y0 * z2, y0 * z1 - y1 * z0  # y_c x zb
    nx = math.sqrt(x0**2 + x1**2 + x2**2)
    if nx < 1e-6:
        x0, x1, x2 = math.cos(yaw), math.sin(yaw), 0.0
    else:
        x0, x1, x2 = x0 / nx, x1 / nx, x2 / nx
    b0, b1, b2 = z1 * x2 - z2 * x1, z2 * x0 - z0 * x2, z0 * x1 - z1 * x0  # y_b = zb x x_b
    rot = np.array([[x0, b0, z0], [x1, b1, z1], [x2, b2, z2]])
    thrust = max(0.0, -(f0 * z0 + f1 * z1 + f2 * z2))
    return quat_from_rot(rot), thrust


@dataclass(frozen=True, kw_only=True)
class PositionPIDGains:
    """PX4 ``MPC_*`` defaults (v1.14+)."""

    xy_p: float = param(0.95, lo=0.0, hi=10.0, unit="1/s", doc="MPC_XY_P")
    z_p: float = param(1.0, lo=0.0, hi=10.0, unit="1/s", doc="MPC_Z_P")
    xy_vel_p: float = param(1.8, lo=0.0, hi=20.0, unit="1/s", doc="MPC_XY_VEL_P_ACC")
    xy_vel_i: float = param(0.4, lo=0.0, hi=20.0, unit="1/s^2", doc="MPC_XY_VEL_I_ACC")
    xy_vel_d: float = param(0.2, lo=0.0, hi=5.0, unit="-", doc="MPC_XY_VEL_D_ACC")
    z_vel_p: float = param(4.0, lo=0.0, hi=30.0, unit="1/s", doc="MPC_Z_VEL_P_ACC")
    z_vel_i: float = param(2.0, lo=0.0, hi=30.0, unit="1/s^2", doc="MPC_Z_VEL_I_ACC")
    z_vel_d: float = param(0.0, lo=0.0, hi=5.0, unit="-", doc="MPC_Z_VEL_D_ACC")
    vel_xy_max_m_s: float = param(12.0, lo=0.1, hi=30.0, unit="m/s", doc="MPC_XY_VEL_MAX")
    vel_z_max_m_s: float = param(3.0, lo=0.1, hi=10.0, unit="m/s", doc="MPC_Z_VEL_MAX_UP")
    tilt_max_rad: float = param(0.785, lo=0.05, hi=1.4, unit="rad", doc="MPC_TILTMAX_AIR")
    int_acc_max_m_s2: float = param(3.0, lo=0.0, hi=20.0, unit="m/s^2")
    thrust_min_frac: float = param(0.05, lo=0.0, hi=0.5, unit="-", doc="MPC_THR_MIN")


class PositionPID:
    """Position P -> velocity PID -> thrust vector -> attitude + collective thrust."""

    def __init__(self, model: NominalModel, gains: PositionPIDGains | None = None) -> None:
        self.model = model
        self.gains = g = gains or PositionPIDGains()
        self._kp = np.array([g.xy_p, g.xy_p, g.z_p])
        self._kpv = np.array([g.xy_vel_p, g.xy_vel_p, g.z_vel_p])
        self._kiv = np.array([g.xy_vel_i, g.xy_vel_i, g.z_vel_i])
        self._kdv = np.array([g.xy_vel_d, g.xy_vel_d, g.z_vel_d])
        self._g_ned = np.array([0.0, 0.0, model.gravity_m_s2])
        self._kp_l, self._kpv_l = self._kp.tolist(), self._kpv.tolist()
        self._kiv_l, self._kdv_l = self._kiv.tolist(), self._kdv.tolist()
        self._g_l = self._g_ned.tolist()
        bounds = thrust_bounds(
            model, g.thrust_min_frac, None, keys=("position_pid.thrust_min_frac", "")
        )
        self._thrust_min_n = bounds.min_n
        self.design_notes = bounds.notes
        self.reset()

    def reset(self) -> None:
        # Floats (see `update`).
        self._int = [0.0, 0.0, 0.0]
        self._t_last: float | None = None
        self._vel_last = [0.0, 0.0, 0.0]
        self._acc_f = [0.0, 0.0, 0.0]
        self.grounded = False

    def set_grounded(self, grounded: bool) -> None:
        """On the ground the velocity integrator holds (`Cascade.set_grounded`)."""
        self.grounded = grounded

    def update(self, state: VehicleState, ref: Reference, t: float) -> AttitudeSetpoint:
        # Per axis in Python floats: the same IEEE operations, in the same order, as the
        # vector form (vel_sp = v_ref + kp (p_ref - p), err = vel_sp - v, a_f += a (dv / dt
        # - a_f), acc_sp = a_ref + kpv err + int - kdv a_f, f = m (acc_sp - g)); on
        # 3-vectors numpy's per-call overhead is many times the arithmetic.
        g = self.gains
        t_last = self._t_last
        dt = 0.0 if t_last is None else min(max(t - t_last, 0.0), 0.1)
        self._t_last = t
        kp0, kp1, kp2 = self._kp_l
        rp0, rp1, rp2 = ref.pos_ned.tolist()
        rv0, rv1, rv2 = ref.vel_ned.tolist()
        p0, p1, p2 = state.pos_ned.tolist()
        v0, v1, v2 = vel = state.vel_ned.tolist()
        s0 = rv0 + kp0 * (rp0 - p0)
        s1 = rv1 + kp1 * (rp1 - p1)
        s2 = rv2 + kp2 * (rp2 - p2)
        vxy = math.hypot(s0, s1)
        if vxy > g.vel_xy_max_m_s:
            scale = g.vel_xy_max_m_s / vxy
            s0, s1 = s0 * scale, s1 * scale
        s2 = min(max(s2, -g.vel_z_max_m_s), g.vel_z_max_m_s)
        e0, e1, e2 = s0 - v0, s1 - v1, s2 - v2
        af0, af1, af2 = self._acc_f
        if dt > 0:
            l0, l1, l2 = self._vel_last
            a = dt / (dt + 1.0 / (2 * math.pi * 5.0))  # 5 Hz low-pass, as PX4's vel deriv
            af0 += a * ((v0 - l0) / dt - af0)
            af1 += a * ((v1 - l1) / dt - af1)
            af2 += a * ((v2 - l2) / dt - af2)
            self._acc_f = [af0, af1, af2]
        self._vel_last = vel
        ra0, ra1, ra2 = ref.acc_ned.tolist()
        kv0, kv1, kv2 = self._kpv_l
        kd0, kd1, kd2 = self._kdv_l
        i0, i1, i2 = self._int
        g0, g1, g2 = self._g_l
        m = self.model.mass_kg
        f0 = m * ((ra0 + kv0 * e0 + i0 - kd0 * af0) - g0)
        f1 = m * ((ra1 + kv1 * e1 + i1 - kd1 * af1) - g1)
        f2 = m * ((ra2 + kv2 * e2 + i2 - kd2 * af2) - g2)
        t_max = self.model.max_thrust_n
        f2 = min(f2, -self._thrust_min_n)
        q_sp, thrust = _attitude_from_force(f0, f1, f2, ref.yaw_rad, g.tilt_max_rad)
        saturated = thrust >= t_max
        thrust = min(thrust, t_max)
        if dt > 0 and not saturated and not self.grounded:
            # min(max(.)) is np.minimum(np.maximum(.)) on floats, NaN and signed zeros too.
            lo, hi = -g.int_acc_max_m_s2, g.int_acc_max_m_s2
            ki0, ki1, ki2 = self._kiv_l
            self._int = [
                min(max(i0 + ki0 * e0 * dt, lo), hi),
                min(max(i1 + ki1 * e1 * dt, lo), hi),
                min(max(i2 + ki2 * e2 * dt, lo), hi),
            ]
        return _make_att_sp(q_sp, thrust, ref.yaw_rate_rad_s, None)


@dataclass(frozen=True, kw_only=True)
class AttitudePGains:
    roll_p: float = param(6.5, lo=0.0, hi=20.0, unit="1/s", doc="MC_ROLL_P")
    pitch_p: float = param(6.5, lo=0.0, hi=20.0, unit="1/s", doc="MC_PITCH_P")
    yaw_p: float = param(2.8, lo=0.0, hi=10.0, unit="1/s", doc="MC_YAW_P")
    yaw_weight: float = param(
        0.4,
        lo=0.0,
        hi=1.0,
        doc="MC_YAW_WEIGHT: how much of a large yaw error the reduced attitude keeps "
        "(1: none de-prioritised); yaw_p stays the small-error gain",
    )
    rollrate_max_rad_s: float = param(3.84, lo=0.1, hi=30.0, unit="rad/s", doc="MC_ROLLRATE_MAX")
    pitchrate_max_rad_s: float = param(3.84, lo=0.1, hi=30.0, unit="rad/s")
    yawrate_max_rad_s: float = param(3.49, lo=0.1, hi=30.0, unit="rad/s", doc="MC_YAWRATE_MAX")


class AttitudeP:
    """Quaternion P attitude law -> body-rate setpoint (PX4 ``AttitudeControl``: the reduced
    attitude first, then ``yaw_weight`` of the yaw, `hmmpc_common.quat.px4_attitude_error`)."""

    def __init__(self, gains: AttitudePGains | None = None) -> None:
        self.gains = gains or AttitudePGains()
        g = self.gains
        # PX4's compensation of the weight (`setProportionalGain`).
        yaw_gain = g.yaw_p / g.yaw_weight if g.yaw_weight > 1e-4 else g.yaw_p
        self._kp = np.array([g.roll_p, g.pitch_p, yaw_gain])
        self._max = np.array([g.rollrate_max_rad_s, g.pitchrate_max_rad_s, g.yawrate_max_rad_s])
        self._kp_l, self._max_l = self._kp.tolist(), self._max.tolist()
        self._yaw_w = g.yaw_weight

    def reset(self) -> None:
        """Stateless: nothing to reset."""

    def update(self, state: VehicleState, sp: AttitudeSetpoint, t: float) -> RateSetpoint:
        ex, ey, ez = px4_attitude_error(state.q_ned_frd, sp.q_ned_frd, self._yaw_w).tolist()
        kr, kq, ky = self._kp_l
        mr, mq, my = self._max_l
        # min(max(x, -m), m) written out (`_SAT`): the builtins' exact choice, NaN included.
        x, y, z = kr * ex, kq * ey, ky * ez + sp.yaw_rate_ff_rad_s
        x = -mr if -mr > x else x
        y = -mq if -mq > y else y
        z = -my if -my > z else z
        rate = [mr if mr < x else x, mq if mq < y else y, my if my < z else z]
        return _make_rate_sp(np.array(rate), sp.thrust_n)


@dataclass(frozen=True, kw_only=True)
class RatePIDGains:
    """PX4 ``MC_*RATE_*`` defaults in normalised torque units."""

    roll_p: float = param(0.15, lo=0.0, hi=2.0, doc="MC_ROLLRATE_P")
    roll_i: float = param(0.2, lo=0.0, hi=5.0, doc="MC_ROLLRATE_I")
    roll_d: float = param(0.003, lo=0.0, hi=0.1, doc="MC_ROLLRATE_D")
    pitch_p: float = param(0.15, lo=0.0, hi=2.0, doc="MC_PITCHRATE_P")
    pitch_i: float = param(0.2, lo=0.0, hi=5.0, doc="MC_PITCHRATE_I")
    pitch_d: float = param(0.003, lo=0.0, hi=0.1, doc="MC_PITCHRATE_D")
    yaw_p: float = param(0.2, lo=0.0, hi=2.0, doc="MC_YAWRATE_P")
    yaw_i: float = param(0.1, lo=0.0, hi=5.0, doc="MC_YAWRATE_I")
    yaw_d: float = param(0.0, lo=0.0, hi=0.1, doc="MC_YAWRATE_D")
    int_lim: float = param(0.3, lo=0.0, hi=1.0, doc="MC_RR_INT_LIM (normalised)")
    dterm_cutoff_hz: float = param(30.0, lo=1.0, hi=500.0, unit="Hz", doc="IMU_DGYRO_CUTOFF")


_INV_400DEG2 = 1.0 / math.radians(400.0) ** 2
# _SAT: the per-tick loops clamp with conditional expressions instead of min/max calls.
# CPython's two-argument max(a, b) is ``b if b > a else a`` and min(a, b) is
# ``b if b < a else a`` (the first argument wins ties and NaN comparisons), so
# ``lo if lo > x else x`` is max(x, lo) and ``hi if hi < y else y`` is min(y, hi) exactly.


class RatePID:
    """K-PID on body rates -> body torques (N m): normalised output x torque authority.

    The derivative acts on the filtered measured angular acceleration (not the error), so
    setpoint steps do not kick; the integrator is clamped to ``int_lim``.
    """

    def __init__(self, torque_max_nm: np.ndarray, gains: RatePIDGains | None = None) -> None:
        self.gains = g = gains or RatePIDGains()
        self.torque_max_nm = np.asarray(torque_max_nm, float)
        self._kp = np.array([g.roll_p, g.pitch_p, g.yaw_p])
        self._ki = np.array([g.roll_i, g.pitch_i, g.yaw_i])
        self._kd = np.array([g.roll_d, g.pitch_d, g.yaw_d])
        self._kp_l, self._ki_l, self._kd_l = self._kp.tolist(), self._ki.tolist(), self._kd.tolist()
        self._tmax_l = self.torque_max_nm.tolist()
        self.reset()

    def reset(self) -> None:
        self._int = [0.0, 0.0, 0.0]
        self._omega_last: list[float] | None = None
        self._t_last: float | None = None
        self._accel = [0.0, 0.0, 0.0]

    def update(self, state: VehicleState, sp: RateSetpoint, t: float) -> TorqueCommand:
        # Scalar arithmetic, the three axes written out: on 3-vectors numpy's per-call
        # overhead is ~10x the arithmetic, and this runs every tick of the PX4-style
        # baseline. Per axis, in this order: the D-term low-pass, u = P + I - D, the
        # integrator step (PX4 shrinks its gain as the error grows, i_factor, against
        # windup) and the normalised saturation x torque authority.
        o0, o1, o2 = omega = state.omega_frd.tolist()
        s0, s1, s2 = sp.omega_frd.tolist()
        t_last = self._t_last
        dt = 0.0 if t_last is None else min(max(t - t_last, 0.0), 0.05)
        a0, a1, a2 = self._accel
        i0, i1, i2 = self._int
        kp0, kp1, kp2 = self._kp_l
        kd0, kd1, kd2 = self._kd_l
        if dt > 0:
            last = self._omega_last
            if last is not None:
                alpha = dt / (dt + 1.0 / (2 * math.pi * self.gains.dterm_cutoff_hz))
                l0, l1, l2 = last
                a0 += alpha * ((o0 - l0) / dt - a0)
                a1 += alpha * ((o1 - l1) / dt - a1)
                a2 += alpha * ((o2 - l2) / dt - a2)
                self._accel = [a0, a1, a2]
        e0, e1, e2 = s0 - o0, s1 - o1, s2 - o2
        u0 = kp0 * e0 + i0 - kd0 * a0
        u1 = kp1 * e1 + i1 - kd1 * a1
        u2 = kp2 * e2 + i2 - kd2 * a2
        # Clamps as conditional expressions (`_SAT`).
        if dt > 0:
            lim = self.gains.int_lim
            nlim = -lim
            ki0, ki1, ki2 = self._ki_l
            f0 = 1.0 - e0 * e0 * _INV_400DEG2  # PX4's i_factor = max(0, f)
            f1 = 1.0 - e1 * e1 * _INV_400DEG2
            f2 = 1.0 - e2 * e2 * _INV_400DEG2
            i0 = i0 + (f0 if f0 > 0.0 else 0.0) * dt * ki0 * e0
            i1 = i1 + (f1 if f1 > 0.0 else 0.0) * dt * ki1 * e1
            i2 = i2 + (f2 if f2 > 0.0 else 0.0) * dt * ki2 * e2
            i0 = nlim if nlim > i0 else i0
            i1 = nlim if nlim > i1 else i1
            i2 = nlim if nlim > i2 else i2
            self._int = [
                lim if lim < i0 else i0,
                lim if lim < i1 else i1,
                lim if lim < i2 else i2,
            ]
        u0 = -1.0 if -1.0 > u0 else u0
        u1 = -1.0 if -1.0 > u1 else u1
        u2 = -1.0 if -1.0 > u2 else u2
        tm0, tm1, tm2 = self._tmax_l
        out = [
            (1.0 if 1.0 < u0 else u0) * tm0,
            (1.0 if 1.0 < u1 else u1) * tm1,
            (1.0 if 1.0 < u2 else u2) * tm2,
        ]
        self._omega_last = omega
        self._t_last = t
        return _make_torque(np.array(out), sp.thrust_n)
