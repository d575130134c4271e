"""The emulated autopilot's inner loops: PX4's quaternion attitude P (`AttitudeControl`), its
rate PID (`RateControl`), a cascaded position / velocity controller for the automatic modes
and SET_POSITION_TARGET, and the normalised-thrust map (`ThrustCurve`, PX4's THR_MDL_FAC curve).
ArduCopter's own loops for its personality: its attitude controller's body-rate input
(`ArduAttitudeControl`, with `sqrt_controller`), AC_PID's rate PID (`ArduRateControl`) and
AP_MotorsMatrix's torque scale (`ardupilot_torque_per_unit`).
Pure; NED / FRD, quaternion [w, x, y, z] body -> world, SI units.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from hmmpc_common.quat import cross3 as _cross
from hmmpc_common.quat import px4_attitude_error
from hmmpc_common.quat import quat_conj as _qconj
from hmmpc_common.quat import quat_from_rot as _quat_from_rotmat
from hmmpc_common.quat import quat_mul as _qmul
from hmmpc_common.quat import rot_from_quat as _rotmat
from hmmpc_common.vehicle import VehicleParams
from sim_bridge.sensors import Estimate

# --- small quaternion helpers (wxyz, body -> world) ---------------------------------------------


# --- thrust normalisation -------------------------------------------------------------------------


class ThrustCurve:
    """Normalised collective thrust u in [0, 1] <-> newtons.

    PX4's thrust model: relative thrust = (1 - f) u + f u^2 of the vehicle's maximum
    (f = THR_MDL_FAC, 0 = linear). The same curve stands in for ArduPilot's MOT_THST_EXPO.
    """

    def __init__(self, max_thrust_n: float, factor: float = 0.0) -> None:
        self.max_thrust_n = max_thrust_n
        self.factor = factor

    def to_newtons(self, u: float) -> float:
        u = min(max(u, 0.0), 1.0)
        f = self.factor
        return ((1.0 - f) * u + f * u * u) * self.max_thrust_n

    def to_norm(self, thrust_n: float) -> float:
        rel = min(max(thrust_n / self.max_thrust_n, 0.0), 1.0)
        f = self.factor
        if f < 1e-9:
            return rel
        # Solve f u^2 + (1 - f) u - rel = 0 for the positive root.
        return (-(1.0 - f) + math.sqrt((1.0 - f) ** 2 + 4.0 * f * rel)) / (2.0 * f)


def px4_torque_per_unit(matrix: np.ndarray, w2_max: float) -> np.ndarray:
    """Body torque (N m, FRD) one unit of PX4's normalised torque command produces, per axis.

    PX4's control allocator inverts the rotors' effectiveness (torque per unit motor
    command) and rescales the inverse's columns (``ControlAllocationPseudoInverse::
    updateControlAllocationMatrixScale``): roll and pitch share the scale
    ``sqrt(|col|^2 / (n / 2))`` (the larger of the two), yaw is scaled by its column's
    largest entry. A unit command therefore yields ``1 / scale`` N m, more than hover's
    symmetric authority on a quad X (2.83 vs 1.96 N m roll on SIH's quad): the rate loop's
    real gain. ``matrix``: [T; tau] per rotor speed squared; a unit motor command is
    ``w2_max`` (SIH's thrust is linear in the command).
    """
    eff = matrix[1:, :] * w2_max  # torque per unit motor command, (3, n)
    mix = np.linalg.pinv(eff)  # (n, 3)
    rp = [
        math.sqrt(float(mix[:, k] @ mix[:, k]) / (np.count_nonzero(np.abs(mix[:, k]) > 1e-9) / 2))
        for k in (0, 1)
    ]
    scale = np.array([max(rp), max(rp), float(np.max(mix[:, 2]))])
    return 1.0 / scale


# --- inner loops (PX4 AttitudeControl / RateControl) ----------------------------------------------


class AttitudeControl:
    """PX4's quaternion attitude P controller with reduced-attitude yaw de-prioritisation.

    `update` returns the body-rate setpoint (rad/s, FRD) for attitude ``q`` towards ``qd``,
    plus the world-z yaw-rate feed-forward, clamped to the rate limits.
    """

    def __init__(self) -> None:
        self.gain = np.array([6.5, 6.5, 2.8])
        self.yaw_weight = 0.4
        self.rate_limit = np.deg2rad([220.0, 220.0, 200.0])

    def update(self, q: np.ndarray, qd: np.ndarray, yawspeed_ff: float = 0.0) -> np.ndarray:
        rate_sp = px4_attitude_error(q, qd, self.yaw_weight) * self.gain
        if self.yaw_weight > 1e-4:
            # PX4 compensates the weight in the yaw gain (`setProportionalGain`): MC_YAW_P
            # is the small-error yaw gain whatever MC_YAW_WEIGHT is.
            rate_sp[2] /= min(self.yaw_weight, 1.0)
        if math.isfinite(yawspeed_ff):
            # Feed-forward about world z, expressed in the body frame.
            rate_sp = rate_sp + _rotmat(q)[2, :] * yawspeed_ff
        return np.clip(rate_sp, -self.rate_limit, self.rate_limit)


class RateController(Protocol):
    """What the bridge needs from a rate controller (PID here; the paper's MPC elsewhere)."""

    def reset(self) -> None: ...

    def update(
        self,
        rate: np.ndarray,
        rate_sp: np.ndarray,
        angular_accel: np.ndarray,
        dt: float,
        landed: bool,
    ) -> np.ndarray:
        """Body torque command, normalised to [-1, 1] per axis."""
        ...


class RateControl:
    """PX4's rate PID: u = P e + I int(e) - D d(rate)/dt + FF rate_sp, normalised torque.

    Derivative on the measurement (angular acceleration, not error) so setpoint steps do not
    kick; the integrator is limited per axis, shrinks its gain at large errors (PX4's
    ``i_factor``) and is frozen while landed so it cannot wind up against the ground. The
    yaw torque is low-passed (first order, ``yaw_tq_cutoff_hz``: PX4's MC_YAW_TQ_CUTOFF,
    2 Hz by default, against rotor-acceleration torque): it is most of the yaw loop's lag.
    """

    def __init__(self) -> None:
        self.p = np.array([0.15, 0.15, 0.2])
        self.i = np.array([0.2, 0.2, 0.1])
        self.d = np.array([0.003, 0.003, 0.0])
        self.ff = np.zeros(3)
        self.int_lim = np.array([0.3, 0.3, 0.3])
        self.yaw_tq_cutoff_hz = 2.0  # <= 0: no filter
        self.integral = np.zeros(3)
        self._yaw_tq = 0.0

    def reset(self) -> None:
        self.integral = np.zeros(3)
        self._yaw_tq = 0.0

    def update(
        self,
        rate: np.ndarray,
        rate_sp: np.ndarray,
        angular_accel: np.ndarray,
        dt: float,
        landed: bool,
    ) -> np.ndarray:
        err = rate_sp - rate
        torque = self.p * err + self.integral - self.d * angular_accel + self.ff * rate_sp
        if not landed:
            i_factor = np.clip(1.0 - (err / math.radians(400.0)) ** 2, 0.0, 1.0)
            self.integral = np.clip(
                self.integral + i_factor * self.i * err * dt, -self.int_lim, self.int_lim
            )
        if self.yaw_tq_cutoff_hz > 0.0 and dt > 0.0:
            # PX4's AlphaFilter: alpha = dt / (dt + 1 / (2 pi fc)).
            a = dt / (dt + 1.0 / (2.0 * math.pi * self.yaw_tq_cutoff_hz))
            self._yaw_tq += a * (float(torque[2]) - self._yaw_tq)
            torque[2] = self._yaw_tq
        return np.clip(torque, -1.0, 1.0)


class _PositionControl:
    """Cascaded P position / PID velocity control -> desired acceleration (NED, m/s^2)."""

    def __init__(self) -> None:
        self.kp = np.array([0.95, 0.95, 1.0])
        self.kv = np.array([1.8, 1.8, 4.0])
        self.ki = np.array([0.4, 0.4, 2.0])
        self.int = np.zeros(3)

    def reset(self) -> None:
        self.int = np.zeros(3)

    def update(
        self,
        est: Estimate,
        pos_sp: np.ndarray | None,
        vel_sp: np.ndarray | None,
        acc_ff: np.ndarray | None,
        dt: float,
        vmax_xy: float,
        vmax_up: float,
        vmax_dn: float,
        freeze_int: bool,
    ) -> np.ndarray:
        vel_cmd = np.zeros(3) if vel_sp is None else np.array(vel_sp, float)
        if pos_sp is not None:
            vel_cmd = vel_cmd + self.kp * (pos_sp - est.pos_ned)
        nxy = math.hypot(vel_cmd[0], vel_cmd[1])
        if nxy > vmax_xy > 0.0:
            vel_cmd[:2] *= vmax_xy / nxy
        vel_cmd[2] = min(max(vel_cmd[2], -vmax_up), vmax_dn)
        err = vel_cmd - est.vel_ned
        if not freeze_int:
            self.int = np.clip(self.int + self.ki * err * dt, -3.0, 3.0)
        acc = self.kv * err + self.int
        if acc_ff is not None:
            acc = acc + acc_ff
        return acc


# --- ArduCopter's inner loops (AC_AttitudeControl, AC_PID) ----------------------------------------
#
# ArduCopter's structure, modelled from its source (libraries/AC_AttitudeControl, AC_PID,
# AP_Math/control.cpp) and default parameters; nothing here is fitted. Body rates sent in
# GUIDED are not a rate setpoint there: they are acceleration-limited (ATC_ACCEL_*_MAX) into
# a target angular velocity, which is integrated into an attitude target; the attitude
# error through a square-root P controller (ATC_ANG_*_P) plus the target angular velocity
# as feed-forward (ATC_RATE_FF_ENAB) is the rate PID's setpoint.


def _quat_from_rotvec(v: np.ndarray) -> np.ndarray:
    """Unit quaternion of the rotation vector ``v`` (axis * angle, rad)."""
    angle = math.sqrt(float(v @ v))
    if angle < 1e-12:
        return np.array([1.0, 0.5 * v[0], 0.5 * v[1], 0.5 * v[2]]) / math.sqrt(
            1.0 + 0.25 * angle * angle
        )
    s = math.sin(0.5 * angle) / angle
    return np.array([math.cos(0.5 * angle), s * v[0], s * v[1], s * v[2]])


def _rotvec_from_quat(q: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, rad, angle in [0, pi]) of a unit quaternion."""
    if q[0] < 0.0:
        q = -q
    s = math.sqrt(float(q[1:] @ q[1:]))
    if s < 1e-12:
        return 2.0 * q[1:]
    return q[1:] * (2.0 * math.atan2(s, q[0]) / s)


def sqrt_controller(error: float, p: float, accel_max: float, dt: float) -> float:
    """ArduPilot's square-root controller: ``p * error`` near zero, and beyond
    ``accel_max / p^2`` the rate that stops at the target under ``accel_max`` (rate^2 =
    2 accel (|e| - linear / 2), continuous with the linear part); never more than closes
    the error in one ``dt``. ``accel_max <= 0``: linear."""
    if accel_max <= 0.0:
        out = error * p
    elif p == 0.0:
        out = math.copysign(math.sqrt(2.0 * accel_max * abs(error)), error)
    else:
        linear = accel_max / (p * p)
        if abs(error) > linear:
            out = math.copysign(math.sqrt(2.0 * accel_max * (abs(error) - 0.5 * linear)), error)
        else:
            out = error * p
    if dt > 0.0:
        out = min(max(out, -abs(error) / dt), abs(error) / dt)
    return out


def inv_sqrt_controller(rate: float, p: float, accel_max: float) -> float:
    """The error for which `sqrt_controller` asks ``rate`` (its inverse, ``dt`` = 0)."""
    if accel_max > 0.0 and p == 0.0:
        return rate * rate / (2.0 * accel_max)
    if accel_max <= 0.0:
        return rate / p if p != 0.0 else 0.0
    if abs(rate) < accel_max / p:
        return rate / p
    linear = accel_max / (p * p)
    return math.copysign(0.5 * linear + rate * rate / (2.0 * accel_max), rate)


def lowpass_alpha(dt: float, cutoff_hz: float) -> float:
    """ArduPilot's first-order low-pass step (``calc_lowpass_alpha_dt``); 1 (no filter) at
    cutoff <= 0."""
    if cutoff_hz <= 0.0 or dt <= 0.0:
        return 1.0
    return dt / (dt + 1.0 / (2.0 * math.pi * cutoff_hz))


def ardupilot_torque_per_unit(matrix: np.ndarray, w2_max: float) -> np.ndarray:
    """Body torque (N m, FRD) one unit of ArduCopter's roll / pitch / yaw output produces.

    AP_MotorsMatrix gives each motor a factor per axis proportional to its lever (roll:
    its right offset, pitch: its forward offset, yaw: +-1 by spin direction) and scales the
    factors so the largest is 0.5 (``normalise_rpy_factors``); a unit output adds factor x
    full thrust to each motor (thrust linearised by MOT_THST_EXPO, as the SITL's motors
    are). So on a ``+`` quad a unit roll moves two motors by +-0.5 of their full thrust:
    T_max x arm in all. ``matrix``: [T; tau] per rotor speed squared, full thrust at
    ``w2_max``.
    """
    t_max = matrix[0, :] * w2_max  # full thrust per rotor, N
    lever = matrix[1:, :] / matrix[0, :]  # torque per newton of each rotor's thrust, (3, n)
    out = np.zeros(3)
    for k in range(3):
        big = float(np.max(np.abs(lever[k])))
        if big > 0.0:
            factor = 0.5 * lever[k] / big
            out[k] = float(np.sum(factor * lever[k] * t_max))
    return out


class ArduAttitudeControl:
    """ArduCopter's quaternion attitude controller for body-rate input (AC_AttitudeControl:
    ``input_rate_bf_roll_pitch_yaw``, ``attitude_controller_run_quat``).

    State: the attitude target ``q_target`` (NED <- FRD) and the target angular velocity
    ``ang_vel_target`` (rad/s, the target's body axes). Per step, `input_rate_bf` advances
    the target by its angular velocity, then moves that velocity towards the body rates
    asked for by at most ``accel_max * dt`` per axis (ATC_ACCEL_R/P/Y_MAX; with ATC_RATE_FF_ENAB
    0 the asked rates are integrated directly and there is no feed-forward). `run` returns
    the body-rate setpoint: the attitude error (thrust-vector tilt on x / y, heading on z,
    heading error bounded as ArduCopter's) through `sqrt_controller` with ``angle_p``
    (ATC_ANG_*_P, acceleration bound ATC_ACCEL_*_MAX / 2 within ArduCopter's limits), plus
    ``ang_vel_target`` rotated into the body axes, faded out in yaw beyond 30 deg of thrust
    error as ArduCopter does.
    """

    _RP_ACCEL_LIM = (math.radians(40.0), math.radians(720.0))
    _Y_ACCEL_LIM = (math.radians(10.0), math.radians(120.0))
    _THRUST_ERR = math.radians(30.0)
    _YAW_ERR_MAX = math.radians(45.0)

    def __init__(self) -> None:
        self.angle_p = np.array([4.5, 4.5, 4.5])  # ATC_ANG_RLL_P / PIT_P / YAW_P, 1/s
        self.accel_max = np.radians([1100.0, 1100.0, 270.0])  # ATC_ACCEL_*_MAX, rad/s^2
        self.rate_ff = True  # ATC_RATE_FF_ENAB
        self.rate_max = np.zeros(3)  # ATC_RATE_R/P/Y_MAX, rad/s; 0: none
        self.yaw_rate_p = 0.18  # ATC_RAT_YAW_P: bounds the heading error
        self.q_target = np.array([1.0, 0.0, 0.0, 0.0])
        self.ang_vel_target = np.zeros(3)

    def reset(self, q: np.ndarray, omega: np.ndarray) -> None:
        """Target = the current attitude and rates (``relax_attitude_controllers``)."""
        self.q_target = np.array(q, float)
        self.ang_vel_target = np.array(omega, float)

    def input_rate_bf(self, rates_frd: np.ndarray, dt: float) -> None:
        """One step of body-rate input (rad/s, FRD)."""
        self.q_target = _qmul(self.q_target, _quat_from_rotvec(self.ang_vel_target * dt))
        self.q_target /= np.linalg.norm(self.q_target)
        if self.rate_ff:
            step = self.accel_max * dt
            lim = np.where(self.accel_max > 0.0, step, np.inf)
            self.ang_vel_target = self.ang_vel_target + np.clip(
                rates_frd - self.ang_vel_target, -lim, lim
            )
        else:
            self.q_target = _qmul(self.q_target, _quat_from_rotvec(np.asarray(rates_frd) * dt))
            self.q_target /= np.linalg.norm(self.q_target)
            self.ang_vel_target = np.zeros(3)

    def _errors(self, q: np.ndarray) -> tuple[np.ndarray, float]:
        """Attitude error rotation (x / y: thrust vector, z: heading; body axes, rad) and
        the thrust-vector error angle; bounds the heading error by moving the target."""
        r_b = _rotmat(q)
        up_b = -r_b[:, 2]  # thrust direction (body -z) in NED
        up_t = -_rotmat(self.q_target)[:, 2]
        cross = _cross(up_b, up_t)
        ang = math.acos(min(max(float(up_b @ up_t), -1.0), 1.0))
        n = math.sqrt(float(cross @ cross))
        axis = np.array([0.0, 0.0, -1.0]) if n < 1e-12 or ang == 0.0 else cross / n
        axis_b = r_b.T @ axis
        q_thrust = _quat_from_rotvec(axis_b * ang)
        err = np.zeros(3)
        err[:2] = (axis_b * ang)[:2]
        q_head = _qmul(_qmul(_qconj(q_thrust), _qconj(q)), self.q_target)
        err[2] = _rotvec_from_quat(q_head)[2]
        a_y = min(max(0.5 * float(self.accel_max[2]), self._Y_ACCEL_LIM[0]), self._Y_ACCEL_LIM[1])
        if self.yaw_rate_p > 0.0 and self.angle_p[2] > 0.0:
            e_max = min(
                inv_sqrt_controller(1.0 / self.yaw_rate_p, float(self.angle_p[2]), a_y),
                self._YAW_ERR_MAX,
            )
            if abs(err[2]) > e_max:
                err[2] = min(max(err[2], -e_max), e_max)
                self.q_target = _qmul(
                    _qmul(q, q_thrust), _quat_from_rotvec(np.array([0.0, 0.0, err[2]]))
                )
        return err, ang

    def run(self, q: np.ndarray, omega: np.ndarray, dt: float) -> np.ndarray:
        """Body-rate setpoint (rad/s, FRD) for attitude ``q`` and measured rates ``omega``."""
        err, thrust_err = self._errors(q)
        rate = np.zeros(3)
        for k in range(3):
            lo, hi = self._Y_ACCEL_LIM if k == 2 else self._RP_ACCEL_LIM
            a = float(self.accel_max[k])
            a = min(max(0.5 * a, lo), hi) if a > 0.0 else 0.0
            rate[k] = sqrt_controller(float(err[k]), float(self.angle_p[k]), a, dt)
        rate = np.where(self.rate_max > 0.0, np.clip(rate, -self.rate_max, self.rate_max), rate)
        q_tb = _qmul(_qconj(q), self.q_target)  # target axes -> body axes
        ff = _rotmat(q_tb) @ self.ang_vel_target
        if thrust_err > 2.0 * self._THRUST_ERR:
            rate[2] = omega[2]
        elif thrust_err > self._THRUST_ERR:
            s = 1.0 - (thrust_err - self._THRUST_ERR) / self._THRUST_ERR
            rate[:2] += ff[:2] * s
            rate[2] = omega[2] * (1.0 - s) + (rate[2] + ff[2]) * s
        else:
            rate = rate + ff
        return rate


class ArduRateControl:
    """ArduCopter's rate PID per axis (AC_PID ``update_all``), normalised output in [-1, 1].

    The setpoint is low-passed (``filt_t_hz``: ATC_RAT_*_FLTT), the error (setpoint minus
    measurement) low-passed (``filt_e_hz``: FLTE; yaw's 2.5 Hz by default is most of the
    yaw loop's lag), the D term is the filtered error's derivative low-passed (FLTD): on
    the error, not the measurement, as ArduPilot does; the integrator is clamped to
    ``imax``, does not grow while the output saturated in its direction, and is frozen
    while landed. Output P + I + D + FF x filtered setpoint. ``update`` ignores
    ``angular_accel`` (the `RateController` protocol's D input for PX4's loop).
    """

    def __init__(self) -> None:
        self.p = np.array([0.135, 0.135, 0.18])
        self.i = np.array([0.135, 0.135, 0.018])
        self.d = np.array([0.0036, 0.0036, 0.0])
        self.ff = np.zeros(3)
        self.int_lim = np.array([0.5, 0.5, 0.5])
        self.filt_t_hz = np.array([20.0, 20.0, 20.0])
        self.filt_e_hz = np.array([0.0, 0.0, 2.5])
        self.filt_d_hz = np.array([20.0, 20.0, 20.0])
        self.reset()

    def reset(self) -> None:
        self.integral = np.zeros(3)
        self._target = np.zeros(3)
        self._error = np.zeros(3)
        self._deriv = np.zeros(3)
        self._sat = np.zeros(3)  # sign of the last output's saturation, 0: none
        self._primed = False

    def update(
        self,
        rate: np.ndarray,
        rate_sp: np.ndarray,
        angular_accel: np.ndarray,
        dt: float,
        landed: bool,
    ) -> np.ndarray:
        if not self._primed or dt <= 0.0:
            # ArduPilot resets its filters to the current input (no derivative kick).
            self._target = np.array(rate_sp, float)
            self._error = self._target - rate
            self._deriv = np.zeros(3)
            self._primed = True
        else:
            a_t = np.array([lowpass_alpha(dt, f) for f in self.filt_t_hz])
            a_e = np.array([lowpass_alpha(dt, f) for f in self.filt_e_hz])
            a_d = np.array([lowpass_alpha(dt, f) for f in self.filt_d_hz])
            self._target = self._target + a_t * (rate_sp - self._target)
            err_last = self._error
            self._error = err_last + a_e * (self._target - rate - err_last)
            self._deriv = self._deriv + a_d * ((self._error - err_last) / dt - self._deriv)
        if not landed and dt > 0.0:
            grow = self.integral + self._error * self.i * dt
            # Saturated in one direction: the integrator may only shrink (AC_PID's limit).
            blocked = (self._sat != 0.0) & (np.sign(self._error) == self._sat)
            self.integral = np.clip(
                np.where(blocked, self.integral, grow), -self.int_lim, self.int_lim
            )
        out = self.p * self._error + self.integral + self.d * self._deriv + self.ff * self._target
        self._sat = np.where(out >= 1.0, 1.0, np.where(out <= -1.0, -1.0, 0.0))
        return np.clip(out, -1.0, 1.0)


def acc_to_attitude(
    vehicle: VehicleParams, acc_ned: np.ndarray, yaw: float, tilt_max_rad: float
) -> tuple[np.ndarray, float]:
    """Desired acceleration (NED, m/s^2) -> attitude with the thrust axis aligned and the
    collective in N, the tilt limited to ``tilt_max_rad`` (the position loop's output)."""
    g = vehicle.gravity_m_s2
    # Thrust acts along -z_body: R e_z = (g e_z - acc) / |.|
    f = np.array([-acc_ned[0], -acc_ned[1], g - acc_ned[2]])
    if f[2] < 0.1 * g:
        f[2] = 0.1 * g  # never command thrust pointing down
    # Tilt limit: shrink the horizontal part.
    h = math.hypot(f[0], f[1])
    if h > f[2] * math.tan(tilt_max_rad):
        s = f[2] * math.tan(tilt_max_rad) / h
        f[0] *= s
        f[1] *= s
    z_b = f / np.linalg.norm(f)
    x_c = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    y_b = _cross(z_b, x_c)
    y_b /= np.linalg.norm(y_b)
    x_b = _cross(y_b, z_b)
    r = np.column_stack([x_b, y_b, z_b])
    thrust_n = vehicle.mass_kg * float(np.linalg.norm(f))
    return _quat_from_rotmat(r), thrust_n
