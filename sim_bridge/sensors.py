"""Sensor and estimator emulation: what the autopilot believes, not the truth.

Owns `SensorConfig` (noise levels, bias random walks, estimator error model, latency),
`GaussMarkov` (the first-order Gauss-Markov process it uses) and `Sensors`, which turns the
plant's true state into

- an IMU sample (`ImuSample`: gyro and accelerometer with white noise and a slowly
  wandering bias, a magnetometer reading), reported on HIGHRES_IMU, and
- an estimator output (`Estimate`: position, velocity, attitude, body rates), which is what
  the emulated autopilot controls on and what telemetry reports. It carries the errors a
  converged EKF has, not raw sensor noise.

Position / velocity error model. A converged EKF's position error is not white: it is the
GPS error low-passed by the filter, a slowly varying, correlated offset (decimetres over
seconds on a real GPS, ~1 cm for PX4's SIH / Gazebo SITL), plus a tiny sample-to-sample
part. Per NED axis the position error is ``g + w``: ``g`` a first-order Gauss-Markov process
(``pos_error_m`` stationary sigma, ``pos_error_tau_s`` correlation time: autocorrelation
``sigma^2 exp(-|lag| / tau)``), ``w`` white (``pos_noise_m``). ``g`` is discretised exactly
(``phi = exp(-dt / tau)``, driving noise ``sigma sqrt(1 - phi^2)``, so the variance is
``sigma^2`` at any step size) and starts from its stationary distribution, as the Dryden
wind filters do: there is no warm-up transient. The velocity error is consistent with it:
the estimate's position moves with its velocity, so the smooth part of the position error's
motion, its mean reversion ``-g / tau`` (sigma ``pos_error_m / pos_error_tau_s``, ~7 mm/s),
appears in the velocity error, plus a small white part (``vel_noise_m_s``). The attitude
error is a slower Gauss-Markov wander; the body rates carry part of the gyro bias.

Latency (``latency_s``) delays the estimate by a fixed amount of simulated time (a ring
buffer of past estimates), as a slow estimator or a delayed telemetry path would.

Conventions: NED / FRD, quaternion [w, x, y, z] body -> world, SI units. All randomness
comes from the `numpy.random.Generator` passed to `reset`; nothing reads a global RNG.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from hmmpc_common.quat import yaw_from_quat

__all__ = ["Estimate", "GaussMarkov", "GroundTruth", "ImuSample", "SensorConfig", "Sensors"]

# Earth field at PX4's default SITL home (Zurich), NED, gauss. Only its direction matters.
_MAG_NED_GAUSS = np.array([0.21, 0.015, 0.43])


@dataclass(frozen=True, kw_only=True)
class SensorConfig:
    """Noise densities are per-sample standard deviations at the sample rate used."""

    gyro_noise_rad_s: float | tuple[float, float, float] = 0.003  # per axis, or one for all
    gyro_noise_idle_rad_s: float | None = None  # disarmed (SIH: quieter); None: as armed
    gyro_cutoff_hz: float = 0.0  # rate low-pass (PX4 IMU_GYRO_CUTOFF, 2nd order); 0: none
    gyro_bias_walk_rad_s2: float = 1.0e-4  # bias random walk, per sqrt(s)
    gyro_bias_init_rad_s: float = 0.002
    accel_noise_m_s2: float = 0.03
    accel_bias_walk_m_s3: float = 1.0e-3
    accel_bias_init_m_s2: float = 0.02
    mag_noise_gauss: float = 0.002
    pos_error_m: float | tuple[float, float, float] = (
        0.01  # correlated (Gauss-Markov) EKF position error, 1 sigma / axis
    )
    pos_error_tau_s: float = 1.5  # its correlation time
    # First-order smoothing of the position error, per axis (0: none). ArduCopter's EKF3
    # error moves 5-10x slower than a first-order process of its std and correlation time;
    # smoothed, its rate of change (what the velocity error then is) is
    # pos_error_m / sqrt(smooth (tau + smooth)), its std pos_error_m sqrt(tau / (tau + smooth)).
    pos_error_smooth_s: float | tuple[float, float, float] = 0.0
    # 1: one smoothing stage; 2: two in cascade (each pos_error_smooth_s): the velocity error
    # (the smoothed error's rate) then falls as 1/f^2 above the stage's corner instead of 1/f,
    # as a Kalman filter's does, whose estimate integrates the IMU between fixes.
    pos_error_smooth_order: int = 1
    # Smoothed, whether the position error's rate of change is part of the velocity error
    # (ArduCopter's EKF3: its velocity is its position's rate) or not (PX4's EKF2 on SIH: its
    # position is noisy at 0.3-2 Hz where its velocity is not); then the velocity keeps only
    # the slow mean reversion -e / tau, as without smoothing.
    pos_error_in_velocity: bool = True
    pos_noise_m: float = 0.002  # white part of the position error
    vel_noise_m_s: float = 0.005  # white part of the velocity error
    # A velocity error of its own (Gauss-Markov, per axis), independent of the position
    # error: EKF2 on SIH reports a velocity that is not its position's derivative (their
    # difference: 0.16 / 0.26 m/s std N / E against ground truth; see configs/bridge/).
    vel_error_m_s: float | tuple[float, float, float] = 0.0
    vel_error_tau_s: float | tuple[float, float, float] = 4.0
    # First-order smoothing of that error (0: none): EKF2's falls off faster than a
    # Gauss-Markov's 1/f^2 above ~1 Hz.
    vel_error_smooth_s: float = 0.0
    att_error_rad: float | tuple[float, float, float] = 0.002  # estimator attitude error, 1 sigma
    att_error_tau_s: float = 10.0  # its (first-order) correlation time
    # First-order smoothing of that error (0: none): ArduCopter's EKF3 attitude error moves
    # ~10x slower than a first-order process of its std and correlation time (see
    # configs/bridge/ardupilot_sitl.toml). The stationary std becomes
    # att_error_rad * sqrt(tau / (tau + smooth)).
    att_error_smooth_s: float = 0.0
    # A constant attitude error on top (body-frame rotation vector, rad): ArduCopter SITL's
    # EKF3 sits 2-3 mrad off level in hover, and the controllers level the estimate.
    att_bias_rad: float | tuple[float, float, float] = 0.0
    # A constant velocity error fixed in the heading frame (forward, right, down; m/s), which
    # the reported position does not share: ArduCopter SITL's EKF3 reports a velocity 1-2 cm/s
    # off its own position's rate in hover and on the helix alike once read in the heading
    # frame (configs/bridge/ardupilot_sitl.toml). A position loop that flies that velocity
    # holds an offset of about (K_vel / K_pos) x this.
    vel_bias_heading_m_s: float | tuple[float, float, float] = 0.0
    # Axes of the position / velocity error: "ned", or "heading" (forward, right, down: the
    # error rotates with the vehicle's yaw, as one from body-fixed sensor noise does).
    error_axes: str = "ned"
    rate_residual_fraction: float = 0.1  # part of the gyro bias the estimator fails to remove
    latency_s: float = 0.0
    enabled: bool = True

    @staticmethod
    def ideal() -> SensorConfig:
        """No noise, no bias, no latency: estimate == truth (unit tests)."""
        return SensorConfig(
            gyro_noise_rad_s=0.0,
            gyro_bias_walk_rad_s2=0.0,
            gyro_bias_init_rad_s=0.0,
            accel_noise_m_s2=0.0,
            accel_bias_walk_m_s3=0.0,
            accel_bias_init_m_s2=0.0,
            mag_noise_gauss=0.0,
            pos_error_m=0.0,
            pos_noise_m=0.0,
            vel_noise_m_s=0.0,
            att_error_rad=0.0,
            rate_residual_fraction=0.0,
            latency_s=0.0,
            enabled=False,
        )


class GaussMarkov:
    """First-order Gauss-Markov processes (independent, one per element of ``shape``).

    ``dx = -x / tau dt + sigma sqrt(2 / tau) dW``: stationary variance ``sigma^2``,
    autocorrelation ``sigma^2 exp(-|lag| / tau)``. `step` is the exact discretisation for
    any ``dt``; `reset` draws the stationary initial state.
    """

    def __init__(
        self,
        sigma: float | tuple[float, ...],
        tau_s: float | tuple[float, ...],
        shape: int | tuple[int, ...] = 3,
    ) -> None:
        sig = np.asarray(sigma, float)
        if not np.all(sig >= 0.0):
            raise ValueError(f"sigma = {sigma!r}: must be >= 0")
        tau = np.asarray(tau_s, float)
        if not np.all(tau > 0.0):
            raise ValueError(f"tau_s = {tau_s!r}: must be > 0")
        self.sigma = float(sig) if sig.ndim == 0 else sig
        self.tau_s = float(tau) if tau.ndim == 0 else tau
        self.active = bool(np.any(sig > 0.0))  # a zero process never draws from the RNG
        self.x = np.zeros(shape)
        self._dt = -1.0
        self._phi = 1.0
        self._q = 0.0

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        if self.active:
            self.x = rng.normal(0.0, self.sigma, self.x.shape)
        else:
            self.x = self.x * 0.0
        return self.x

    def step(self, dt_s: float, rng: np.random.Generator) -> np.ndarray:
        if not self.active:
            return self.x
        if dt_s != self._dt:  # the bridge steps at a fixed dt: compute once
            self._dt = dt_s
            phi = np.exp(-dt_s / np.asarray(self.tau_s))
            self._phi = float(phi) if phi.ndim == 0 else phi  # type: ignore[assignment]
            self._q = self.sigma * np.sqrt(1.0 - phi * phi)  # type: ignore[assignment]
        self.x = self._phi * self.x + rng.normal(0.0, self._q, self.x.shape)
        return self.x


class LowPass2p:
    """Second-order Butterworth low-pass, one per element (PX4's ``math::LowPassFilter2p``,
    direct form II), designed for sample rate ``fs_hz``; the first sample initialises it to
    steady state so it starts without a transient."""

    def __init__(self, fs_hz: float, cutoff_hz: float, shape: int = 3) -> None:
        if not (0.0 < cutoff_hz < 0.5 * fs_hz):
            raise ValueError(f"cutoff_hz = {cutoff_hz!r}: must be in (0, {0.5 * fs_hz:g}) Hz")
        fr = fs_hz / cutoff_hz
        ohm = math.tan(math.pi / fr)
        c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
        self.b = np.array([ohm * ohm / c, 2.0 * ohm * ohm / c, ohm * ohm / c])
        self.a = np.array(
            [
                2.0 * (ohm * ohm - 1.0) / c,
                (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c,
            ]
        )
        self._d1 = np.zeros(shape)
        self._d2 = np.zeros(shape)
        self._primed = False

    def reset(self) -> None:
        self._primed = False

    def apply(self, x: np.ndarray) -> np.ndarray:
        if not self._primed:
            # Steady state for a constant input x: d = x / (1 + a1 + a2).
            self._d1 = self._d2 = np.asarray(x, float) / (1.0 + self.a[0] + self.a[1])
            self._primed = True
        d0 = x - self._d1 * self.a[0] - self._d2 * self.a[1]
        y = d0 * self.b[0] + self._d1 * self.b[1] + self._d2 * self.b[2]
        self._d2 = self._d1
        self._d1 = d0
        return y


@dataclass(frozen=True)
class Estimate:
    """Estimator output in NED / FRD (arrays are fresh copies, safe to keep)."""

    t_s: float
    pos_ned: np.ndarray
    vel_ned: np.ndarray
    q_ned_frd: np.ndarray
    omega_frd: np.ndarray
    # The gyro before the rate low-pass (None: no low-pass, the same as omega_frd): what a
    # D term differentiates.
    omega_raw_frd: np.ndarray | None = None


@dataclass(frozen=True)
class GroundTruth:
    """The plant's true state (what PX4 SITL publishes as ``*_groundtruth``), NED / FRD.

    ``accel_ned``: kinematic acceleration (gravity not included); ``airspeed_m_s``: the
    norm of the velocity relative to the air mass (wind included)."""

    t_s: float
    pos_ned: np.ndarray
    vel_ned: np.ndarray
    q_ned_frd: np.ndarray
    omega_frd: np.ndarray
    accel_ned: np.ndarray
    airspeed_m_s: float


@dataclass(frozen=True)
class ImuSample:
    t_s: float
    gyro_frd_rad_s: np.ndarray
    accel_frd_m_s2: np.ndarray
    mag_frd_gauss: np.ndarray


def _small_rotation(q: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
    """q (x) exp(dtheta / 2) for a small body-frame rotation vector, normalised."""
    dw = 1.0
    dx, dy, dz = 0.5 * dtheta
    w, x, y, z = q
    out = np.array(
        [
            w * dw - x * dx - y * dy - z * dz,
            w * dx + x * dw + y * dz - z * dy,
            w * dy - x * dz + y * dw + z * dx,
            w * dz + x * dy - y * dx + z * dw,
        ]
    )
    return out / np.linalg.norm(out)


def _rot_t(q: np.ndarray, v_ned: np.ndarray) -> np.ndarray:
    """R(q)^T v: a world vector expressed in the body frame."""
    w, x, y, z = q
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    return r.T @ v_ned


class Sensors:
    """Seeded sensor models plus a delay line for the estimate."""

    def __init__(self, config: SensorConfig) -> None:
        self.config = config
        self._rng: np.random.Generator = np.random.default_rng(0)
        self._gyro_bias = np.zeros(3)
        self._accel_bias = np.zeros(3)
        self._att_err = np.zeros(3)
        self._att_err_s = np.zeros(3)  # its smoothed value (att_error_smooth_s > 0)
        self._pos_err = GaussMarkov(config.pos_error_m, config.pos_error_tau_s, 3)
        self._vel_err = GaussMarkov(config.vel_error_m_s, config.vel_error_tau_s, 3)
        bias = np.broadcast_to(np.asarray(config.vel_bias_heading_m_s, float), (3,))
        self._vel_bias = bias.copy() if np.any(bias != 0.0) else None  # forward, right, down
        self._vel_err_s = np.zeros(3)  # its smoothed value
        self._pos_err_s = np.zeros(3)  # the smoothed position error (pos_error_smooth_s > 0)
        self._pos_err_s2 = np.zeros(3)  # its second stage (pos_error_smooth_order = 2)
        self._gyro_lpf: LowPass2p | None = None  # built at the first step (needs its rate)
        self._delay: deque[Estimate] = deque()

    def reset(self, rng: np.random.Generator) -> None:
        """Draw initial biases from ``rng`` and clear the delay line."""
        c = self.config
        self._rng = rng
        self._gyro_bias = rng.normal(0.0, c.gyro_bias_init_rad_s, 3) if c.enabled else np.zeros(3)
        self._accel_bias = rng.normal(0.0, c.accel_bias_init_m_s2, 3) if c.enabled else np.zeros(3)
        self._att_err = rng.normal(0.0, c.att_error_rad, 3) if c.enabled else np.zeros(3)
        self._att_err_s = self._att_err.copy()
        if c.enabled:
            self._pos_err.reset(rng)
            self._vel_err.reset(rng)
            self._vel_err_s = self._vel_err.x.copy()
            self._pos_err_s = self._pos_err.x.copy()
            self._pos_err_s2 = self._pos_err.x.copy()
        else:
            self._pos_err.x = np.zeros(3)
            self._vel_err.x = np.zeros(3)

        self._gyro_lpf = None
        self._delay.clear()

    def _walk(self, dt_s: float) -> None:
        c = self.config
        sq = np.sqrt(dt_s)
        self._gyro_bias += self._rng.normal(0.0, c.gyro_bias_walk_rad_s2 * sq, 3)
        self._accel_bias += self._rng.normal(0.0, c.accel_bias_walk_m_s3 * sq, 3)
        # The attitude error wanders slowly (first-order) around zero.
        a = min(1.0, dt_s / c.att_error_tau_s)
        self._att_err += -a * self._att_err + self._rng.normal(
            0.0, np.asarray(c.att_error_rad) * np.sqrt(2 * a), 3
        )
        if c.att_error_smooth_s > 0.0:
            b = 1.0 - math.exp(-dt_s / c.att_error_smooth_s)
            self._att_err_s = self._att_err_s + b * (self._att_err - self._att_err_s)

    def _att_error(self) -> np.ndarray:
        """This step's attitude error (body-frame rotation vector, rad)."""
        c = self.config
        err = self._att_err_s if c.att_error_smooth_s > 0.0 else self._att_err
        if np.any(np.asarray(c.att_bias_rad) != 0.0):
            err = err + np.asarray(c.att_bias_rad, float)
        return err

    def imu(
        self,
        t_s: float,
        omega_frd: np.ndarray,
        specific_force_frd: np.ndarray,
        q_ned_frd: np.ndarray,
    ) -> ImuSample:
        """One IMU sample from the true rates, specific force and attitude."""
        c = self.config
        if not c.enabled:
            return ImuSample(
                t_s,
                np.array(omega_frd, float),
                np.array(specific_force_frd, float),
                _rot_t(q_ned_frd, _MAG_NED_GAUSS),
            )
        rng = self._rng
        gyro = omega_frd + self._gyro_bias + rng.normal(0.0, c.gyro_noise_rad_s, 3)  # raw
        acc = specific_force_frd + self._accel_bias + rng.normal(0.0, c.accel_noise_m_s2, 3)
        mag = _rot_t(q_ned_frd, _MAG_NED_GAUSS) + rng.normal(0.0, c.mag_noise_gauss, 3)
        return ImuSample(t_s, gyro, acc, mag)

    def estimate(
        self,
        t_s: float,
        dt_s: float,
        pos_ned: np.ndarray,
        vel_ned: np.ndarray,
        q_ned_frd: np.ndarray,
        omega_frd: np.ndarray,
        armed: bool = True,
    ) -> Estimate:
        """Estimator output for this step (delayed by ``latency_s`` if configured).
        ``armed``: the gyro noise is the armed one (spinning rotors shake the IMU)."""
        c = self.config
        if not c.enabled:
            est = Estimate(
                t_s,
                np.array(pos_ned, float),
                np.array(vel_ned, float),
                np.array(q_ned_frd, float),
                np.array(omega_frd, float),
            )
        else:
            # The draw order is the stream's contract: walks, position / velocity errors,
            # gyro noise, then position and velocity white noise.
            self._walk(dt_s)
            g, g_rate, gv = self._pos_vel_errors(dt_s, q_ned_frd)
            gyro, raw = self._rates(dt_s, omega_frd, armed)
            rng = self._rng
            est = Estimate(
                t_s,
                pos_ned + g + rng.normal(0.0, c.pos_noise_m, 3),
                # The smooth part of the position error's motion shows in the velocity.
                (vel_ned - g / c.pos_error_tau_s if g_rate is None else vel_ned + g_rate)
                + gv
                + rng.normal(0.0, c.vel_noise_m_s, 3),
                _small_rotation(np.asarray(q_ned_frd, float), self._att_error()),
                gyro,
                raw,
            )
        return self._delayed(t_s, est)

    def _pos_vel_errors(
        self, dt_s: float, q_ned_frd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """This step's position error ``g``, the rate of its smoothed part ``g_rate`` (None:
        use the mean reversion ``-g / pos_error_tau_s``) and the velocity error ``gv``."""
        c = self.config
        rng = self._rng
        g = self._pos_err.step(dt_s, rng)
        gv = self._vel_err.step(dt_s, rng)
        if c.vel_error_smooth_s > 0.0:
            self._vel_err_s = self._vel_err_s + (1.0 - math.exp(-dt_s / c.vel_error_smooth_s)) * (
                gv - self._vel_err_s
            )
            gv = self._vel_err_s
        # Smoothed (pos_error_smooth_s > 0), the position error's part of the velocity error
        # is its own rate of change; otherwise its mean reversion (in `estimate`).
        g_rate: np.ndarray | None = None
        if np.any(np.asarray(c.pos_error_smooth_s) > 0.0):
            tau_s = np.asarray(c.pos_error_smooth_s, float)
            b = np.where(tau_s > 0.0, 1.0 - np.exp(-dt_s / np.maximum(tau_s, 1e-9)), 1.0)
            self._pos_err_s = self._pos_err_s + b * (g - self._pos_err_s)
            g_in = g
            if c.pos_error_smooth_order == 2:
                g_in = self._pos_err_s
                self._pos_err_s2 = self._pos_err_s2 + b * (g_in - self._pos_err_s2)
            out = self._pos_err_s if c.pos_error_smooth_order == 1 else self._pos_err_s2
            if c.pos_error_in_velocity:
                g_rate = np.where(
                    tau_s > 0.0,
                    (g_in - out) / np.maximum(tau_s, 1e-9),
                    -g / c.pos_error_tau_s,
                )
            g = out
        if c.error_axes == "heading" or self._vel_bias is not None:
            yaw = yaw_from_quat(q_ned_frd)
            cy, sy = math.cos(yaw), math.sin(yaw)
        if c.error_axes == "heading":
            g = np.array([cy * g[0] - sy * g[1], sy * g[0] + cy * g[1], g[2]])
            if g_rate is not None:
                r = g_rate
                g_rate = np.array([cy * r[0] - sy * r[1], sy * r[0] + cy * r[1], r[2]])
            gv = np.array([cy * gv[0] - sy * gv[1], sy * gv[0] + cy * gv[1], gv[2]])
        if self._vel_bias is not None:
            b = self._vel_bias
            gv = gv + np.array([cy * b[0] - sy * b[1], sy * b[0] + cy * b[1], b[2]])
        return g, g_rate, gv

    def _rates(
        self, dt_s: float, omega_frd: np.ndarray, armed: bool
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The estimate's body rates and the gyro before the rate low-pass (None: none)."""
        c = self.config
        noise = c.gyro_noise_rad_s
        if not armed and c.gyro_noise_idle_rad_s is not None:
            noise = c.gyro_noise_idle_rad_s
        gyro = (
            omega_frd + c.rate_residual_fraction * self._gyro_bias + self._rng.normal(0.0, noise, 3)
        )
        raw = None
        if c.gyro_cutoff_hz > 0.0:
            if self._gyro_lpf is None:
                self._gyro_lpf = LowPass2p(1.0 / dt_s, c.gyro_cutoff_hz)
            raw, gyro = gyro, self._gyro_lpf.apply(gyro)
        return gyro, raw

    def _delayed(self, t_s: float, est: Estimate) -> Estimate:
        """``est`` through the ``latency_s`` delay line."""
        latency_s = self.config.latency_s
        if latency_s <= 0.0:
            return est
        self._delay.append(est)
        # Return the newest sample at least latency_s old (the oldest one while filling).
        while len(self._delay) > 1 and self._delay[1].t_s <= t_s - latency_s:
            self._delay.popleft()
        return self._delay[0]
