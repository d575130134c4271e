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
from hmmpc_offboard.frames import quat_error_xyz, quat_from_rot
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


def _clip(x: np.ndarray, lo: np.ndarray | float, hi: np.ndarray | float) -> np.ndarray:
    # np.clip's Python wrapper dominates on 3-vectors; the raw ufuncs are ~5x cheaper.
    return np.minimum(np.maximum(x, lo), hi)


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
        bounds = thrust_bounds(
            model, g.thrust_min_frac, None, keys=("position_pid.thrust_min_frac", "")
        )
        self._thrust_min_n = bounds.min_n
        self.design_notes = bounds.notes
        self.reset()

    def reset(self) -> None:
        self._int = np.zeros(3)
        self._t_last: float | None = None
        self._vel_last = np.zeros(3)
        self._acc_f = np.zeros(3)
        self.grounded = False

    def set_grounded(self, grounded: bool) -> None:
        """On the ground the velocity integrator holds (`Cascade.set_grounded`)."""
        self.grounded = grounded

    def update(self, state: VehicleState, ref: Reference, t: float) -> AttitudeSetpoint:
        g = self.gains
        dt = 0.0 if self._t_last is None else min(max(t - self._t_last, 0.0), 0.1)
        self._t_last = t
        vel_sp = ref.vel_ned + self._kp * (ref.pos_ned - state.pos_ned)
        vxy = math.hypot(vel_sp[0], vel_sp[1])
        if vxy > g.vel_xy_max_m_s:
            vel_sp[:2] *= g.vel_xy_max_m_s / vxy
        vel_sp[2] = min(max(vel_sp[2], -g.vel_z_max_m_s), g.vel_z_max_m_s)
        err = vel_sp - state.vel_ned
        if dt > 0:
            acc = (state.vel_ned - self._vel_last) / dt
            a = dt / (dt + 1.0 / (2 * math.pi * 5.0))  # 5 Hz low-pass, as PX4's vel deriv
            self._acc_f += a * (acc - self._acc_f)
        self._vel_last = state.vel_ned.copy()
        acc_sp = ref.acc_ned + self._kpv * err + self._int - self._kdv * self._acc_f
        f = self.model.mass_kg * (acc_sp - self._g_ned)
        t_max = self.model.max_thrust_n
        f[2] = min(f[2], -self._thrust_min_n)
        q_sp, thrust = attitude_from_thrust_vector(f, ref.yaw_rad, g.tilt_max_rad)
        saturated = thrust >= t_max
        thrust = min(thrust, t_max)
        if dt > 0 and not saturated and not self.grounded:
            self._int = _clip(
                self._int + self._kiv * err * dt, -g.int_acc_max_m_s2, g.int_acc_max_m_s2
            )
        return _make_att_sp(q_sp, thrust, ref.yaw_rate_rad_s)


@dataclass(frozen=True, kw_only=True)
class AttitudePGains:
    roll_p: float = param(6.5, lo=0.0, hi=20.0, unit="1/s", doc="MC_ROLL_P")
    pitch_p: float = param(6.5, lo=0.0, hi=20.0, unit="1/s", doc="MC_PITCH_P")
    yaw_p: float = param(2.8, lo=0.0, hi=10.0, unit="1/s", doc="MC_YAW_P")
    rollrate_max_rad_s: float = param(3.84, lo=0.1, hi=30.0, unit="rad/s", doc="MC_ROLLRATE_MAX")
    pitchrate_max_rad_s: float = param(3.84, lo=0.1, hi=30.0, unit="rad/s")
    yawrate_max_rad_s: float = param(3.49, lo=0.1, hi=30.0, unit="rad/s", doc="MC_YAWRATE_MAX")


class AttitudeP:
    """Quaternion P attitude law -> body-rate setpoint (PX4 ``AttitudeControl``, without the
    reduced-attitude yaw de-prioritisation, which matters only for large yaw errors)."""

    def __init__(self, gains: AttitudePGains | None = None) -> None:
        self.gains = gains or AttitudePGains()
        g = self.gains
        self._kp = np.array([g.roll_p, g.pitch_p, g.yaw_p])
        self._max = np.array([g.rollrate_max_rad_s, g.pitchrate_max_rad_s, g.yawrate_max_rad_s])
        self._kp_l, self._max_l = self._kp.tolist(), self._max.tolist()

    def reset(self) -> None:
        """Stateless: nothing to reset."""

    def update(self, state: VehicleState, sp: AttitudeSetpoint, t: float) -> RateSetpoint:
        ex, ey, ez = quat_error_xyz(state.q_ned_frd, sp.q_ned_frd)
        kr, kq, ky = self._kp_l
        mr, mq, my = self._max_l
        rate = [
            min(max(kr * ex, -mr), mr),
            min(max(kq * ey, -mq), mq),
            min(max(ky * ez + sp.yaw_rate_ff_rad_s, -my), my),
        ]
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
        # Scalar arithmetic per axis: on 3-vectors numpy's per-call overhead is ~10x the
        # arithmetic, and this runs every tick of the PX4-style baseline.
        g = self.gains
        omega = state.omega_frd.tolist()
        w_sp = sp.omega_frd.tolist()
        dt = 0.0 if self._t_last is None else min(max(t - self._t_last, 0.0), 0.05)
        acc = self._accel
        integ = self._int
        last = self._omega_last
        alpha = dt / (dt + 1.0 / (2 * math.pi * g.dterm_cutoff_hz)) if dt > 0 else 0.0
        lim = g.int_lim
        kp, ki, kd, tmax = self._kp_l, self._ki_l, self._kd_l, self._tmax_l
        out = [0.0, 0.0, 0.0]
        for i in range(3):
            if dt > 0 and last is not None:
                acc[i] += alpha * ((omega[i] - last[i]) / dt - acc[i])
            err = w_sp[i] - omega[i]
            u = kp[i] * err + integ[i] - kd[i] * acc[i]
            if dt > 0:
                # PX4 shrinks the integrator gain as the error grows (i_factor) against windup
                i_factor = max(0.0, 1.0 - err * err * _INV_400DEG2)
                integ[i] = min(max(integ[i] + i_factor * dt * ki[i] * err, -lim), lim)
            out[i] = min(max(u, -1.0), 1.0) * tmax[i]
        self._omega_last = omega
        self._t_last = t
        return _make_torque(np.array(out), sp.thrust_n)
