"""The emulated autopilot's inner loops: PX4's quaternion attitude P (`AttitudeControl`), its
rate PID (`RateControl`), a cascaded position / velocity controller for the automatic modes
and SET_POSITION_TARGET, and the normalised-thrust map (`ThrustCurve`, PX4's THR_MDL_FAC curve).
Pure; NED / FRD, quaternion [w, x, y, z] body -> world, SI units.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from hmmpc_common.quat import cross3 as _cross
from hmmpc_common.quat import quat_conj as _qconj
from hmmpc_common.quat import quat_mul as _qmul
from hmmpc_common.quat import rot_from_quat as _rotmat
from sim_bridge.sensors import Estimate

# --- small quaternion helpers (wxyz, body -> world) ---------------------------------------------


def _quat_from_two_vectors(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Shortest rotation taking unit vector src onto unit vector dst."""
    c = float(src @ dst)
    axis = _cross(src, dst)
    if c < -1.0 + 1e-9:
        # Antiparallel: rotate pi about any axis orthogonal to src.
        perp = _cross(src, np.array([1.0, 0.0, 0.0]))
        if np.linalg.norm(perp) < 1e-6:
            perp = _cross(src, np.array([0.0, 1.0, 0.0]))
        perp /= np.linalg.norm(perp)
        return np.array([0.0, *perp])
    q = np.array([1.0 + c, *axis])
    return q / np.linalg.norm(q)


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
        e_z = _rotmat(q)[:, 2]
        e_z_d = _rotmat(qd)[:, 2]
        qd_red = _qmul(_quat_from_two_vectors(e_z, e_z_d), q)
        if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
            # 180 deg tilt error: the reduced attitude is ill-defined; use the full one.
            qd_red = qd
        else:
            q_mix = _qmul(_qconj(qd_red), qd)
            if q_mix[0] < 0.0:
                q_mix = -q_mix
            w = min(max(q_mix[0], -1.0), 1.0)
            z = min(max(q_mix[3], -1.0), 1.0)
            q_mix = np.array(
                [
                    math.cos(self.yaw_weight * math.acos(w)),
                    0.0,
                    0.0,
                    math.sin(self.yaw_weight * math.asin(z)),
                ]
            )
            qd_red = _qmul(qd_red, q_mix)
        qe = _qmul(_qconj(q), qd_red)
        if qe[0] < 0.0:
            qe = -qe
        rate_sp = 2.0 * qe[1:] * self.gain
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
