"""Dryden turbulence (MIL-HDBK-1797 low altitude): the `DrydenWind` layer.

Samples the exact discrete filter bank (`sim_bridge.wind.dryden_filters`) on the grid
t0 + k dt_s and holds the output in between; the operating point (h, V) follows the
vehicle in buckets, each bucket's discretisation cached.

Time-domain Dryden rests on Taylor's frozen-field hypothesis: a spatial field convected past
the vehicle at airspeed V, valid only for V >> sigma. A hovering multirotor violates it;
the "relative airspeed" mode uses V = max(|v_vehicle - U_mean(h)|, floor) with a floor of
about 1 m/s, which keeps the time scales L/V finite but is an engineering approximation,
not a model of turbulence seen by a hovering vehicle.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sim_bridge.wind.dryden_filters import DrydenDiscretisation, _discretise
from sim_bridge.wind.dryden_kernels import _dryden_run, _dryden_run_last
from sim_bridge.wind.dryden_scales import (
    DRYDEN_MAX_ALTITUDE_M,
    DRYDEN_MIN_ALTITUDE_M,
    DrydenParams,
    dryden_params,
)
from sim_bridge.wind.protocol import _from_unit_ned, _frozen
from sim_bridge.wind.steady import SteadyWind

_NOISE_ROWS = 4096  # standard normals drawn per refill; the stream does not depend on it
_CACHE_MAX = 4096  # discretisations kept per DrydenWind before the cache is flushed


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
