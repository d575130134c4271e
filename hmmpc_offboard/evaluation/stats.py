"""The comparison's statistics over seeds: per-seed metrics flattened, median and 95 %
interval of every metric, and the paired (seed-by-seed) comparison of a champion against
another controller.

Seeds are paired by common random numbers (same wind on seed s for every controller), so a
seed-by-seed difference is due to the controllers. NaN (undefined, e.g. never settles) is
ordered as +inf, the worst value. Units are those of the metrics (SI).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["PAIRED_KEYS", "aggregate", "flatten", "paired"]

# Metrics compared seed by seed between the champion and each other controller (lower wins).
PAIRED_KEYS = (
    "attitude.roll.max_abs_err_rad",
    "attitude.pitch.max_abs_err_rad",
    "attitude.yaw.max_abs_err_rad",
    "position.rmse_m.0",
    "position.rmse_m.1",
    "position.rmse_m.2",
    "position.rmse_3d_m",
    "position.rmse_3d_late_m",
)


def flatten(d: Any, prefix: str = "") -> dict[str, float]:
    """Numeric leaves of nested dicts/lists as ``{"a.b.0": value}`` (strings dropped)."""
    out: dict[str, float] = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(flatten(v, f"{prefix}{k}."))
    elif isinstance(d, list | tuple):
        for i, v in enumerate(d):
            out.update(flatten(v, f"{prefix}{i}."))
    elif isinstance(d, bool):
        pass
    elif isinstance(d, int | float | np.integer | np.floating):
        out[prefix[:-1]] = float(d)
    return out


def _quantiles(v: np.ndarray) -> tuple[float, float, float]:
    """(median, 2.5 %, 97.5 %) with NaN ordered as +inf (undefined / never settles counts
    as worst), so a median is finite only when more than half the seeds are."""
    x = np.where(np.isnan(v), np.inf, v)
    if np.isinf(x).any():
        x = np.sort(x)

        # Linear interpolation would produce inf - inf = NaN; pick order statistics instead.
        def q(p: float) -> float:
            return float(x[min(len(x) - 1, max(0, math.ceil(p * len(x)) - 1))])

        return q(0.5), q(0.025), q(0.975)
    med, lo, hi = np.percentile(x, [50.0, 2.5, 97.5])
    return float(med), float(lo), float(hi)


def aggregate(per_seed: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Median and 95 % interval (2.5 / 97.5 percentiles) over seeds of every numeric leaf."""
    flat = [flatten(m) for m in per_seed]
    keys = [k for k in flat[0] if all(k in f for f in flat)] if flat else []
    med: dict[str, float] = {}
    ci: dict[str, list[float]] = {}
    nans: dict[str, int] = {}
    for k in keys:
        v = np.array([f[k] for f in flat], float)
        m, lo, hi = _quantiles(v)
        med[k], ci[k] = m, [lo, hi]
        n = int(np.count_nonzero(np.isnan(v)))
        if n:
            nans[k] = n
    return {"median": med, "ci95": ci, "nan_count": nans}


def paired(
    champion: Sequence[dict[str, Any]], other: Sequence[dict[str, Any]], keys=PAIRED_KEYS
) -> dict[str, dict[str, float]]:
    """Seed-by-seed comparison (lists aligned by seed): median of champion - other and the
    fraction of seeds the champion wins (lower value; ties count half)."""
    out: dict[str, dict[str, float]] = {}
    fa, fb = [flatten(m) for m in champion], [flatten(m) for m in other]
    for k in keys:
        pairs = [(a[k], b[k]) for a, b in zip(fa, fb, strict=True) if k in a and k in b]
        pairs = [(a, b) for a, b in pairs if math.isfinite(a) and math.isfinite(b)]
        if not pairs:
            continue
        a = np.array([p[0] for p in pairs])
        b = np.array([p[1] for p in pairs])
        wins = np.count_nonzero(a < b) + 0.5 * np.count_nonzero(a == b)
        out[k] = {
            "median_diff": float(np.median(a - b)),
            "win_fraction": float(wins / len(a)),
            "n": len(a),
        }
    return out
