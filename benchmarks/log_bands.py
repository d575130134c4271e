"""Band powers of flight-log signals: where a body rate's motion sits, and where an
autopilot's reported position and velocity disagree.

What `docs/real-sitl.md` quotes when it says a band holds so much power (the pitch rate's
0.3-1 Hz band, EKF2's position noise there): Welch estimates over the MISSION rows of hmmpc
flight-log CSVs (`benchmarks/real_sitl_metrics.py` reads the same files), integrated per
band. A column is held (each row's value until the next row) onto a 100 Hz grid: linear
interpolation between the jittered rows would low-pass what lies above ~10 Hz.

    python benchmarks/log_bands.py LOG.csv [LOG.csv ...] --columns omega_y_rad_s
    python benchmarks/log_bands.py LOG.csv --consistency n   # d(pos_n)/dt, vel_n, their difference

``--consistency AXIS`` takes the reported position only where it changed (each new
LOCAL_POSITION_NED sample), its derivative on a 50 Hz grid, and the reported velocity: a
velocity that is its position's rate shows nothing in the third row. Units: the column's
unit squared (x 1e-4 as printed); bands in Hz.
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from pathlib import Path

import numpy as np
from real_sitl_metrics import MISSION_PHASE
from scipy import signal

from hmmpc_offboard.runtime.flightlog import read_log

__all__ = ["band_powers", "consistency_bands"]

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


def _mission(path: Path) -> dict[str, np.ndarray]:
    log = read_log(path)
    m = log["phase"] == MISSION_PHASE
    return {k: np.asarray(v)[m] for k, v in log.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("logs", nargs="+", type=Path)
    ap.add_argument("--columns", default="omega_x_rad_s,omega_y_rad_s,omega_z_rad_s")
    ap.add_argument("--consistency", choices=("n", "e", "d"), default=None)
    a = ap.parse_args(argv)
    edges = BANDS_HZ
    head = " ".join(f"{lo:g}-{hi:g}".rjust(8) for lo, hi in itertools.pairwise(edges))
    for path in a.logs:
        L = _mission(path)
        if L["t_s"].size < 16:
            print(f"{path}: fewer than 16 MISSION rows", file=sys.stderr)
            return 2
        print(f"{path} (x 1e-4, bands in Hz)")
        print(f"  {'':18s} {head} {'variance':>9s}")
        if a.consistency:
            ax = a.consistency
            rows = consistency_bands(L["t_s"], L[f"pos_{ax}_m"], L[f"vel_{ax}_m_s"], edges)
            for name, b in rows.items():
                print(f"  {name:18s} " + " ".join(f"{x * 1e4:8.2f}" for x in b))
            continue
        for col in a.columns.split(","):
            b, var = band_powers(L["t_s"], L[col], edges)
            print(f"  {col:18s} " + " ".join(f"{x * 1e4:8.2f}" for x in b) + f" {var * 1e4:9.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
