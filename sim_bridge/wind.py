"""Wind for the bundled simulator: steady mean wind, Dryden turbulence, 1-cosine gusts.

Owns the `WindModel` protocol the plant queries every step, the three layer models
(`SteadyWind`, `DrydenWind`, `OneMinusCosineGust`), their sum (`WindSum`), the typed TOML
config (`WindConfig`) and the factories `build_wind` / `load_wind`.

Conventions
-----------
- World frame NED (x north, y east, z down); altitude ``h = -pos_ned[2]``, ground at z = 0.
  SI units throughout; every wind velocity is the velocity of the air in NED, m/s.
- Directions in config are meteorological: ``direction_from_deg`` is where the wind blows
  FROM, in degrees clockwise from north (270 = westerly wind, blowing towards +east).
- "W20" is the mean wind speed at 20 ft = 6.096 m, as in MIL-F-8785C / MIL-HDBK-1797.
- Turbulence axes: u along the mean wind (the direction it blows towards), v lateral
  (u rotated +90 deg about down, i.e. to the right), w vertical and positive DOWN, so
  (u, v, w) is right-handed like NED and an updraft is negative w.
- Randomness comes only from the `numpy.random.Generator` handed to ``reset``: the same
  seed and the same query times give the same wind bit for bit.

Dryden model (MIL-HDBK-1797, low altitude, metre forms)
-------------------------------------------------------
``L_u = h / (0.177 + 0.0027001 h)^1.2``, ``L_v = L_u / 2``, ``L_w = h / 2``,
``sigma_w = 0.1 W20``, ``sigma_u = sigma_v = sigma_w / (0.177 + 0.0027001 h)^0.4``, with h
clipped to [3.048 m, 304.8 m] (10 ft keeps L_w from vanishing near the ground, 1000 ft is
the top of the low-altitude model). The shaping filters are spectral factors of the
one-sided PSDs (`DrydenParams.psd_u` etc.): H_u first order, H_v and H_w second order with
a zero. Each is discretised exactly (matrix exponential, Van Loan for the noise covariance)
at the internal sample time ``dt_s`` in a state basis whose stationary covariance is the
identity, and the state starts from that stationary distribution: the output variance is
sigma^2 from the first sample and does not depend on ``dt_s``. Between internal samples
the output is held.

Time-domain Dryden rests on Taylor's frozen-field hypothesis: a spatial field convected past
the vehicle at airspeed V, valid only for V >> sigma. A hovering multirotor violates it;
the "relative airspeed" mode uses V = max(|v_vehicle - U_mean(h)|, floor) with a floor of
about 1 m/s, which keeps the time scales L/V finite but is an engineering approximation,
not a model of turbulence seen by a hovering vehicle.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numba import njit
from scipy.linalg import expm, solve_continuous_lyapunov

from hmmpc_common.configschema import from_table, load_toml, param
from hmmpc_common.errors import ConfigError

__all__ = [
    "FT_M",
    "H20_M",
    "DrydenConfig",
    "DrydenDiscretisation",
    "DrydenParams",
    "DrydenWind",
    "GustConfig",
    "OneMinusCosineGust",
    "SteadyConfig",
    "SteadyWind",
    "WindConfig",
    "WindModel",
    "WindSum",
    "build_wind",
    "dryden_params",
    "load_wind",
]

FT_M = 0.3048
H20_M = 20.0 * FT_M  # 6.096 m: the reference height of W20
DRYDEN_MIN_ALTITUDE_M = 10.0 * FT_M
DRYDEN_MAX_ALTITUDE_M = 1000.0 * FT_M

_NOISE_ROWS = 4096  # standard normals drawn per refill; the stream does not depend on it
_CACHE_MAX = 4096  # discretisations kept per DrydenWind before the cache is flushed


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


# --------------------------------------------------------------------------------------
# Protocol
# --------------------------------------------------------------------------------------


@runtime_checkable
class WindModel(Protocol):
    """What the simulator needs from a wind layer.

    ``wind_ned`` is called with non-decreasing ``t_s`` at the plant rate (250 Hz-1 kHz). It
    returns the air velocity in NED (m/s) as a length-3 array that the caller must not
    modify (layers here return read-only arrays and may hand back the same object while
    the value is held; a read-only array once returned never changes, so callers may
    reuse what they derived from it while they get the same object back).

    Optionally a layer has a float attribute ``hold_until_s``: after a ``wind_ned(t, ...)``
    call, every call with ``t <= t' < hold_until_s`` (any position and velocity) would
    return the same read-only array without changing the layer, so a caller may skip those
    calls (`WindSum` does). ``-inf`` (or no attribute): no such promise.
    """

    def reset(self, rng: np.random.Generator) -> None:
        """Restart the layer, drawing all its randomness from ``rng``."""
        ...

    def wind_ned(self, t_s: float, pos_ned: np.ndarray, vel_ned: np.ndarray) -> np.ndarray:
        """Air velocity in NED (m/s) at time ``t_s`` for a vehicle at ``pos_ned``."""
        ...


def _from_unit_ned(direction_from_deg: float) -> np.ndarray:
    """Unit vector the wind blows towards, for a meteorological from-direction."""
    psi = math.radians(direction_from_deg)
    return np.array([-math.cos(psi), -math.sin(psi), 0.0])


# --------------------------------------------------------------------------------------
# Steady wind with optional log shear
# --------------------------------------------------------------------------------------


class SteadyWind:
    """Mean wind of speed W20 at 6.096 m from a fixed direction, optionally sheared.

    With ``shear`` the speed follows the MIL-F-8785C log profile
    ``u(h) = W20 ln(h / z0) / ln(6.096 / z0)``; ``h`` is floored at ``shear_floor_m`` (> z0)
    so the logarithm stays positive near and below the ground. Without shear the wind is
    W20 at every altitude.

    Parameters
    ----------
    w20_m_s : float
        Mean wind speed at 20 ft (6.096 m), m/s, >= 0.
    direction_from_deg : float
        Direction the wind blows FROM, degrees clockwise from north.
    shear : bool
        Follow the log profile instead of a constant speed.
    z0_m : float
        Surface roughness length (0.15 m ~ MIL-F-8785C "Category C" terminal flight phase).
    shear_floor_m : float
        Lowest altitude used in the profile, m; must exceed ``z0_m``.
    """

    def __init__(
        self,
        w20_m_s: float,
        direction_from_deg: float,
        *,
        shear: bool = False,
        z0_m: float = 0.15,
        shear_floor_m: float = 1.0,
    ) -> None:
        if not (math.isfinite(w20_m_s) and w20_m_s >= 0.0):
            raise ValueError(f"w20_m_s = {w20_m_s!r}: must be finite and >= 0")
        if not (z0_m > 0.0 and shear_floor_m > z0_m):
            raise ValueError(f"need 0 < z0_m ({z0_m}) < shear_floor_m ({shear_floor_m})")
        self.w20_m_s = float(w20_m_s)
        self.direction_from_deg = float(direction_from_deg)
        self.shear = bool(shear)
        self.z0_m = float(z0_m)
        self.shear_floor_m = float(shear_floor_m)
        self.to_unit_ned = _frozen(_from_unit_ned(direction_from_deg))
        self.to_n, self.to_e = float(self.to_unit_ned[0]), float(self.to_unit_ned[1])
        self._log_ref = math.log(H20_M / self.z0_m)
        self._const = _frozen(self.w20_m_s * self.to_unit_ned)
        self._h_last = math.nan
        self._out = self._const
        # Without shear the value never changes; with it, it follows the altitude.
        self.hold_until_s = -math.inf if self.shear else math.inf

    def speed_at(self, altitude_m: float) -> float:
        """Mean wind speed (m/s) at altitude ``altitude_m``."""
        if not self.shear:
            return self.w20_m_s
        h = max(altitude_m, self.shear_floor_m)
        return self.w20_m_s * math.log(h / self.z0_m) / self._log_ref

    def mean_ned(self, altitude_m: float) -> np.ndarray:
        """Mean wind velocity in NED (m/s) at altitude ``altitude_m``."""
        return self.speed_at(altitude_m) * self.to_unit_ned

    def reset(self, rng: np.random.Generator) -> None:
        """No randomness; clears the altitude cache."""
        self._h_last = math.nan
        self._out = self._const

    def wind_ned(self, t_s: float, pos_ned: np.ndarray, vel_ned: np.ndarray) -> np.ndarray:
        """Mean wind at the vehicle's altitude (NED, m/s)."""
        if not self.shear:
            return self._const
        h = -float(pos_ned[2])
        if h != self._h_last:  # a hovering vehicle repeats its altitude: skip the log
            self._h_last = h
            self._out = _frozen(self.speed_at(h) * self.to_unit_ned)
        return self._out


# --------------------------------------------------------------------------------------
# Dryden turbulence
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class DrydenParams:
    """Dryden intensities, length scales and spectra at one (h, V) operating point."""

    w20_m_s: float
    altitude_m: float  #: altitude actually used (after clipping / bucketing), m
    airspeed_m_s: float  #: airspeed V used for the time scales L / V, m/s
    L_u_m: float
    L_v_m: float
    L_w_m: float
    sigma_u_m_s: float
    sigma_v_m_s: float
    sigma_w_m_s: float

    @staticmethod
    def _psd_first(omega: Any, sigma: float, length: float, v: float) -> np.ndarray:
        x = length * np.asarray(omega, dtype=float) / v
        return (2.0 * sigma**2 * length / (math.pi * v)) / (1.0 + x * x)

    @staticmethod
    def _psd_second(omega: Any, sigma: float, length: float, v: float) -> np.ndarray:
        x2 = (length * np.asarray(omega, dtype=float) / v) ** 2
        return (2.0 * sigma**2 * length / (math.pi * v)) * (1.0 + 12.0 * x2) / (1.0 + 4.0 * x2) ** 2

    def psd_u(self, omega: Any) -> np.ndarray:
        """One-sided longitudinal PSD, (m/s)^2/(rad/s); integral over 0..inf = sigma_u^2."""
        return self._psd_first(omega, self.sigma_u_m_s, self.L_u_m, self.airspeed_m_s)

    def psd_v(self, omega: Any) -> np.ndarray:
        """One-sided lateral PSD, (m/s)^2/(rad/s); integral over 0..inf = sigma_v^2."""
        return self._psd_second(omega, self.sigma_v_m_s, self.L_v_m, self.airspeed_m_s)

    def psd_w(self, omega: Any) -> np.ndarray:
        """One-sided vertical PSD, (m/s)^2/(rad/s); integral over 0..inf = sigma_w^2."""
        return self._psd_second(omega, self.sigma_w_m_s, self.L_w_m, self.airspeed_m_s)

    def as_dict(self) -> dict[str, Any]:
        """Per-axis sigma and length scale plus the operating point, JSON-ready."""
        return {
            "w20_m_s": self.w20_m_s,
            "altitude_m": self.altitude_m,
            "airspeed_m_s": self.airspeed_m_s,
            "u": {"sigma_m_s": self.sigma_u_m_s, "L_m": self.L_u_m},
            "v": {"sigma_m_s": self.sigma_v_m_s, "L_m": self.L_v_m},
            "w": {"sigma_m_s": self.sigma_w_m_s, "L_m": self.L_w_m},
        }


def dryden_params(
    w20_m_s: float,
    altitude_m: float,
    airspeed_m_s: float,
    *,
    min_altitude_m: float = DRYDEN_MIN_ALTITUDE_M,
    max_altitude_m: float = DRYDEN_MAX_ALTITUDE_M,
) -> DrydenParams:
    """MIL-HDBK-1797 low-altitude Dryden parameters (metre forms).

    Parameters
    ----------
    w20_m_s : float
        Mean wind speed at 6.096 m (15 / 30 / 45 kt = light / moderate / severe).
    altitude_m : float
        Altitude above ground, m; clipped to [min_altitude_m, max_altitude_m].
    airspeed_m_s : float
        Airspeed V > 0 that converts length scales to time scales.

    Returns
    -------
    DrydenParams
    """
    h = min(max(float(altitude_m), min_altitude_m), max_altitude_m)
    d = 0.177 + 0.0027001 * h
    l_u = h / d**1.2
    sigma_w = 0.1 * w20_m_s
    sigma_u = sigma_w / d**0.4
    return DrydenParams(
        w20_m_s=float(w20_m_s),
        altitude_m=h,
        airspeed_m_s=float(airspeed_m_s),
        L_u_m=l_u,
        L_v_m=0.5 * l_u,
        L_w_m=0.5 * h,
        sigma_u_m_s=sigma_u,
        sigma_v_m_s=sigma_u,
        sigma_w_m_s=sigma_w,
    )


def _unit_realisations() -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """State-space realisations (A, B, C) of the shaping filters for sigma = 1, L/V = 1 s.

    Driven by unit-intensity white noise, so the one-sided PSD is |G|^2 / pi and G carries
    the sqrt(pi) that H (MIL-HDBK-1797 form, with 1/sqrt(pi)) leaves out:
    G_u = sqrt(2) / (1 + s), G_vw = sqrt(2) (1 + 2 sqrt(3) s) / (1 + 2 s)^2. The basis is
    chosen so the stationary state covariance is I; then for time scale tau the filter is
    (A / tau, B / sqrt(tau), sigma C) in the same basis, and a state carried across an
    (h, V) change stays a sample of the new stationary distribution.
    """
    first = (np.array([[-1.0]]), np.array([[math.sqrt(2.0)]]), np.array([[1.0]]))
    # Controllable canonical form of (sqrt(6)/2 s + sqrt(2)/4) / (s^2 + s + 1/4).
    a = np.array([[0.0, 1.0], [-0.25, -1.0]])
    b = np.array([[0.0], [1.0]])
    c = np.array([[math.sqrt(2.0) / 4.0, math.sqrt(6.0) / 2.0]])
    p = solve_continuous_lyapunov(a, -b @ b.T)
    t = np.linalg.cholesky(p)
    ti = np.linalg.inv(t)
    second = (ti @ a @ t, ti @ b, c @ t)
    return first, second


_UNIT_U, _UNIT_VW = _unit_realisations()


def _van_loan(a: np.ndarray, q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of dx = A x dt + dW, E[dW dW^T] = Q dt: (Ad, Qd)."""
    n = a.shape[0]
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n] = -a * dt
    m[:n, n:] = q * dt
    m[n:, n:] = a.T * dt
    e = expm(m)
    ad = e[n:, n:].T
    qd = ad @ e[:n, n:]
    return ad, 0.5 * (qd + qd.T)


def _sqrt_psd(q: np.ndarray) -> np.ndarray:
    """A square root S with S S^T = Q; eigen-based because Qd of the second-order filters
    has eigenvalues ~dt and ~dt^3 and Cholesky can fail on rounding at small dt."""
    lam, vec = np.linalg.eigh(q)
    return vec * np.sqrt(np.clip(lam, 0.0, None))


@dataclasses.dataclass(frozen=True, eq=False)
class DrydenDiscretisation:
    """The exact discrete-time Dryden filter bank at one (h, V, dt).

    State x (5,) = [u (1), v (2), w (2)], stationary covariance I. One internal step is
    ``x <- ad @ x + ld @ n`` with ``n ~ N(0, I_5)``; outputs are ``c_axes @ x`` (u, v, w) and
    ``c_ned @ x`` (NED). ``qd = ld @ ld.T`` is the Van Loan noise covariance.
    """

    params: DrydenParams
    dt_s: float
    ad: np.ndarray
    qd: np.ndarray
    ld: np.ndarray
    c_axes: np.ndarray
    c_ned: np.ndarray

    #: state slices of the u, v and w filters
    AXIS_STATES = (slice(0, 1), slice(1, 3), slice(3, 5))


def _discretise(params: DrydenParams, dt_s: float, r_ned_axes: np.ndarray) -> DrydenDiscretisation:
    ad = np.zeros((5, 5))
    qd = np.zeros((5, 5))
    ld = np.zeros((5, 5))
    c_axes = np.zeros((3, 5))
    v = params.airspeed_m_s
    axes = (
        (_UNIT_U, params.L_u_m, params.sigma_u_m_s),
        (_UNIT_VW, params.L_v_m, params.sigma_v_m_s),
        (_UNIT_VW, params.L_w_m, params.sigma_w_m_s),
    )
    for i, ((a, b, c), length, sigma) in enumerate(axes):
        s = DrydenDiscretisation.AXIS_STATES[i]
        tau = length / v
        ad_i, qd_i = _van_loan(a / tau, (b @ b.T) / tau, dt_s)
        ad[s, s] = ad_i
        qd[s, s] = qd_i
        ld[s, s] = _sqrt_psd(qd_i)
        c_axes[i, s] = sigma * c[0]
    c_ned = np.ascontiguousarray(r_ned_axes @ c_axes)
    return DrydenDiscretisation(
        params=params,
        dt_s=dt_s,
        ad=_frozen(ad),
        qd=_frozen(qd),
        ld=_frozen(ld),
        c_axes=_frozen(c_axes),
        c_ned=_frozen(c_ned),
    )


@njit(cache=True, inline="always")
def _dryden_state_step(ad, ld, x, tmp, noise, row):  # pragma: no cover - compiled
    """x <- ad @ x + ld @ noise[row]."""
    nx = x.shape[0]
    for i in range(nx):
        s = 0.0
        for j in range(nx):
            s += ad[i, j] * x[j]
        for j in range(nx):
            s += ld[i, j] * noise[row, j]
        tmp[i] = s
    for i in range(nx):
        x[i] = tmp[i]


@njit(cache=True)
def _dryden_run(ad, ld, cn, x, tmp, noise, row0, n, out, out_row0):  # pragma: no cover - compiled
    """Advance x by n steps on noise rows row0.. and write every NED output to out.

    The batch path (`DrydenWind.generate`); `_dryden_run_last` is the same arithmetic
    (same loops, no fastmath) for the hot path, so both give the same bits.
    """
    for k in range(n):
        _dryden_state_step(ad, ld, x, tmp, noise, row0 + k)
        for r in range(3):
            s = 0.0
            for j in range(x.shape[0]):
                s += cn[r, j] * x[j]
            out[out_row0 + k, r] = s


@njit(cache=True)
def _dryden_run_last(ad, ld, cn, x, tmp, noise, row0, n, out):  # pragma: no cover - compiled
    """As `_dryden_run`, writing only the last output to ``out`` (shape (3,))."""
    for k in range(n):
        _dryden_state_step(ad, ld, x, tmp, noise, row0 + k)
    for r in range(3):
        s = 0.0
        for j in range(x.shape[0]):
            s += cn[r, j] * x[j]
        out[r] = s


class DrydenWind:
    """Dryden turbulence (MIL-HDBK-1797 low altitude), exactly discretised.

    Parameters
    ----------
    w20_m_s : float
        Mean wind speed at 6.096 m that sets the intensities (sigma_w = 0.1 W20).
    altitude_m : float or None
        Fixed altitude for the parameters; None follows the vehicle (``-pos_ned[2]``),
        quantised to ``altitude_bucket_m`` buckets.
    airspeed_m_s : float or None
        Fixed airspeed V; None is relative mode, V = max(|v_vehicle - U_mean(h)|,
        ``airspeed_floor_m_s``) quantised to relative buckets of ``airspeed_bucket_rel``,
        with U_mean from ``mean_wind`` (zero without one). See the module docstring for
        Taylor's frozen-field caveat.
    dt_s : float
        Internal sample time; the filter steps on the grid t0 + k dt_s (t0 = first call)
        and the output is held in between.
    direction_from_deg : float or None
        Mean wind from-direction that orients the u axis; None takes it from
        ``mean_wind``, or 0 (u axis pointing south) without one.
    mean_wind : SteadyWind or None
        The mean-wind layer used for relative airspeed and the default direction.
    min_altitude_m : float
        Lower clip of h in the Dryden formulas (10 ft).

    Notes
    -----
    The (h, V) discretisation is recomputed only when h or V leaves its bucket, and is
    cached per bucket; the state lives in a basis with stationary covariance I for every
    (h, V), so switching buckets needs no state transformation.
    """

    def __init__(
        self,
        w20_m_s: float,
        *,
        altitude_m: float | None = None,
        airspeed_m_s: float | None = None,
        dt_s: float = 0.01,
        direction_from_deg: float | None = None,
        mean_wind: SteadyWind | None = None,
        airspeed_floor_m_s: float = 1.0,
        min_altitude_m: float = DRYDEN_MIN_ALTITUDE_M,
        airspeed_bucket_rel: float = 0.05,
        altitude_bucket_m: float = 0.5,
    ) -> None:
        if not (math.isfinite(w20_m_s) and w20_m_s >= 0.0):
            raise ValueError(f"w20_m_s = {w20_m_s!r}: must be finite and >= 0")
        if altitude_m is not None and not (math.isfinite(altitude_m) and altitude_m >= 0.0):
            raise ValueError(f"altitude_m = {altitude_m!r}: must be finite and >= 0")
        if airspeed_m_s is not None and not (math.isfinite(airspeed_m_s) and airspeed_m_s > 0):
            raise ValueError(f"airspeed_m_s = {airspeed_m_s!r}: must be finite and > 0")
        for name, val in (
            ("dt_s", dt_s),
            ("airspeed_floor_m_s", airspeed_floor_m_s),
            ("min_altitude_m", min_altitude_m),
            ("airspeed_bucket_rel", airspeed_bucket_rel),
            ("altitude_bucket_m", altitude_bucket_m),
        ):
            if not (math.isfinite(val) and val > 0.0):
                raise ValueError(f"{name} = {val!r}: must be finite and > 0")
        self.w20_m_s = float(w20_m_s)
        self.altitude_m = altitude_m
        self.airspeed_m_s = airspeed_m_s
        self.dt_s = float(dt_s)
        self.mean_wind = mean_wind
        if direction_from_deg is None:
            direction_from_deg = 0.0 if mean_wind is None else mean_wind.direction_from_deg
        self.direction_from_deg = float(direction_from_deg)
        self.airspeed_floor_m_s = float(airspeed_floor_m_s)
        self.min_altitude_m = float(min_altitude_m)
        self._h_bucket = float(altitude_bucket_m)
        self._log_v_bucket = math.log1p(airspeed_bucket_rel)

        u_hat = _from_unit_ned(self.direction_from_deg)
        v_hat = np.array([-u_hat[1], u_hat[0], 0.0])  # u rotated +90 deg about down
        self._r_ned_axes = np.column_stack([u_hat, v_hat, [0.0, 0.0, 1.0]])

        self._cache: dict[tuple[Any, Any], DrydenDiscretisation] = {}
        self._disc: DrydenDiscretisation | None = None
        self._key: tuple[Any, Any] | None = None
        self._follow = altitude_m is None or airspeed_m_s is None
        if not self._follow:
            self._select_key(("fixed", "fixed"))

        self._rng: np.random.Generator | None = None
        self._x = np.zeros(5)
        self._tmp = np.zeros(5)
        self._noise = np.zeros((_NOISE_ROWS, 5))
        self._ni = _NOISE_ROWS
        self._k = -1  # index of the current internal sample; -1 = grid not anchored yet
        self._t0 = 0.0
        self._out = _frozen(np.zeros(3))
        self.hold_until_s = -math.inf  # see `WindModel`; set by `_held_until`

    # ---- parameters and discretisations -------------------------------------------------

    def _bucket_values(self, key: tuple[Any, Any]) -> tuple[float, float]:
        kh, kv = key
        if kh == "fixed":
            h = float(self.altitude_m)  # type: ignore[arg-type]
        else:
            h = max(kh * self._h_bucket, self.min_altitude_m)
        v = float(self.airspeed_m_s) if kv == "fixed" else math.exp(kv * self._log_v_bucket)  # type: ignore[arg-type]
        return h, v

    def _select_key(self, key: tuple[Any, Any]) -> None:
        disc = self._cache.get(key)
        if disc is None:
            if len(self._cache) >= _CACHE_MAX:
                self._cache.clear()
            h, v = self._bucket_values(key)
            disc = self.discretisation_for(h, v)
            self._cache[key] = disc
        self._disc = disc
        self._key = key

    def discretisation_for(self, altitude_m: float, airspeed_m_s: float) -> DrydenDiscretisation:
        """The exact discrete filter bank this model would use at (h, V) (not cached)."""
        p = dryden_params(
            self.w20_m_s, altitude_m, airspeed_m_s, min_altitude_m=self.min_altitude_m
        )
        return _discretise(p, self.dt_s, self._r_ned_axes)

    @property
    def discretisation(self) -> DrydenDiscretisation:
        """The discretisation in use (after the last ``wind_ned`` call in follow modes)."""
        if self._disc is None:
            raise RuntimeError(
                "DrydenWind follows the vehicle: no operating point until the first "
                "wind_ned call (use discretisation_for(h, V))"
            )
        return self._disc

    @property
    def params(self) -> DrydenParams:
        """Dryden parameters at the operating point in use."""
        return self.discretisation.params

    def stats(self) -> dict[str, Any]:
        """Per-axis ``sigma_m_s`` and ``L_m`` plus the V, h, W20 and dt used (JSON-ready)."""
        out = self.params.as_dict()
        out["dt_s"] = self.dt_s
        return out

    def psd_u(self, omega: Any) -> np.ndarray:
        """Analytic one-sided u PSD at the operating point in use, (m/s)^2/(rad/s)."""
        return self.params.psd_u(omega)

    def psd_v(self, omega: Any) -> np.ndarray:
        """Analytic one-sided v PSD at the operating point in use, (m/s)^2/(rad/s)."""
        return self.params.psd_v(omega)

    def psd_w(self, omega: Any) -> np.ndarray:
        """Analytic one-sided w PSD at the operating point in use, (m/s)^2/(rad/s)."""
        return self.params.psd_w(omega)

    # ---- sampling ---------------------------------------------------------------------

    def reset(self, rng: np.random.Generator) -> None:
        """Draw a new stationary initial state from ``rng`` and un-anchor the time grid."""
        self._rng = rng
        self._x = rng.standard_normal(5)  # stationary covariance is I in this basis
        self._ni = _NOISE_ROWS
        self._k = -1
        self._out = _frozen(np.zeros(3))
        self.hold_until_s = -math.inf

    def _held_until(self) -> None:
        # wind_ned steps at t once floor((t - t0) / dt + 1e-6) > k. Below t0 + (k + 1 - 1e-5)
        # dt that quotient stays short of k + 1 - 9e-6 (its rounding error is ~1e-16 (k + 1),
        # far below 1e-6 for any reachable k), so no step, and the operating point, read only
        # when stepping, does not matter: the held array is returned as is.
        self.hold_until_s = self._t0 + (self._k + 1 - 1e-5) * self.dt_s

    def _update_operating_point(self, pos_ned: np.ndarray, vel_ned: np.ndarray) -> None:
        # Python floats throughout: numpy scalar arithmetic would dominate this path.
        h_raw = -float(pos_ned[2])
        if self.altitude_m is None:
            h = min(max(h_raw, self.min_altitude_m), DRYDEN_MAX_ALTITUDE_M)
            kh: Any = round(h / self._h_bucket)
        else:
            kh = "fixed"
        if self.airspeed_m_s is None:
            dn, de, dd = vel_ned.tolist()
            mean = self.mean_wind
            if mean is not None:
                s = mean.speed_at(h_raw)
                dn -= s * mean.to_n
                de -= s * mean.to_e
            v = max(math.sqrt(dn * dn + de * de + dd * dd), self.airspeed_floor_m_s)
            kv: Any = round(math.log(v) / self._log_v_bucket)
        else:
            kv = "fixed"
        if (kh, kv) != self._key:
            self._select_key((kh, kv))

    def _advance(self, n: int, out: np.ndarray | None = None, out_row0: int = 0) -> None:
        """Step the filter n >= 1 times; every output row goes to ``out[out_row0:]`` if given."""
        disc = self._disc
        assert disc is not None and self._rng is not None
        last = np.empty(3)
        done = 0
        while done < n:
            if self._ni == _NOISE_ROWS:
                self._noise = self._rng.standard_normal((_NOISE_ROWS, 5))
                self._ni = 0
            m = min(n - done, _NOISE_ROWS - self._ni)
            if out is None:
                _dryden_run_last(
                    disc.ad, disc.ld, disc.c_ned, self._x, self._tmp, self._noise, self._ni, m, last
                )
            else:
                _dryden_run(
                    disc.ad,
                    disc.ld,
                    disc.c_ned,
                    self._x,
                    self._tmp,
                    self._noise,
                    self._ni,
                    m,
                    out,
                    out_row0 + done,
                )
            self._ni += m
            done += m
        self._k += n
        self._out = _frozen(last if out is None else out[out_row0 + n - 1].copy())
        self._held_until()

    def _anchor(self, t_s: float) -> None:
        """Start the grid at t_s: sample 0 is the projection of the initial state."""
        assert self._disc is not None
        last = np.empty(3)
        # Zero steps of the same kernel: the projection arithmetic is shared with the path.
        _dryden_run_last(
            self._disc.ad,
            self._disc.ld,
            self._disc.c_ned,
            self._x,
            self._tmp,
            self._noise,
            0,
            0,
            last,
        )
        self._t0 = float(t_s)
        self._k = 0
        self._out = _frozen(last)
        self._held_until()

    def wind_ned(self, t_s: float, pos_ned: np.ndarray, vel_ned: np.ndarray) -> np.ndarray:
        """Turbulence velocity in NED (m/s), held between internal samples."""
        k = self._k
        if k < 0:
            if self._rng is None:
                raise RuntimeError("DrydenWind.reset(rng) must be called before wind_ned")
            self._update_operating_point(pos_ned, vel_ned)
            self._anchor(t_s)
            return self._out
        # The small offset keeps t = t0 + k dt (rounded) on sample k, not k - 1.
        n = math.floor((t_s - self._t0) / self.dt_s + 1e-6) - k
        if n <= 0:
            return self._out
        if self._follow:
            self._update_operating_point(pos_ned, vel_ned)
        ni = self._ni
        if n == 1 and ni < _NOISE_ROWS:
            # Common case at plant rate: one step, no refill; skip the general loop.
            disc = self._disc
            last = np.empty(3)
            _dryden_run_last(
                disc.ad, disc.ld, disc.c_ned, self._x, self._tmp, self._noise, ni, 1, last
            )
            self._ni = ni + 1
            self._k = k + 1
            last.flags.writeable = False
            self._out = last
            self.hold_until_s = self._t0 + (k + 2 - 1e-5) * self.dt_s  # `_held_until`
        else:
            self._advance(n)
        return self._out

    def generate(self, n_samples: int) -> np.ndarray:
        """Batch path: the next ``n_samples`` internal samples in NED, shape (n, 3).

        Fixed altitude and airspeed only. On a freshly reset model the grid is anchored at
        t = 0 and the first row is the initial sample, so the rows equal
        ``wind_ned(k * dt_s, ...)`` for k = 0, 1, ... bit for bit (same arithmetic).
        """
        if self._follow:
            raise RuntimeError("generate() needs fixed altitude_m and airspeed_m_s")
        if self._rng is None:
            raise RuntimeError("DrydenWind.reset(rng) must be called before generate")
        n_samples = int(n_samples)
        out = np.empty((max(n_samples, 0), 3))
        start = 0
        if n_samples > 0 and self._k < 0:
            self._anchor(0.0)
            out[0] = self._out
            start = 1
        if n_samples > start:
            self._advance(n_samples - start, out, start)
        return out


# --------------------------------------------------------------------------------------
# Discrete gust
# --------------------------------------------------------------------------------------


class OneMinusCosineGust:
    """MIL-F-8785C 1-cosine discrete gust, timed in seconds.

    ``v(t) = (peak / 2) (1 - cos(pi (t - t_start) / rise_time))`` along ``direction_ned``.
    Shape ``"full"`` rises and falls back over 2 rise_time (peak at t_start + rise_time,
    zero from t_start + 2 rise_time); ``"rise_hold"`` is the MIL-F-8785C step-like form that
    holds the peak after t_start + rise_time. The spec writes the rise as a distance d_m
    flown at airspeed V; here rise_time = d_m / V is given directly.

    Parameters
    ----------
    t_start_s : float
        Gust onset, s; zero before.
    peak_m_s : float
        Peak gust speed v_m, m/s.
    direction_ned : array_like
        Direction of the gust velocity in NED (normalised here; must be non-zero).
    rise_time_s : float
        Time from onset to peak, s (> 0).
    shape : {"full", "rise_hold"}
    """

    def __init__(
        self,
        t_start_s: float,
        peak_m_s: float,
        direction_ned: Sequence[float] | np.ndarray,
        rise_time_s: float,
        shape: str = "full",
    ) -> None:
        d = np.asarray(direction_ned, dtype=float).reshape(3)
        norm = float(np.linalg.norm(d))
        if not (math.isfinite(norm) and norm > 0.0):
            raise ValueError(f"direction_ned = {list(d)}: must be a finite non-zero vector")
        if not (math.isfinite(rise_time_s) and rise_time_s > 0.0):
            raise ValueError(f"rise_time_s = {rise_time_s!r}: must be > 0")
        if shape not in ("full", "rise_hold"):
            raise ValueError(f"shape = {shape!r}: allowed 'full', 'rise_hold'")
        self.t_start_s = float(t_start_s)
        self.peak_m_s = float(peak_m_s)
        self.rise_time_s = float(rise_time_s)
        self.shape = shape
        self.unit_ned = _frozen(d / norm)
        self.t_peak_s = self.t_start_s + self.rise_time_s
        self.t_end_s = self.t_start_s + 2.0 * self.rise_time_s if shape == "full" else math.inf
        self._zero = _frozen(np.zeros(3))
        self._peak = _frozen(self.peak_m_s * self.unit_ned)
        self.hold_until_s = -math.inf  # see `WindModel`; set by `wind_ned`

    def magnitude(self, t_s: float) -> float:
        """Gust speed along ``unit_ned`` at time ``t_s``, m/s."""
        if t_s <= self.t_start_s or t_s >= self.t_end_s:
            return 0.0
        if self.shape == "rise_hold" and t_s >= self.t_peak_s:
            return self.peak_m_s
        return (
            0.5
            * self.peak_m_s
            * (1.0 - math.cos(math.pi * (t_s - self.t_start_s) / self.rise_time_s))
        )

    def reset(self, rng: np.random.Generator) -> None:
        """Deterministic layer: nothing to draw."""
        self.hold_until_s = -math.inf

    def wind_ned(self, t_s: float, pos_ned: np.ndarray, vel_ned: np.ndarray) -> np.ndarray:
        """Gust velocity in NED (m/s)."""
        # hold_until_s: zero up to the onset, then zero (or the held peak) for good.
        if t_s <= self.t_start_s:
            self.hold_until_s = self.t_start_s
            return self._zero
        if t_s >= self.t_end_s:
            self.hold_until_s = math.inf
            return self._zero
        if self.shape == "rise_hold" and t_s >= self.t_peak_s:
            self.hold_until_s = math.inf
            return self._peak
        self.hold_until_s = -math.inf
        return _frozen(self.magnitude(t_s) * self.unit_ned)


# --------------------------------------------------------------------------------------
# Sum of layers
# --------------------------------------------------------------------------------------


class WindSum:
    """Sum of named wind layers with independent random streams.

    On ``reset(rng)`` each layer gets its own Generator seeded from
    ``SeedSequence(base.entropy, spawn_key=base.spawn_key + (crc32(name),))``, where ``base``
    is one child spawned from ``rng``'s seed sequence (so ``rng``'s own stream is not
    consumed and each reset gives fresh streams). A layer's stream depends only on the seed
    and its name: adding, removing or reordering other layers leaves it unchanged.

    Parameters
    ----------
    layers : mapping of name to WindModel, or sequence of WindModel
        A sequence is named ``"<ClassName>[i]"`` with i counted per class.
    """

    def __init__(self, layers: Mapping[str, WindModel] | Sequence[WindModel] = ()) -> None:
        if isinstance(layers, Mapping):
            named = dict(layers)
        else:
            named = {}
            counts: dict[str, int] = {}
            for layer in layers:
                cls = type(layer).__name__
                i = counts.get(cls, 0)
                counts[cls] = i + 1
                named[f"{cls}[{i}]"] = layer
        self.layers: dict[str, WindModel] = named
        self._list = tuple(named.values())
        self._zero = _frozen(np.zeros(3))
        # The layer outputs the cached sum was made of and the sum; reused while every layer
        # hands back the same (identical object) read-only array.
        self._parts: list[np.ndarray] = []
        self._sum = self._zero
        # Per layer, its ``hold_until_s`` after its last call (`WindModel`): before then the
        # call is skipped (it would return parts[i] again). The sum itself holds until the
        # earliest of them (only while it is cached).
        self._until = [-math.inf] * len(self._list)
        self._sum_until = -math.inf

    def reset(self, rng: np.random.Generator) -> None:
        """Reset every layer with its own child generator derived from ``rng``."""
        self._parts = []
        self._until = [-math.inf] * len(self._list)
        self._sum_until = -math.inf
        bitgen = rng.bit_generator
        seed_seq = getattr(bitgen, "seed_seq", None)
        if isinstance(seed_seq, np.random.SeedSequence):
            base = seed_seq.spawn(1)[0]
        else:  # a bit generator without a SeedSequence: derive one from its stream
            base = np.random.SeedSequence(int(rng.integers(2**63)))
        for name, layer in self.layers.items():
            child = np.random.SeedSequence(
                base.entropy,
                spawn_key=(*base.spawn_key, zlib.crc32(name.encode())),
                pool_size=base.pool_size,
            )
            layer.reset(np.random.Generator(type(bitgen)(child)))

    def wind_ned(self, t_s: float, pos_ned: np.ndarray, vel_ned: np.ndarray) -> np.ndarray:
        """Sum of the layers' wind velocities in NED (m/s)."""
        if t_s < self._sum_until:  # every layer holds: the cached sum stands
            return self._sum
        layers = self._list
        if not layers:
            return self._zero
        if len(layers) == 1:
            return layers[0].wind_ned(t_s, pos_ned, vel_ned)
        old = self._parts
        until = self._until
        if old:
            # Skip the layers that promised to hold (see `WindModel`): same array again.
            parts = list(old)
            for i, layer in enumerate(layers):
                if not t_s < until[i]:
                    parts[i] = layer.wind_ned(t_s, pos_ned, vel_ned)
                    until[i] = getattr(layer, "hold_until_s", -math.inf)
        else:
            parts = [layer.wind_ned(t_s, pos_ned, vel_ned) for layer in layers]
            self._until = until = [getattr(la, "hold_until_s", -math.inf) for la in layers]
        # Layers hold their value between samples (Dryden at its dt, a gust outside its
        # window) and return the same read-only array meanwhile: then so does the sum. A
        # writeable part may change in place, so its sum is never reused.
        if old:
            for a, b in zip(parts, old, strict=True):
                if a is not b:
                    break
            else:
                self._sum_until = min(until)
                return self._sum
        acc = parts[0]
        reuse = not acc.flags.writeable
        for part in parts[1:]:
            acc = acc + part
            reuse = reuse and not part.flags.writeable
        if not reuse:
            self._parts = []
            self._sum_until = -math.inf
            return acc
        self._parts = parts
        self._sum = _frozen(acc)
        self._sum_until = min(until)
        return acc


# --------------------------------------------------------------------------------------
# Typed config
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, kw_only=True)
class SteadyConfig:
    """``[steady]``: mean wind, see `SteadyWind`."""

    w20_m_s: float = param(lo=0.0, hi=60.0, unit="m/s", doc="mean wind at 6.096 m")
    direction_from_deg: float = param(
        lo=-360.0, hi=360.0, unit="deg", doc="blowing FROM, clockwise from north"
    )
    shear: bool = param(False, doc="MIL-F-8785C log profile")
    z0_m: float = param(0.15, lo=0.0, lo_open=True, hi=3.0, unit="m", doc="roughness length")
    shear_floor_m: float = param(1.0, lo=0.0, lo_open=True, hi=100.0, unit="m")

    def validate(self) -> None:
        if self.shear_floor_m <= self.z0_m:
            raise ConfigError(
                f"steady.shear_floor_m = {self.shear_floor_m!r}: must exceed "
                f"steady.z0_m = {self.z0_m!r}"
            )


@dataclasses.dataclass(frozen=True, kw_only=True)
class DrydenConfig:
    """``[dryden]``: turbulence, see `DrydenWind` (omitted optional keys = follow vehicle)."""

    w20_m_s: float = param(lo=0.0, hi=60.0, unit="m/s", doc="sets sigma_w = 0.1 W20")
    altitude_m: float | None = param(None, lo=0.0, hi=DRYDEN_MAX_ALTITUDE_M, unit="m")
    airspeed_m_s: float | None = param(None, lo=0.0, lo_open=True, hi=200.0, unit="m/s")
    dt_s: float = param(0.01, lo=0.0, lo_open=True, hi=1.0, unit="s")
    direction_from_deg: float | None = param(None, lo=-360.0, hi=360.0, unit="deg")
    airspeed_floor_m_s: float = param(1.0, lo=0.0, lo_open=True, hi=50.0, unit="m/s")
    min_altitude_m: float = param(
        DRYDEN_MIN_ALTITUDE_M, lo=0.0, lo_open=True, hi=DRYDEN_MAX_ALTITUDE_M, unit="m"
    )
    airspeed_bucket_rel: float = param(0.05, lo=0.0, lo_open=True, hi=1.0)
    altitude_bucket_m: float = param(0.5, lo=0.0, lo_open=True, hi=100.0, unit="m")


@dataclasses.dataclass(frozen=True, kw_only=True)
class GustConfig:
    """``[[gusts]]``: one 1-cosine gust, see `OneMinusCosineGust`."""

    t_start_s: float = param(lo=0.0, unit="s")
    peak_m_s: float = param(lo=0.0, hi=60.0, unit="m/s")
    direction_ned: tuple[float, ...] = param(length=3, doc="NED, normalised on load")
    rise_time_s: float = param(lo=0.0, lo_open=True, hi=600.0, unit="s")
    shape: str = param("full", choices=("full", "rise_hold"))

    def validate(self) -> None:
        if not any(self.direction_ned):
            raise ConfigError(f"direction_ned = {list(self.direction_ned)!r}: must be non-zero")


@dataclasses.dataclass(frozen=True, kw_only=True)
class WindConfig:
    """A wind file: optional ``[steady]``, ``[dryden]`` and ``[[gusts]]``; empty = calm."""

    steady: SteadyConfig | None = dataclasses.field(default=None)
    dryden: DrydenConfig | None = dataclasses.field(default=None)
    gusts: tuple[GustConfig, ...] = param(())


def build_wind(table: Mapping[str, Any] | WindConfig) -> WindSum:
    """Build the wind from a TOML table (validated) or a `WindConfig`.

    Layers are named ``"steady"``, ``"dryden"`` and ``"gust[i]"`` (their random streams
    depend on these names, see `WindSum`). The Dryden layer takes its direction and, in
    relative-airspeed mode, the mean wind from the steady layer when there is one.

    Raises
    ------
    ConfigError
        On unknown keys, wrong types or out-of-range values (message names the key).
    """
    cfg = table if isinstance(table, WindConfig) else from_table(WindConfig, dict(table))
    layers: dict[str, WindModel] = {}
    steady = None
    if cfg.steady is not None:
        s = cfg.steady
        steady = SteadyWind(
            s.w20_m_s,
            s.direction_from_deg,
            shear=s.shear,
            z0_m=s.z0_m,
            shear_floor_m=s.shear_floor_m,
        )
        layers["steady"] = steady
    if cfg.dryden is not None:
        d = cfg.dryden
        layers["dryden"] = DrydenWind(
            d.w20_m_s,
            altitude_m=d.altitude_m,
            airspeed_m_s=d.airspeed_m_s,
            dt_s=d.dt_s,
            direction_from_deg=d.direction_from_deg,
            mean_wind=steady,
            airspeed_floor_m_s=d.airspeed_floor_m_s,
            min_altitude_m=d.min_altitude_m,
            airspeed_bucket_rel=d.airspeed_bucket_rel,
            altitude_bucket_m=d.altitude_bucket_m,
        )
    for i, g in enumerate(cfg.gusts):
        layers[f"gust[{i}]"] = OneMinusCosineGust(
            g.t_start_s, g.peak_m_s, g.direction_ned, g.rise_time_s, g.shape
        )
    return WindSum(layers)


def load_wind(path: str | Path) -> WindSum:
    """Load and build a wind file (``configs/wind/*.toml``); errors name the file."""
    table = load_toml(path)
    try:
        return build_wind(table)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc
