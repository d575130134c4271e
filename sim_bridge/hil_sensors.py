"""The raw sensors a real autopilot's estimator reads: IMU, magnetometer, barometer, GPS.

Owns what `sim_bridge.px4sim` sends PX4 as HIL_SENSOR / HIL_GPS when the bridge is PX4's
simulator: the autopilot runs its own estimator (EKF2) on these, so they carry the noise,
bias and rates of real parts, not the emulated estimate of `sim_bridge.sensors`. Pure:
plant state in, readings out; randomness from the generator passed to `reset`.

Models (magnitudes of the parts a PX4 vehicle flies with; each a config field):

- IMU (accelerometer + gyroscope, at the lockstep rate, 250 Hz): white noise from the
  noise density (ADIS16448-class, the IMU Gazebo's PX4 models emulate), a turn-on bias and
  a first-order Gauss-Markov bias drift.
- Magnetometer: the Earth field at home (declination, inclination, intensity of the World
  Magnetic Model there) rotated into the body, plus white noise.
- Barometer: ISA pressure at the true altitude (hPa), with white noise and a slow
  Gauss-Markov drift (the altitude error a baro shows over minutes).
- GPS (a u-blox M8-class receiver at 10 Hz): position with a Gauss-Markov error (metres,
  tens of seconds correlation) and white velocity noise.

Frames: NED world, FRD body, quaternion ``[w, x, y, z]`` body -> world; positions relative
to home (lat/lon/alt of `HilSensorConfig`); SI units except where MAVLink's units are named
(gauss, hPa, degE7, mm, cm/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hmmpc_common.configschema import from_table, param
from hmmpc_common.quat import rot_from_quat

__all__ = [
    "GpsFix",
    "HilSensorConfig",
    "HilSensors",
    "ImuReading",
    "isa_pressure_hpa",
    "ned_to_geodetic",
]

_R_EARTH_M = 6378137.0


@dataclass(frozen=True, kw_only=True)
class HilSensorConfig:
    """Noise and rates of the simulated sensors (``[sensors]`` of a px4-sim profile)."""

    home_lat_deg: float = param(
        47.397742,
        lo=-89.0,
        hi=89.0,
        unit="deg",
        doc="home latitude: the GPS fix is the NED position mapped around home",
    )
    home_lon_deg: float = param(8.545594, lo=-180.0, hi=180.0, unit="deg", doc="home longitude")
    home_alt_m: float = param(488.0, lo=-400.0, hi=8000.0, unit="m", doc="AMSL")
    # WMM at the default home (Zurich, 2026): what PX4's own magnetic tables expect there, so
    # its heading and mag-consistency checks pass.
    mag_declination_deg: float = param(3.3, lo=-180.0, hi=180.0, unit="deg")
    mag_inclination_deg: float = param(
        63.6, lo=-90.0, hi=90.0, unit="deg", doc="Earth field's dip below horizontal at home (WMM)"
    )
    mag_intensity_gauss: float = param(
        0.484, lo=0.1, hi=1.0, unit="gauss", doc="Earth field's strength at home (WMM)"
    )
    mag_noise_gauss: float = param(
        0.004, lo=0.0, hi=0.1, unit="gauss", doc="white magnetometer noise per sample, 1 sigma"
    )
    gyro_noise_density: float = param(
        0.00018665, lo=0.0, hi=0.1, unit="rad/s/sqrt(Hz)", doc="ADIS16448 datasheet"
    )
    gyro_turn_on_bias_rad_s: float = param(0.0087, lo=0.0, hi=0.2, unit="rad/s", doc="1 sigma")
    gyro_bias_drift_rad_s: float = param(0.001, lo=0.0, hi=0.1, unit="rad/s", doc="1 sigma")
    gyro_bias_tau_s: float = param(
        1000.0,
        lo=1.0,
        hi=1e5,
        unit="s",
        doc="correlation time of the gyro bias drift (Gauss-Markov)",
    )
    accel_noise_density: float = param(
        0.00186,
        lo=0.0,
        hi=1.0,
        unit="m/s^2/sqrt(Hz)",
        doc="white accelerometer noise; per-sample sigma = density / sqrt(IMU step)",
    )
    accel_turn_on_bias_m_s2: float = param(0.05, lo=0.0, hi=1.0, unit="m/s^2", doc="1 sigma")
    accel_bias_drift_m_s2: float = param(0.01, lo=0.0, hi=1.0, unit="m/s^2", doc="1 sigma")
    accel_bias_tau_s: float = param(
        300.0,
        lo=1.0,
        hi=1e5,
        unit="s",
        doc="correlation time of the accelerometer bias drift (Gauss-Markov)",
    )
    # A vibration floor (a real frame's motors): white, on the accelerometer only.
    accel_vibration_m_s2: float = param(0.05, lo=0.0, hi=5.0, unit="m/s^2", doc="1 sigma")
    baro_noise_m: float = param(0.1, lo=0.0, hi=5.0, unit="m", doc="white, 1 sigma")
    baro_drift_m: float = param(0.3, lo=0.0, hi=10.0, unit="m", doc="Gauss-Markov, 1 sigma")
    baro_drift_tau_s: float = param(
        60.0, lo=1.0, hi=1e4, unit="s", doc="correlation time of the barometer drift"
    )
    baro_rate_hz: float = param(
        50.0, lo=1.0, hi=250.0, unit="Hz", doc="new barometer samples per second"
    )
    mag_rate_hz: float = param(
        100.0, lo=1.0, hi=250.0, unit="Hz", doc="new magnetometer samples per second"
    )
    gps_rate_hz: float = param(10.0, lo=1.0, hi=50.0, unit="Hz", doc="HIL_GPS fixes per second")
    gps_pos_error_m: float = param(0.3, lo=0.0, hi=20.0, unit="m", doc="horizontal, 1 sigma")
    gps_alt_error_m: float = param(0.5, lo=0.0, hi=30.0, unit="m", doc="1 sigma")
    gps_error_tau_s: float = param(
        30.0,
        lo=0.1,
        hi=1e4,
        unit="s",
        doc="correlation time of the GPS position and altitude errors",
    )
    gps_vel_noise_m_s: float = param(0.05, lo=0.0, hi=5.0, unit="m/s", doc="white, 1 sigma")
    gps_eph_m: float = param(0.8, lo=0.1, hi=50.0, unit="m", doc="reported HDOP-based accuracy")
    gps_epv_m: float = param(1.2, lo=0.1, hi=50.0, unit="m", doc="reported vertical accuracy")
    gps_satellites: int = param(12, lo=0, hi=40, doc="reported satellites visible")

    @classmethod
    def from_table(cls, table: dict, where: str = "sensors") -> HilSensorConfig:
        return from_table(cls, table, where)

    @property
    def mag_ned_gauss(self) -> np.ndarray:
        dec, inc = math.radians(self.mag_declination_deg), math.radians(self.mag_inclination_deg)
        h = self.mag_intensity_gauss * math.cos(inc)
        return np.array(
            [h * math.cos(dec), h * math.sin(dec), self.mag_intensity_gauss * math.sin(inc)]
        )


@dataclass(frozen=True)
class ImuReading:
    accel_frd_m_s2: np.ndarray
    gyro_frd_rad_s: np.ndarray
    mag_frd_gauss: np.ndarray | None  # None: no new magnetometer sample this step
    abs_pressure_hpa: float | None  # None: no new barometer sample this step
    pressure_alt_m: float
    temperature_c: float


@dataclass(frozen=True)
class GpsFix:
    lat_e7: int
    lon_e7: int
    alt_mm: int
    vel_ned_m_s: np.ndarray
    eph_m: float
    epv_m: float
    satellites: int


def ned_to_geodetic(pos_ned: np.ndarray, lat0_deg: float, lon0_deg: float, alt0_m: float):
    """(lat deg, lon deg, alt m AMSL) of a local NED position: the flat-Earth map PX4's own
    `MapProjection` inverts over a flight's few hundred metres (error < 1 mm at 1 km)."""
    lat = lat0_deg + math.degrees(float(pos_ned[0]) / _R_EARTH_M)
    lon = lon0_deg + math.degrees(
        float(pos_ned[1]) / (_R_EARTH_M * math.cos(math.radians(lat0_deg)))
    )
    return lat, lon, alt0_m - float(pos_ned[2])


def isa_pressure_hpa(alt_m: float) -> float:
    """International Standard Atmosphere pressure at an altitude (troposphere)."""
    return 1013.25 * (1.0 - 2.25577e-5 * alt_m) ** 5.25588


class _GaussMarkov:
    """First-order Gauss-Markov process with a given stationary sigma and correlation time,
    exactly discretised (so the statistics do not depend on the step)."""

    def __init__(self, sigma: float, tau_s: float, dt_s: float, n: int) -> None:
        self.a = math.exp(-dt_s / tau_s)
        self.s = sigma * math.sqrt(1.0 - self.a * self.a)
        self.sigma, self.n = sigma, n
        self.x = np.zeros(n)

    def reset(self, rng: np.random.Generator) -> None:
        self.x = rng.normal(0.0, self.sigma, self.n) if self.sigma > 0 else np.zeros(self.n)

    def step(self, rng: np.random.Generator) -> np.ndarray:
        if self.s > 0:
            self.x = self.a * self.x + rng.normal(0.0, self.s, self.n)
        return self.x


class HilSensors:
    """Sensor readings at the IMU rate (``dt_s``), baro / mag / GPS at their own rates."""

    def __init__(self, config: HilSensorConfig, dt_s: float) -> None:
        c = self.config = config
        self.dt_s = dt_s
        self._mag_ned = c.mag_ned_gauss
        self._gyro_bias = _GaussMarkov(c.gyro_bias_drift_rad_s, c.gyro_bias_tau_s, dt_s, 3)
        self._accel_bias = _GaussMarkov(c.accel_bias_drift_m_s2, c.accel_bias_tau_s, dt_s, 3)
        self._baro = _GaussMarkov(c.baro_drift_m, c.baro_drift_tau_s, dt_s, 1)
        gps_dt = 1.0 / c.gps_rate_hz
        self._gps_h = _GaussMarkov(c.gps_pos_error_m, c.gps_error_tau_s, gps_dt, 2)
        self._gps_v = _GaussMarkov(c.gps_alt_error_m, c.gps_error_tau_s, gps_dt, 1)
        # White-noise sigma per sample from a noise density at the sample rate.
        self._gyro_sigma = c.gyro_noise_density / math.sqrt(dt_s)
        self._accel_sigma = math.hypot(
            c.accel_noise_density / math.sqrt(dt_s), c.accel_vibration_m_s2
        )
        self._rng = np.random.default_rng(0)
        self._n = 0
        self._turn_on_gyro = np.zeros(3)
        self._turn_on_accel = np.zeros(3)

    def reset(self, rng: np.random.Generator) -> None:
        c = self.config
        self._rng = rng
        self._n = 0
        self._turn_on_gyro = rng.normal(0.0, c.gyro_turn_on_bias_rad_s, 3)
        self._turn_on_accel = rng.normal(0.0, c.accel_turn_on_bias_m_s2, 3)
        for gm in (self._gyro_bias, self._accel_bias, self._baro, self._gps_h, self._gps_v):
            gm.reset(rng)

    @property
    def gyro_bias_rad_s(self) -> np.ndarray:
        return self._turn_on_gyro + self._gyro_bias.x

    def imu(
        self,
        pos_ned: np.ndarray,
        q_ned_frd: np.ndarray,
        omega_frd: np.ndarray,
        specific_force_frd: np.ndarray,
    ) -> ImuReading:
        """One IMU-rate sample; the magnetometer and barometer fields only on their ticks."""
        rng, c = self._rng, self.config
        n = self._n
        self._n += 1
        gyro = omega_frd + self._turn_on_gyro + self._gyro_bias.step(rng)
        gyro = gyro + rng.normal(0.0, self._gyro_sigma, 3)
        acc = specific_force_frd + self._turn_on_accel + self._accel_bias.step(rng)
        acc = acc + rng.normal(0.0, self._accel_sigma, 3)
        drift = float(self._baro.step(rng)[0])
        alt = c.home_alt_m - float(pos_ned[2])
        mag = None
        if self._due(n, c.mag_rate_hz):
            mag = rot_from_quat(q_ned_frd).T @ self._mag_ned + rng.normal(0.0, c.mag_noise_gauss, 3)
        press = None
        baro_alt = alt + drift + (rng.normal(0.0, c.baro_noise_m) if c.baro_noise_m > 0 else 0.0)
        if self._due(n, c.baro_rate_hz):
            press = isa_pressure_hpa(baro_alt)
        # ISA temperature: what a baro's thermometer reads in still air.
        return ImuReading(acc, gyro, mag, press, baro_alt, 15.0 - 0.0065 * alt)

    def gps_due(self) -> bool:
        """True on the IMU step (the last one `imu` produced) on which a GPS fix is due."""
        return self._due(self._n - 1, self.config.gps_rate_hz)

    def _due(self, n: int, rate_hz: float) -> bool:
        """Whether step ``n`` starts a new period of ``rate_hz``: the exact mean rate even
        when it does not divide the IMU rate (100 Hz on 250 Hz steps: 2, 3, 2, 3 ...)."""
        return n == 0 or math.floor(n * self.dt_s * rate_hz + 1e-9) != math.floor(
            (n - 1) * self.dt_s * rate_hz + 1e-9
        )

    def gps(self, pos_ned: np.ndarray, vel_ned: np.ndarray) -> GpsFix:
        rng, c = self._rng, self.config
        eh = self._gps_h.step(rng)
        ev = float(self._gps_v.step(rng)[0])
        p = np.array([pos_ned[0] + eh[0], pos_ned[1] + eh[1], pos_ned[2] - ev])
        lat, lon, alt = ned_to_geodetic(p, c.home_lat_deg, c.home_lon_deg, c.home_alt_m)
        v = np.asarray(vel_ned, float) + rng.normal(0.0, c.gps_vel_noise_m_s, 3)
        return GpsFix(
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1e3),
            v,
            c.gps_eph_m,
            c.gps_epv_m,
            c.gps_satellites,
        )
