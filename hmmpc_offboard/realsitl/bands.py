"""Band powers of flight-log signals: where a body rate's motion sits, and where an
autopilot's reported position and velocity disagree.

Owns `band_powers` (Welch estimate of a column over the MISSION rows, integrated per band
of `BANDS_HZ`), `consistency_bands` (the reported position where it changed, its derivative
on a 50 Hz grid, the reported velocity, their difference: a velocity that is its position's
rate shows nothing in the third) and `report` (what ``benchmarks/log_bands.py`` prints; what
`docs/real-sitl.md` quotes). A column is held (each row's value until the next row) onto a
100 Hz grid: linear interpolation between the jittered rows would low-pass what lies above
~10 Hz. Units: the column's unit squared; bands in Hz.
"""

from __future__ import annotations

import itertools
import math
import sys
from pathlib import Path

import numpy as np
from scipy import signal

from hmmpc_offboard.realsitl.metrics import MISSION_PHASE
from hmmpc_offboard.runtime.flightlog import read_log

__all__ = ["BANDS_HZ", "band_powers", "consistency_bands", "mission_rows", "report"]

BANDS_HZ = (0.0, 0.3, 0.6, 1.0, 2.0, 3.0, 5.0, 8.0, 12.0, 20.0, 50.0)
SEGMENT_S = 10.0


def _held(t: np.ndarray, x: np.ndarray, fs: float) -> np.ndarray:
    """``x(t)`` held from each sample to the next, on a grid at ``fs`` (repeated stamps keep
    their first row; non-finite rows dropped)."""
    ok = np.isfinite(t) & np.isfinite(x)
    t, idx = np.unique(t[ok], return_index=True)
    x = x[ok][idx]
    if t.size < 2:
        return np.array([])
    grid = np.arange(t[0], t[-1], 1.0 / fs)
    return x[np.searchsorted(t, grid, side="right") - 1]


def _bands(y: np.ndarray, fs: float, edges: tuple[float, ...]) -> tuple[list[float], float]:
    """Band powers (Welch, mean removed) and variance of a uniformly sampled ``y``."""
    if y.size < 16:
        return [math.nan] * (len(edges) - 1), math.nan
    f, p = signal.welch(y, fs=fs, nperseg=int(min(y.size, round(SEGMENT_S * fs))),
                        detrend="constant")  # fmt: skip
    df = f[1] - f[0]
    out = [float(np.sum(p[(f >= lo) & (f < hi)]) * df) for lo, hi in itertools.pairwise(edges)]
    return out, float(np.var(y))


def band_powers(
    t: np.ndarray, x: np.ndarray, edges: tuple[float, ...] = BANDS_HZ, fs: float = 100.0
) -> tuple[list[float], float]:
    """Power of ``x(t)`` per band ``[edges[i], edges[i+1])`` (Welch, mean removed, on a grid
    at ``fs`` holding each sample) and its variance; bands above ``fs / 2`` hold 0."""
    return _bands(_held(np.asarray(t, float), np.asarray(x, float), fs), fs, edges)


def consistency_bands(
    t: np.ndarray, pos: np.ndarray, vel: np.ndarray, edges: tuple[float, ...] = BANDS_HZ,
    fs: float = 50.0,
) -> dict[str, list[float]]:  # fmt: skip
    """Band powers of the reported position's derivative, the reported velocity, and their
    difference (positions taken where they changed: one row per position sample)."""
    t, pos, vel = (np.asarray(a, float) for a in (t, pos, vel))
    ok = np.isfinite(t) & np.isfinite(pos) & np.isfinite(vel)
    t, pos, vel = t[ok], pos[ok], vel[ok]
    new = np.r_[True, np.diff(pos) != 0.0]
    grid = np.arange(t[0], t[-1], 1.0 / fs)
    p = np.interp(grid, t[new], pos[new])
    v = np.interp(grid, t, vel)
    d = np.gradient(p, 1.0 / fs)
    return {
        "d(pos)/dt": _bands(d, fs, edges)[0],
        "vel": _bands(v, fs, edges)[0],
        "vel - d(pos)/dt": _bands(v - d, fs, edges)[0],
    }


def mission_rows(path: Path) -> dict[str, np.ndarray]:
    log = read_log(path)
    m = log["phase"] == MISSION_PHASE
    return {k: np.asarray(v)[m] for k, v in log.items()}


def report(
    logs: list[Path],
    columns: tuple[str, ...] = ("omega_x_rad_s", "omega_y_rad_s", "omega_z_rad_s"),
    consistency: str | None = None,
) -> int:
    """Print each log's band powers of ``columns`` (or, with ``consistency`` = "n" / "e" /
    "d", that axis's position-velocity consistency bands), x 1e-4. Exit code: 2 if a log
    has fewer than 16 MISSION rows, else 0."""
    edges = BANDS_HZ
    head = " ".join(f"{lo:g}-{hi:g}".rjust(8) for lo, hi in itertools.pairwise(edges))
    for path in logs:
        L = mission_rows(path)
        if L["t_s"].size < 16:
            print(f"{path}: fewer than 16 MISSION rows", file=sys.stderr)
            return 2
        print(f"{path} (x 1e-4, bands in Hz)")
        print(f"  {'':18s} {head} {'variance':>9s}")
        if consistency:
            ax = consistency
            rows = consistency_bands(L["t_s"], L[f"pos_{ax}_m"], L[f"vel_{ax}_m_s"], edges)
            for name, b in rows.items():
                print(f"  {name:18s} " + " ".join(f"{x * 1e4:8.2f}" for x in b))
            continue
        for col in columns:
            b, var = band_powers(L["t_s"], L[col], edges)
            print(f"  {col:18s} " + " ".join(f"{x * 1e4:8.2f}" for x in b) + f" {var * 1e4:9.2f}")
    return 0
