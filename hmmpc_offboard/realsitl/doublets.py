"""Rate doublets in a flight log: the mean step response per axis, and its features.

Owns `doublet_responses` (per excited axis of an ``[excitation]`` doublet mission,
``configs/missions/rate_steps.toml``: the mean body-rate setpoint and measured rate around
each doublet's start, on a 4 ms grid), `step_features` (delay to 50 %, 10-90 % rise, peak
and plateau of the step to +A) and `overlay_plot` (two flights' mean responses, e.g. real
SITL vs the bridge). What the bridge's fidelity to a real SITL is judged by. Units: s, rad/s
(FRD body axes).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

__all__ = ["AXIS_NAMES", "doublet_responses", "overlay_plot", "step_features"]

AXES = ("x", "y", "z")
AXIS_NAMES = ("roll", "pitch", "yaw")
WINDOW_S = (-0.1, 1.0)  # around a doublet's start


def doublet_responses(cols: dict[str, np.ndarray]) -> dict[int, dict[str, np.ndarray]]:
    """Per excited axis: the mean setpoint and measured rate around each doublet's start,
    resampled on a 4 ms grid (``t`` relative to the start), and the number of doublets."""
    ex = np.nan_to_num(cols.get("excite_axis", np.full(len(cols["t_s"]), -1.0)), nan=-1.0)
    t = cols["t_s"]
    grid = np.arange(WINDOW_S[0], WINDOW_S[1], 0.004)
    out: dict[int, dict[str, np.ndarray]] = {}
    for k, ax in enumerate(AXES):
        on = ex == k
        starts = np.where(on[1:] & ~on[:-1])[0] + 1
        sp_rows, om_rows = [], []
        for i in starts:
            tt = t - t[i]
            sp_rows.append(np.interp(grid, tt, cols[f"sp_rate_{ax}_rad_s"]))
            om_rows.append(np.interp(grid, tt, cols[f"omega_{ax}_rad_s"]))
        if sp_rows:
            out[k] = {
                "t": grid,
                "sp": np.mean(sp_rows, axis=0),
                "omega": np.mean(om_rows, axis=0),
                "n": np.array(len(sp_rows)),
            }
    return out


def step_features(r: dict[str, np.ndarray]) -> dict[str, float]:
    """Of the first half of a doublet (the step to +A): delay to 50 %, 10-90 % rise, peak
    and plateau level (mean over the half's second half), as fractions of the step from
    the rate at its start to A, all from the mean response."""
    t, sp, om = r["t"], r["sp"], r["omega"]
    neg = np.where((t > 0.0) & (sp < 0.0))[0]
    t_half = float(t[neg[0]]) if neg.size else float(t[-1])  # the doublet's second half
    inside = (t >= 0.0) & (t < t_half)
    amp = float(np.median(sp[inside]))
    base = float(np.mean(om[t < 0.0]))
    tt, y = t[inside], (om[inside] - base) / (amp - base) if amp != base else om[inside]

    def first(level: float) -> float:
        hit = np.where(y >= level)[0]
        return float(tt[hit[0]]) if hit.size else math.nan

    hold = inside & (t >= 0.5 * t_half)  # the step's plateau
    yh = (om[hold] - base) / (amp - base) if amp != base else om[hold]
    return {
        "delay50_s": first(0.5),
        "rise_s": first(0.9) - first(0.1),
        "peak": float(np.max(y)),
        "level": float(np.mean(yh)) if yh.size else math.nan,
    }


def overlay_plot(
    real: dict[int, dict[str, np.ndarray]],
    bridge: dict[int, dict[str, np.ndarray]],
    path: Path,
    title: str,
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes = sorted(set(real) & set(bridge))
    fig, axs = plt.subplots(1, len(axes), figsize=(4.2 * len(axes), 3.4), squeeze=False)
    for a, k in zip(axs[0], axes, strict=True):
        a.plot(real[k]["t"], real[k]["sp"], "--", color="C3", lw=0.9, label="real: setpoint")
        a.plot(bridge[k]["t"], bridge[k]["sp"], "--", color="C0", lw=0.9, label="bridge: setpoint")
        a.plot(real[k]["t"], real[k]["omega"], "C3", lw=1.6, label=f"real (n={real[k]['n']})")
        a.plot(
            bridge[k]["t"], bridge[k]["omega"], "C0", lw=1.6, label=f"bridge (n={bridge[k]['n']})"
        )
        a.set_title(f"{AXIS_NAMES[k]} rate doublet")
        a.set_xlabel("time from doublet start [s]")
        a.set_ylabel("body rate [rad/s]")
        a.grid(alpha=0.3)
    axs[0][0].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
