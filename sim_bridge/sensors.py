"""Sensor and estimator emulation: what the autopilot believes, not the truth.

Owns `SensorConfig` (noise levels, bias random walks, latency) and `Sensors`, which turns
the plant's true state into

- an IMU sample (`ImuSample`: gyro and accelerometer with white noise and a slowly
  wandering bias, a magnetometer reading), reported on HIGHRES_IMU, and
- an estimator output (`Estimate`: position, velocity, attitude, body rates), which is what
  the emulated autopilot controls on and what telemetry reports. It carries the small
  errors a converged EKF has: white position / velocity noise, a slowly varying attitude
  error, and the gyro's residual bias on the body rates.

Latency (``latency_s``) delays the estimate by a fixed amount of simulated time (a ring
buffer of past estimates), as a slow estimator or a delayed telemetry path would.

Conventions: NED / FRD, quaternion [w, x, y, z] body -> world, SI units. All randomness
comes from the `numpy.random.Generator` passed to `reset`; nothing reads a global RNG.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = ["Estimate", "ImuSample", "SensorConfig", "Sensors"]

# Earth field at PX4's default SITL home (Zurich), NED, gauss. Only its direction matters.
_MAG_NED_GAUSS = np.array([0.21, 0.015, 0.43])


@dataclass(frozen=True, kw_only=True)
class SensorConfig:
    """Noise densities are per-sample standard deviations at the sample rate used."""

    gyro_noise_rad_s: float = 0.003
    gyro_bias_walk_rad_s2: float = 1.0e-4  # bias random walk, per sqrt(s)
    gyro_bias_init_rad_s: float = 0.002
    accel_noise_m_s2: float = 0.03
    accel_bias_walk_m_s3: float = 1.0e-3
    accel_bias_init_m_s2: float = 0.02
    mag_noise_gauss: float = 0.002
    pos_noise_m: float = 0.01
    vel_noise_m_s: float = 0.01
    att_error_rad: float = 0.002  # steady estimator attitude error (per axis, 1 sigma)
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
            pos_noise_m=0.0,
            vel_noise_m_s=0.0,
            att_error_rad=0.0,
            rate_residual_fraction=0.0,
            latency_s=0.0,
            enabled=False,
        )


@dataclass(frozen=True)
class Estimate:
    """Estimator output in NED / FRD (arrays are fresh copies, safe to keep)."""

    t_s: float
    pos_ned: np.ndarray
    vel_ned: np.ndarray
    q_ned_frd: np.ndarray
    omega_frd: np.ndarray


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
        self._delay: deque[Estimate] = deque()

    def reset(self, rng: np.random.Generator) -> None:
        """Draw initial biases from ``rng`` and clear the delay line."""
        c = self.config
        self._rng = rng
        self._gyro_bias = rng.normal(0.0, c.gyro_bias_init_rad_s, 3) if c.enabled else np.zeros(3)
        self._accel_bias = rng.normal(0.0, c.accel_bias_init_m_s2, 3) if c.enabled else np.zeros(3)
        self._att_err = rng.normal(0.0, c.att_error_rad, 3) if c.enabled else np.zeros(3)
        self._delay.clear()

    def _walk(self, dt_s: float) -> None:
        c = self.config
        sq = np.sqrt(dt_s)
        self._gyro_bias += self._rng.normal(0.0, c.gyro_bias_walk_rad_s2 * sq, 3)
        self._accel_bias += self._rng.normal(0.0, c.accel_bias_walk_m_s3 * sq, 3)
        # The attitude error wanders slowly (first-order, 10 s correlation) around zero.
        a = min(1.0, dt_s / 10.0)
        self._att_err += -a * self._att_err + self._rng.normal(
            0.0, c.att_error_rad * np.sqrt(2 * a), 3
        )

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
        gyro = omega_frd + self._gyro_bias + rng.normal(0.0, c.gyro_noise_rad_s, 3)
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
    ) -> Estimate:
        """Estimator output for this step (delayed by ``latency_s`` if configured)."""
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
            self._walk(dt_s)
            rng = self._rng
            est = Estimate(
                t_s,
                pos_ned + rng.normal(0.0, c.pos_noise_m, 3),
                vel_ned + rng.normal(0.0, c.vel_noise_m_s, 3),
                _small_rotation(np.asarray(q_ned_frd, float), self._att_err),
                omega_frd
                + c.rate_residual_fraction * self._gyro_bias
                + rng.normal(0.0, c.gyro_noise_rad_s, 3),
            )
        if c.latency_s <= 0.0:
            return est
        self._delay.append(est)
        # Return the newest sample at least latency_s old (the oldest one while filling).
        while len(self._delay) > 1 and self._delay[1].t_s <= t_s - c.latency_s:
            self._delay.popleft()
        return self._delay[0]
