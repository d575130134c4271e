"""Metrics of one flight against a real autopilot SITL, from its flight-log CSV.

Owns `flight_metrics`: what the real-SITL flights (`realsitl.flights`) report per flight,
computed the same way for every controller from a CSV with hmmpc's flight-log column names
(`hmmpc_offboard.runtime.supervisor.LOG_COLUMNS`; the autopilot's-own-controller client
`realsitl.own_flight` writes the same names). Only the MISSION rows (``phase`` 6) count:
take-off and landing are not part of the comparison.

Units SI: positions m (NED, the autopilot's estimate vs the reference), angles rad, body
rates rad/s (FRD), frequencies Hz, times s (``t_s``: autopilot time). Spectra are Welch
estimates (`scipy.signal.welch`) of the body rate resampled onto a uniform grid at the
log's median sample spacing: the logs are written per received telemetry sample, whose
spacing jitters with the link and the scheduler.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from scipy import signal

from hmmpc_offboard.runtime.flightlog import read_log

__all__ = ["MISSION_PHASE", "SPLIT_HZ", "flight_metrics", "rate_spectrum", "yaw_step_metrics"]

MISSION_PHASE = 6  # hmmpc_offboard.runtime.phases.Phase.MISSION
SPLIT_HZ = 2.0  # the limit cycle seen on PX4 SIH sits at 2.5-2.8 Hz; tracking is below 1 Hz
# Welch segment length: 10 s gives 0.1 Hz bins, fine enough to place a 2-3 Hz peak.
SEGMENT_S = 10.0


def _uniform(t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, float]:
    """``x(t)`` linearly resampled onto a uniform grid at the mean spacing of ``t``.
    Returns (samples, sample rate in Hz). The mean, not the median: a 100 Hz stream off a
    250 Hz simulator loop comes 8 and 12 ms apart, whose median is either."""
    ok = np.isfinite(t) & np.isfinite(x)
    t, x = t[ok], x[ok]
    t, idx = np.unique(t, return_index=True)  # sorted; a repeated stamp keeps its first row
    x = x[idx]
    if t.size < 8:
        return np.array([]), math.nan
    dt = float((t[-1] - t[0]) / (t.size - 1))
    if not dt > 0:
        return np.array([]), math.nan
    grid = np.arange(t[0], t[-1] + 0.5 * dt, dt)
    return np.interp(grid, t, x), 1.0 / dt


def rate_spectrum(
    t: np.ndarray, x: np.ndarray, split_hz: float = SPLIT_HZ
) -> tuple[float, float, float]:
    """(peak frequency Hz, fraction of the power above ``split_hz``, sample rate Hz) of a
    signal sampled at times ``t``; NaNs when it is too short."""
    y, fs = _uniform(np.asarray(t, float), np.asarray(x, float))
    if y.size < 16:
        return math.nan, math.nan, fs
    nperseg = int(min(y.size, round(SEGMENT_S * fs)))
    f, p = signal.welch(y, fs=fs, nperseg=nperseg, detrend="constant")
    total = float(np.sum(p[1:]))  # bin 0 is the (removed) mean
    if not total > 0:
        return math.nan, math.nan, fs
    k = 1 + int(np.argmax(p[1:]))
    return float(f[k]), float(np.sum(p[f > split_hz]) / total), fs


YAW_STEP_RAD = 1.0  # a reference yaw jump above this between two rows is a yaw step
YAW_BAND_RAD = math.radians(5.0)  # "arrived": within this of the target, and staying


def yaw_step_metrics(t: np.ndarray, yaw: np.ndarray, ref_yaw: np.ndarray) -> tuple[float, float]:
    """(overshoot rad, settling time s) of the first yaw step in the reference: how far the
    yaw went past the target (0 if never), and the time from the step until the yaw is
    within `YAW_BAND_RAD` of the target for good. NaNs without a step."""
    ok = np.isfinite(t) & np.isfinite(yaw) & np.isfinite(ref_yaw)
    t, yaw, ref_yaw = t[ok], yaw[ok], ref_yaw[ok]
    d = np.abs(np.angle(np.exp(1j * np.diff(ref_yaw))))
    jumps = np.flatnonzero(d > YAW_STEP_RAD)
    if not jumps.size:
        return math.nan, math.nan
    k = int(jumps[0]) + 1
    # Unwrapped from the sample before the step; the target the short way round from there.
    y = np.unwrap(yaw[k - 1 :])
    target = y[0] + float(np.angle(np.exp(1j * (ref_yaw[k] - yaw[k - 1]))))
    sign = 1.0 if target >= y[0] else -1.0
    # Only while the reference holds the target (a later step is another manoeuvre).
    held = np.abs(np.angle(np.exp(1j * (ref_yaw[k - 1 :] - ref_yaw[k])))) < 1e-3
    held[0] = True
    end = int(np.argmin(held)) if not held.all() else held.size
    y, tt = y[:end], t[k - 1 : k - 1 + end]
    overshoot = max(0.0, float(np.max(sign * (y - target))))
    out = np.flatnonzero(np.abs(y - target) > YAW_BAND_RAD)
    settle = float(tt[out[-1] + 1] - t[k]) if out.size and out[-1] + 1 < tt.size else math.nan
    return overshoot, settle if out.size else 0.0


def _std(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.std(x)) if x.size else math.nan


def _rmse(e: np.ndarray) -> float:
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e * e))) if e.size else math.nan


def flight_metrics(csv_path: str | Path) -> dict[str, Any]:
    """The metrics of one flight log over its MISSION rows (see the module doc).

    Keys: ``samples``, ``duration_s``, ``rate_hz`` (mean log rate), ``rmse_n_m``,
    ``rmse_e_m``, ``rmse_d_m``, ``rmse_m`` (norm of the three), ``omega_{x,y,z}_rms_rad_s``
    (about the mean), ``roll_std_rad``, ``pitch_std_rad``, ``max_tilt_rad``,
    ``omega_{x,y}_peak_hz``, ``omega_{x,y}_frac_above_2hz`` (above `SPLIT_HZ`),
    ``yaw_err_rms_rad``, ``yaw_overshoot_rad`` and ``yaw_settle_s`` (`yaw_step_metrics`:
    NaN without a yaw step). No MISSION row: ``samples`` 0 and the rest NaN.
    """
    cols = read_log(csv_path)
    m = cols["phase"] == MISSION_PHASE
    t = cols["t_s"][m]
    out: dict[str, Any] = {"samples": int(m.sum())}
    if not m.any():
        return out | dict.fromkeys(_KEYS, math.nan)
    out["duration_s"] = float(np.nanmax(t) - np.nanmin(t))
    out["rate_hz"] = (out["samples"] - 1) / out["duration_s"] if out["duration_s"] > 0 else math.nan
    rm = []
    for ax in ("n", "e", "d"):
        r = _rmse(cols[f"pos_{ax}_m"][m] - cols[f"ref_{ax}_m"][m])
        out[f"rmse_{ax}_m"] = r
        rm.append(r)
    out["rmse_m"] = float(math.sqrt(sum(r * r for r in rm)))
    for ax in ("x", "y", "z"):
        out[f"omega_{ax}_rms_rad_s"] = _std(cols[f"omega_{ax}_rad_s"][m])
    out["roll_std_rad"] = _std(cols["roll_rad"][m])
    out["pitch_std_rad"] = _std(cols["pitch_rad"][m])
    qx, qy = cols["q_x"][m], cols["q_y"][m]
    tilt = np.arccos(np.clip(1.0 - 2.0 * (qx * qx + qy * qy), -1.0, 1.0))
    out["max_tilt_rad"] = float(np.nanmax(tilt)) if np.isfinite(tilt).any() else math.nan
    for ax in ("x", "y"):
        peak, frac, _fs = rate_spectrum(t, cols[f"omega_{ax}_rad_s"][m])
        out[f"omega_{ax}_peak_hz"] = peak
        out[f"omega_{ax}_frac_above_2hz"] = frac
    dyaw = np.angle(np.exp(1j * (cols["yaw_rad"][m] - cols["ref_yaw_rad"][m])))
    out["yaw_err_rms_rad"] = _rmse(dyaw)
    out["yaw_overshoot_rad"], out["yaw_settle_s"] = yaw_step_metrics(
        t, cols["yaw_rad"][m], cols["ref_yaw_rad"][m]
    )
    return out


_KEYS = (
    "duration_s", "rate_hz", "rmse_n_m", "rmse_e_m", "rmse_d_m", "rmse_m",
    "omega_x_rms_rad_s", "omega_y_rms_rad_s", "omega_z_rms_rad_s",
    "roll_std_rad", "pitch_std_rad", "max_tilt_rad",
    "omega_x_peak_hz", "omega_x_frac_above_2hz", "omega_y_peak_hz", "omega_y_frac_above_2hz",
    "yaw_err_rms_rad", "yaw_overshoot_rad", "yaw_settle_s",
)  # fmt: skip
