"""Nonlinear 6-DoF quadrotor plant: rigid body, rotors, X-layout mixer, fixed-step RK4.

Owns the truth model every controller and the bundled SITL fly against.

Conventions
-----------
World frame NED (z down, ground plane z = 0), body frame FRD, quaternion ``[w, x, y, z]``
rotating body -> world (``q_ned_frd``). SI units. Rotor speeds in rad/s, spin direction and
azimuth as in `hmmpc_common.vehicle`. The state vector (length 17) is::

    x = [pos_ned(3), vel_ned(3), q_ned_frd(4), omega_frd(3), rotor_speed_rad_s(4)]

Model
-----
- Translational: m v' = m g e_z + R F_b + f_ext, with F_b = -T e_z + drag on the relative
  airspeed v_air = R^T (v - w_wind) (linear + quadratic per body axis).
- Rotational (Newton-Euler): J omega' = tau - omega x J omega - omega x h_r - J_m sum(s_i W_i') e_z
  + tau_ext - D_w omega, where h_r = J_m sum(s_i W_i) e_z is the rotors' angular momentum
  (gyroscopic term), the J_m term is the reaction to rotor spin-up and D_w (per body axis,
  `drag_angular_nm_s_rad`) a linear rotational damper, as PX4 SIH's SIH_KDW.
- Rotors: first-order lag W' = (sat(W_cmd) - W) / tau_motor, commands saturated to
  [W_min, W_max].
- Ground: inelastic contact. When the vehicle touches z = 0 and the forces do not lift it,
  it rests: vertical velocity zero, roll/pitch rate zero, horizontal sliding decays with
  `ground_friction_s`. A step that would end below ground is projected back (no tunnelling).

The integrator is compiled with numba: a pure-numpy RK4 step costs ~80 us, which would cap
the in-process simulator near 12x real time at 1 kHz.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial

import numpy as np
from numba import njit

from hmmpc_common.mixer import MixerGeometry
from hmmpc_common.vehicle import VehicleParams

__all__ = ["N_STATE", "Mixer", "Quadrotor", "pack_params", "state_derivative"]

N_STATE = 17
POS, VEL, QUAT, OMEGA, ROTOR = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13), slice(13, 17)

# Layout of the packed parameter vector handed to the compiled kernels.
_P_M, _P_G, _P_J, _P_CT, _P_CM, _P_JM, _P_TAU, _P_WMIN, _P_WMAX = 0, 1, 2, 5, 6, 7, 8, 9, 10
_P_DL, _P_DQ, _P_FRIC, _P_RX, _P_RY, _P_DIR, _P_DA = 11, 14, 17, 18, 22, 26, 30
_P_LEN = 33


def pack_params(p: VehicleParams) -> np.ndarray:
    """Flatten `VehicleParams` into the float vector the compiled kernels read."""
    out = np.zeros(_P_LEN)
    out[_P_M] = p.mass_kg
    out[_P_G] = p.gravity_m_s2
    out[_P_J : _P_J + 3] = p.inertia_kg_m2
    out[_P_CT] = p.thrust_coeff_n_s2
    out[_P_CM] = p.torque_coeff_nm_s2
    out[_P_JM] = p.rotor_inertia_kg_m2
    out[_P_TAU] = p.motor_tau_s
    out[_P_WMIN] = p.rotor_speed_min_rad_s
    out[_P_WMAX] = p.rotor_speed_max_rad_s
    out[_P_DL : _P_DL + 3] = p.drag_linear_n_s_m
    out[_P_DQ : _P_DQ + 3] = p.drag_quadratic_n_s2_m2
    out[_P_FRIC] = p.ground_friction_s
    pos = p.rotor_positions_frd_m
    out[_P_RX : _P_RX + 4] = pos[:, 0]
    out[_P_RY : _P_RY + 4] = pos[:, 1]
    out[_P_DIR : _P_DIR + 4] = p.rotor_direction
    out[_P_DA : _P_DA + 3] = p.drag_angular_nm_s_rad
    return out


@njit(cache=True, fastmath=False)
def _rot(q0, q1, q2, q3):  # pragma: no cover - compiled
    r = np.empty((3, 3))
    r[0, 0] = 1 - 2 * (q2 * q2 + q3 * q3)
    r[0, 1] = 2 * (q1 * q2 - q0 * q3)
    r[0, 2] = 2 * (q1 * q3 + q0 * q2)
    r[1, 0] = 2 * (q1 * q2 + q0 * q3)
    r[1, 1] = 1 - 2 * (q1 * q1 + q3 * q3)
    r[1, 2] = 2 * (q2 * q3 - q0 * q1)
    r[2, 0] = 2 * (q1 * q3 - q0 * q2)
    r[2, 1] = 2 * (q2 * q3 + q0 * q1)
    r[2, 2] = 1 - 2 * (q1 * q1 + q2 * q2)
    return r


@njit(cache=True)
def _deriv(x, w_cmd, wind, f_ext, tau_ext, p, grounded, out):  # pragma: no cover - compiled
    m = p[_P_M]
    g = p[_P_G]
    jx, jy, jz = p[_P_J], p[_P_J + 1], p[_P_J + 2]
    ct, cm, jm, tau = p[_P_CT], p[_P_CM], p[_P_JM], p[_P_TAU]
    q0, q1, q2, q3 = x[6], x[7], x[8], x[9]
    wx, wy, wz = x[10], x[11], x[12]
    r = _rot(q0, q1, q2, q3)

    # Rotor speed dynamics, commands saturated. Sums over the rotors: thrust, its roll and
    # pitch moments, the drag yaw moment, the rotors' angular momentum and its rate.
    thrust = tx = ty = tzd = h_r = spin_up = 0.0
    for i in range(4):
        wc = min(max(w_cmd[i], p[_P_WMIN]), p[_P_WMAX])
        wi = x[13 + i]
        wdot = (wc - wi) / tau
        out[13 + i] = wdot
        ti = ct * wi * wi
        thrust += ti
        # r x F with F = (0, 0, -T): (-y T, x T, 0)
        tx += -p[_P_RY + i] * ti
        ty += p[_P_RX + i] * ti
        s = p[_P_DIR + i]
        tzd += -s * cm * wi * wi
        h_r += s * jm * wi
        spin_up += s * jm * wdot

    # Body drag on the relative airspeed.
    dvx = x[3] - wind[0]
    dvy = x[4] - wind[1]
    dvz = x[5] - wind[2]
    vb0 = r[0, 0] * dvx + r[1, 0] * dvy + r[2, 0] * dvz
    vb1 = r[0, 1] * dvx + r[1, 1] * dvy + r[2, 1] * dvz
    vb2 = r[0, 2] * dvx + r[1, 2] * dvy + r[2, 2] * dvz
    fb0 = -p[_P_DL] * vb0 - p[_P_DQ] * abs(vb0) * vb0
    fb1 = -p[_P_DL + 1] * vb1 - p[_P_DQ + 1] * abs(vb1) * vb1
    fb2 = -thrust - p[_P_DL + 2] * vb2 - p[_P_DQ + 2] * abs(vb2) * vb2

    ax = (r[0, 0] * fb0 + r[0, 1] * fb1 + r[0, 2] * fb2 + f_ext[0]) / m
    ay = (r[1, 0] * fb0 + r[1, 1] * fb1 + r[1, 2] * fb2 + f_ext[1]) / m
    az = (r[2, 0] * fb0 + r[2, 1] * fb1 + r[2, 2] * fb2 + f_ext[2]) / m + g

    # Euler's equations with gyroscopic and spin-up reaction terms.
    mx = tx + tau_ext[0] - (wy * (jz * wz) - wz * (jy * wy)) - wy * h_r - p[_P_DA] * wx
    my = ty + tau_ext[1] - (wz * (jx * wx) - wx * (jz * wz)) + wx * h_r - p[_P_DA + 1] * wy
    mz = tzd + tau_ext[2] - (wx * (jy * wy) - wy * (jx * wx)) - spin_up - p[_P_DA + 2] * wz
    dwx = mx / jx
    dwy = my / jy
    dwz = mz / jz

    out[0] = x[3]
    out[1] = x[4]
    if grounded and az >= 0.0:
        # Resting on the ground: normal force cancels the vertical acceleration, legs stop
        # roll/pitch, friction decays sliding; yaw may still turn (no lateral lock on yaw).
        fr = p[_P_FRIC]
        out[2] = 0.0
        out[3] = -x[3] / fr
        out[4] = -x[4] / fr
        out[5] = 0.0
        dwx = -wx / fr
        dwy = -wy / fr
        dwz = dwz - wz / fr
    else:
        out[2] = x[5]
        out[3] = ax
        out[4] = ay
        out[5] = az

    # q' = 0.5 q (x) (0, omega)
    out[6] = 0.5 * (-q1 * wx - q2 * wy - q3 * wz)
    out[7] = 0.5 * (q0 * wx + q2 * wz - q3 * wy)
    out[8] = 0.5 * (q0 * wy - q1 * wz + q3 * wx)
    out[9] = 0.5 * (q0 * wz + q1 * wy - q2 * wx)
    out[10] = dwx
    out[11] = dwy
    out[12] = dwz


@njit(cache=True)
def _integrate(x, w_cmd, wind, f_ext, tau_ext, p, dt, n_steps):  # pragma: no cover - compiled
    n = x.shape[0]
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    xt = np.empty(n)
    for _ in range(n_steps):
        grounded = x[2] >= -1e-9 and x[5] >= -1e-9
        _deriv(x, w_cmd, wind, f_ext, tau_ext, p, grounded, k1)
        for i in range(n):
            xt[i] = x[i] + 0.5 * dt * k1[i]
        _deriv(xt, w_cmd, wind, f_ext, tau_ext, p, grounded, k2)
        for i in range(n):
            xt[i] = x[i] + 0.5 * dt * k2[i]
        _deriv(xt, w_cmd, wind, f_ext, tau_ext, p, grounded, k3)
        for i in range(n):
            xt[i] = x[i] + dt * k3[i]
        _deriv(xt, w_cmd, wind, f_ext, tau_ext, p, grounded, k4)
        for i in range(n):
            x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        qn = np.sqrt(x[6] ** 2 + x[7] ** 2 + x[8] ** 2 + x[9] ** 2)
        for i in range(6, 10):
            x[i] /= qn
        if x[2] > 0.0:
            # No tunnelling: project onto the ground and remove the downward velocity.
            x[2] = 0.0
            if x[5] > 0.0:
                x[5] = 0.0
        if grounded and x[2] >= -1e-9:
            # Legs keep the airframe level while it rests: remove roll/pitch, keep yaw.
            yaw = np.arctan2(2.0 * (x[6] * x[9] + x[7] * x[8]), 1.0 - 2.0 * (x[8] ** 2 + x[9] ** 2))
            tilt = x[7] ** 2 + x[8] ** 2
            if tilt > 1e-12 and _resting(x, w_cmd, p):
                x[6] = np.cos(0.5 * yaw)
                x[7] = 0.0
                x[8] = 0.0
                x[9] = np.sin(0.5 * yaw)
    return x


@njit(cache=True)
def _resting(x, w_cmd, p):  # pragma: no cover - compiled
    thrust = 0.0
    for i in range(4):
        thrust += p[_P_CT] * x[13 + i] ** 2
    return thrust < p[_P_M] * p[_P_G]


def state_derivative(
    x: np.ndarray,
    rotor_cmd_rad_s: np.ndarray,
    params: np.ndarray,
    wind_ned: np.ndarray | None = None,
    f_ext_ned: np.ndarray | None = None,
    tau_ext_frd: np.ndarray | None = None,
) -> np.ndarray:
    """x' for a packed parameter vector (`pack_params`); for tests and linearisation."""
    out = np.empty(N_STATE)
    grounded = bool(x[2] >= -1e-9 and x[5] >= -1e-9)
    _deriv(
        _vec(x, N_STATE),
        _vec(rotor_cmd_rad_s, 4),
        _vec(wind_ned, 3),
        _vec(f_ext_ned, 3),
        _vec(tau_ext_frd, 3),
        _vec(params, _P_LEN),
        grounded,
        out,
    )
    return out


def _vec(a: np.ndarray | None, n: int) -> np.ndarray:
    """A fresh writeable contiguous float64 copy (zeros for None): the kernels' one type."""
    out = np.zeros(n)
    if a is not None:
        out[:] = a
    return out


@njit(cache=True)
def _allocate(inv, thrust, tau, lo, hi):  # pragma: no cover - compiled
    w2_t = np.empty(4)
    w2_rp = np.empty(4)
    w2_y = np.empty(4)
    for i in range(4):
        w2_t[i] = inv[i, 0] * thrust
        w2_rp[i] = inv[i, 1] * tau[0] + inv[i, 2] * tau[1]
        w2_y[i] = inv[i, 3] * tau[2]
    # 1) roll/pitch around the demanded collective, scaled down if they alone do not fit.
    span = w2_rp.max() - w2_rp.min()
    if span > hi - lo:
        w2_rp *= (hi - lo) / span
    # 2) shift the collective so roll/pitch fit (thrust yields to attitude).
    base = w2_t + w2_rp
    if base.max() > hi:
        base += hi - base.max()
    elif base.min() < lo:
        base += lo - base.min()
    # 3) yaw gets what room is left.
    alpha = 1.0
    for i in range(4):
        b = base[i]
        y = w2_y[i]
        if y > 0 and b + y > hi:
            alpha = min(alpha, max(0.0, (hi - b) / y))
        elif y < 0 and b + y < lo:
            alpha = min(alpha, max(0.0, (lo - b) / y))
    out = np.empty(4)
    for i in range(4):
        out[i] = np.sqrt(min(max(base[i] + alpha * w2_y[i], lo), hi))
    return out


@njit(cache=True)
def _mix_integrate(
    x,
    p,
    inv,
    w2_min,
    w2_max,
    cmd,
    thrust,
    tau_x,
    tau_y,
    tau_z,
    wind_n,
    wind_e,
    wind_d,
    f_n,
    f_e,
    f_d,
    m_x,
    m_y,
    m_z,
    dt,
    n_steps,
):  # pragma: no cover - compiled
    # `Mixer.allocate` then `Quadrotor.step` in one call, with the same arithmetic. The
    # vector inputs arrive as float64 scalars: a scalar crosses numba's dispatcher ~5x
    # cheaper than an array and needs no defensive copy into an owned buffer.
    tau = np.empty(3)
    tau[0], tau[1], tau[2] = tau_x, tau_y, tau_z
    if not math.isfinite(thrust + (tau_x + tau_y + tau_z)):
        cmd[:] = math.sqrt(w2_min)
    else:
        cmd[:] = _allocate(inv, thrust, tau, w2_min, w2_max)
    wind = np.empty(3)
    wind[0], wind[1], wind[2] = wind_n, wind_e, wind_d
    f_ext = np.empty(3)
    f_ext[0], f_ext[1], f_ext[2] = f_n, f_e, f_d
    tau_ext = np.empty(3)
    tau_ext[0], tau_ext[1], tau_ext[2] = m_x, m_y, m_z
    _integrate(x, cmd, wind, f_ext, tau_ext, p, dt, n_steps)


def _floats3(a: np.ndarray) -> list[float]:
    """A 3-vector as Python floats (float64 whatever the caller's dtype: one signature)."""
    return np.asarray(a, dtype=np.float64).tolist()


class Mixer(MixerGeometry):
    """The plant's mixer: `MixerGeometry` plus `allocate`, the compiled inversion with
    saturation handling that protects roll/pitch first, then collective thrust, and gives
    up yaw authority first (what PX4's mixer does without airmode)."""

    def __init__(self, params: VehicleParams) -> None:
        super().__init__(params)
        self._tau = np.zeros(3)

    def allocate(self, thrust_n: float, tau_frd: np.ndarray) -> np.ndarray:
        """Rotor speed commands (rad/s) realising thrust and torques as closely as the limits
        allow. Non-finite inputs give the idle command, never NaN."""
        tau = self._tau
        tau[:] = tau_frd  # an owned float64 buffer: one kernel signature whatever is passed
        if not math.isfinite(thrust_n + float(tau.sum())):
            return np.full(4, math.sqrt(self.w2_min))
        return _allocate(self.inverse, float(thrust_n), tau, self.w2_min, self.w2_max)


class Quadrotor:
    """Stateful wrapper around the compiled kernels: owns the state vector and parameters.

    Parameters are fixed at construction; `reset` sets the initial state explicitly
    (constructors have no side effects beyond storing values).
    """

    def __init__(self, params: VehicleParams) -> None:
        self.params = params
        self.p = pack_params(params)
        self.mixer = Mixer(params)
        self.x = np.zeros(N_STATE)
        self.x[6] = 1.0
        # Inputs are copied into these owned, writeable, contiguous float64 buffers: the
        # kernels then always see one signature (the one `sim_bridge.jit` precompiles). A
        # caller's read-only wind sample or int array would otherwise compile a new
        # specialisation mid-flight.
        self._cmd = np.zeros(4)
        self._wind = np.zeros(3)
        self._f_ext = np.zeros(3)
        self._tau_ext = np.zeros(3)

    def reset(
        self,
        pos_ned: np.ndarray | None = None,
        vel_ned: np.ndarray | None = None,
        q_ned_frd: np.ndarray | None = None,
        omega_frd: np.ndarray | None = None,
        rotor_speed_rad_s: np.ndarray | float | None = None,
    ) -> None:
        """Set the state. Rotor speeds default to hover when airborne, zero on the ground."""
        x = np.zeros(N_STATE)
        x[POS] = np.zeros(3) if pos_ned is None else pos_ned
        x[VEL] = np.zeros(3) if vel_ned is None else vel_ned
        q = np.array([1.0, 0, 0, 0]) if q_ned_frd is None else np.asarray(q_ned_frd, float)
        x[QUAT] = q / np.linalg.norm(q)
        x[OMEGA] = np.zeros(3) if omega_frd is None else omega_frd
        if rotor_speed_rad_s is None:
            airborne = x[2] < -1e-6
            rotor_speed_rad_s = self.params.hover_rotor_speed_rad_s if airborne else 0.0
        x[ROTOR] = rotor_speed_rad_s
        self.x = x

    def step(
        self,
        rotor_cmd_rad_s: np.ndarray,
        dt_s: float,
        n_steps: int = 1,
        wind_ned: np.ndarray | None = None,
        f_ext_ned: np.ndarray | None = None,
        tau_ext_frd: np.ndarray | None = None,
    ) -> np.ndarray:
        """Advance ``n_steps`` RK4 steps of ``dt_s`` holding the inputs; returns the state."""
        self._cmd[:] = rotor_cmd_rad_s
        wind, f_ext, tau_ext = self._wind, self._f_ext, self._tau_ext
        wind[:] = 0.0 if wind_ned is None else wind_ned
        f_ext[:] = 0.0 if f_ext_ned is None else f_ext_ned
        tau_ext[:] = 0.0 if tau_ext_frd is None else tau_ext_frd
        _integrate(self.x, self._cmd, wind, f_ext, tau_ext, self.p, float(dt_s), int(n_steps))
        return self.x

    def step_wrench(
        self,
        thrust_n: float,
        tau_frd: np.ndarray,
        dt_s: float,
        n_steps: int,
        wind_ned: np.ndarray,
        f_ext_ned: np.ndarray,
        tau_ext_frd: np.ndarray,
    ) -> np.ndarray:
        """`mixer.allocate(thrust_n, tau_frd)` then `step` with that rotor command, in one
        compiled call (the in-process simulator's tick; bit-identical to the two calls).
        Returns the rotor command (an owned buffer, overwritten by the next call)."""
        mixer = self.mixer
        _mix_integrate(
            self.x,
            self.p,
            mixer.inverse,
            mixer.w2_min,
            mixer.w2_max,
            self._cmd,
            float(thrust_n),
            *_floats3(tau_frd),
            *_floats3(wind_ned),
            *_floats3(f_ext_ned),
            *_floats3(tau_ext_frd),
            float(dt_s),
            int(n_steps),
        )
        return self._cmd

    def wrench_stepper(self) -> Callable[..., None]:
        """`step_wrench` as one compiled call on Python floats, bound to the current state
        buffer: ``stepper(thrust_n, tau_x, tau_y, tau_z, wind_n, wind_e, wind_d, f_n, f_e,
        f_d, tau_ext_x, tau_ext_y, tau_ext_z, dt_s, n_steps)`` (floats, ``n_steps`` an int).

        For a loop that already holds its inputs as floats: it skips `step_wrench`'s argument
        conversion (~3 us a call). Same kernel, same arithmetic. Invalid after `reset`
        (which replaces the state buffer)."""
        mixer = self.mixer
        return partial(
            _mix_integrate, self.x, self.p, mixer.inverse, mixer.w2_min, mixer.w2_max, self._cmd
        )

    def accel_ned(self, wind_ned: np.ndarray | None = None) -> np.ndarray:
        """True kinematic acceleration (m/s^2, NED; 0 at rest, gravity not included)."""
        return state_derivative(self.x, self.x[ROTOR], self.p, wind_ned)[VEL]

    def specific_force_frd(self, wind_ned: np.ndarray | None = None) -> np.ndarray:
        """What an ideal accelerometer reads (m/s^2, FRD): total non-gravity force / m."""
        d = state_derivative(self.x, self.x[ROTOR], self.p, wind_ned)
        q = self.x[QUAT]
        r = _rot(q[0], q[1], q[2], q[3])
        a_ned = d[VEL] - np.array([0.0, 0.0, self.params.gravity_m_s2])
        return r.T @ a_ned

    @property
    def pos_ned(self) -> np.ndarray:
        return self.x[POS]

    @property
    def vel_ned(self) -> np.ndarray:
        return self.x[VEL]

    @property
    def q_ned_frd(self) -> np.ndarray:
        return self.x[QUAT]

    @property
    def omega_frd(self) -> np.ndarray:
        return self.x[OMEGA]

    @property
    def rotor_speed_rad_s(self) -> np.ndarray:
        return self.x[ROTOR]
