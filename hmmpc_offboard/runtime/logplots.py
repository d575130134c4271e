"""Standard PNG plots of a flight log (``hmmpc plot LOG``).

Owns the figure layout for `runtime.flightlog` CSVs: 3-D track vs reference (ENU), position
and tracking error vs time, attitude and body-rate setpoints, thrust (normalised and the
hover-thrust estimate), and the loop's timing (solver time, telemetry-in -> setpoint-out
latency). Phases are shaded. Matplotlib headless (Agg). Times are autopilot seconds.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.frames import enu_from_ned
from hmmpc_offboard.runtime.flightlog import read_log
from hmmpc_offboard.runtime.runner import Phase

__all__ = ["plot_log"]

DPI = 110
_PHASE_COLOURS = {
    Phase.TAKEOFF: "#e8f0ff",
    Phase.MISSION: "#eaffea",
    Phase.LAND: "#fff4e0",
    Phase.FAILSAFE: "#ffe0e0",
}


def _shade(ax: plt.Axes, t: np.ndarray, phase: np.ndarray) -> None:
    for ph, colour in _PHASE_COLOURS.items():
        m = phase == int(ph)
        if not m.any():
            continue
        idx = np.flatnonzero(m)
        splits = np.flatnonzero(np.diff(idx) > 1)
        for seg in np.split(idx, splits + 1):
            ax.axvspan(t[seg[0]], t[seg[-1]], color=colour, zorder=0, lw=0)


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def plot_log(log_path: str | Path, out_dir: str | Path | None = None) -> list[Path]:
    """Write the standard plots of ``log_path`` next to it (or into ``out_dir``)."""
    c = read_log(log_path)
    need = ("t_s", "phase", "pos_n_m", "pos_e_m", "pos_d_m", "ref_n_m", "ref_e_m", "ref_d_m")
    missing = [k for k in need if k not in c]
    if missing:
        raise ConfigError(
            f"{log_path}: not an hmmpc flight log (no column {', '.join(missing[:3])}"
            f"{', ...' if len(missing) > 3 else ''})"
        )
    if len(c["t_s"]) == 0:
        raise ConfigError(f"{log_path}: the log has no rows")
    lp = Path(log_path)
    out = Path(out_dir) if out_dir is not None else lp.parent
    out.mkdir(parents=True, exist_ok=True)
    stem = lp.stem
    t, ph = c["t_s"], c["phase"]
    paths: list[Path] = []
    pos = np.column_stack([c["pos_n_m"], c["pos_e_m"], c["pos_d_m"]])
    ref = np.column_stack([c["ref_n_m"], c["ref_e_m"], c["ref_d_m"]])

    fig = plt.figure(figsize=(6.5, 5.5))
    ax = fig.add_subplot(projection="3d")
    p_enu, r_enu = enu_from_ned(pos), enu_from_ned(ref)
    ax.plot(*r_enu.T, "k--", lw=1, label="reference")
    ax.plot(*p_enu.T, lw=1.2, label="flown")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_zlabel("up [m]")
    ax.legend(loc="upper left")
    ax.set_title(f"{stem}: track")
    paths.append(_save(fig, out / f"{stem}_track3d.png"))

    fig, axs = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    for i, name in enumerate(("north", "east", "down")):
        _shade(axs[i], t, ph)
        axs[i].plot(t, ref[:, i], "k--", lw=1, label="reference")
        axs[i].plot(t, pos[:, i], lw=1, label="flown")
        axs[i].set_ylabel(f"{name} [m]")
    axs[0].legend(loc="best", fontsize=8)
    _shade(axs[3], t, ph)
    axs[3].plot(t, c["err_m"], lw=1)
    axs[3].set_ylabel("|error| [m]")
    axs[3].set_xlabel("autopilot time [s]")
    axs[0].set_title("position (shaded: take-off, mission, land, failsafe)")
    paths.append(_save(fig, out / f"{stem}_position.png"))

    fig, axs = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for k, name in enumerate(("roll", "pitch", "yaw")):
        _shade(axs[k], t, ph)
        axs[k].plot(t, c[f"{name}_rad"], lw=1, label=name)
        axs[k].set_ylabel(f"{name} [rad]")
    ax2 = axs[0].twinx()
    ax2.plot(t, c["sp_rate_x_rad_s"], "r", lw=0.6, alpha=0.6)
    ax2.set_ylabel("roll rate sp [rad/s]", color="r")
    axs[2].plot(t, c["ref_yaw_rad"], "k--", lw=1, label="reference")
    axs[2].legend(fontsize=8)
    axs[2].set_xlabel("autopilot time [s]")
    paths.append(_save(fig, out / f"{stem}_attitude.png"))

    fig, axs = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    _shade(axs[0], t, ph)
    axs[0].plot(t, c["sp_thrust"], lw=1, label="thrust sent (0..1)")
    axs[0].plot(t, c["hover_thrust"], "k--", lw=1, label="hover thrust estimate")
    axs[0].legend(fontsize=8)
    _shade(axs[1], t, ph)
    for k, ax_name in enumerate("xyz"):
        axs[1].plot(t, c[f"sp_rate_{ax_name}_rad_s"], lw=0.8, label=f"{ax_name} sp")
        axs[1].plot(t, c[f"omega_{ax_name}_rad_s"], lw=0.5, alpha=0.6, color=f"C{k}")
    axs[1].set_ylabel("body rate [rad/s]")
    axs[1].legend(fontsize=8, ncol=3)
    _shade(axs[2], t, ph)
    axs[2].plot(t, 1e3 * c["ctrl_s"], lw=0.6, label="controller")
    axs[2].plot(t, 1e3 * c["latency_s"], lw=0.6, label="telemetry in -> setpoint out")
    axs[2].set_ylabel("time [ms]")
    axs[2].legend(fontsize=8)
    axs[2].set_xlabel("autopilot time [s]")
    paths.append(_save(fig, out / f"{stem}_setpoints.png"))
    return paths
