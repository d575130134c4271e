"""PNG figures of a comparison: 3-D tracking, attitude vs setpoint, attitude error, running
position RMSE, wind.

Owns figure layout only; the numbers come from `SimResult` histories and the running-RMSE
curves computed by `hmmpc_offboard.evaluation.montecarlo`. Matplotlib runs headless (Agg).
Positions are drawn in ENU (x east, y north, z up) via `frames.enu_from_ned`; angles in rad,
times in simulated seconds. Disturbance onsets are drawn as thin grey vertical lines.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: runs in CI and worker processes without a display

import matplotlib.pyplot as plt
import numpy as np

from hmmpc_offboard.evaluation.metrics import AXES, attitude_errors
from hmmpc_offboard.evaluation.simulate import SimResult
from hmmpc_offboard.frames import enu_from_ned

__all__ = [
    "all_plots",
    "plot_attitude",
    "plot_attitude_error",
    "plot_running_rmse",
    "plot_tracking_3d",
    "plot_wind",
]

DPI = 120


def _events(ax: plt.Axes, events_s: Sequence[float]) -> None:
    for t in events_s:
        ax.axvline(t, color="0.6", lw=0.6, ls=":", zorder=0)


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def plot_tracking_3d(hist: Mapping[str, SimResult], path: Path, title: str = "") -> Path:
    """Reference and flown paths in ENU."""
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    first = next(iter(hist.values()))
    ref = enu_from_ned(first.ref_pos_ned)
    ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], "k--", lw=1.0, label="reference")
    for name, r in hist.items():
        p = enu_from_ned(r.pos_ned)
        ax.plot(p[:, 0], p[:, 1], p[:, 2], lw=0.9, label=name)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_zlabel("up (m)")
    ax.set_title(f"3-D tracking {title}".strip())
    ax.legend(loc="upper left", fontsize=8)
    return _save(fig, path)


def plot_attitude(
    hist: Mapping[str, SimResult], path: Path, events_s: Sequence[float] = (), title: str = ""
) -> Path:
    """Roll, pitch, yaw (unwrapped) vs the cascade's attitude setpoint, per controller."""
    fig, axs = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for i, (name, r) in enumerate(hist.items()):
        ang, sp, _ = attitude_errors(r.q_ned_frd, r.q_sp_ned_frd)
        col = f"C{i}"
        for k, ax in enumerate(axs):
            a, s = ang[:, k], sp[:, k]
            if k == 2:  # yaw turns through 2 pi on the helix: unwrap for a continuous curve
                a, s = np.unwrap(a), np.unwrap(s)
            ax.plot(r.t_s, a, color=col, lw=0.8, label=name)
            ax.plot(r.t_s, s, color=col, lw=0.8, ls="--", alpha=0.7, label=f"{name} sp")
    for k, ax in enumerate(axs):
        _events(ax, events_s)
        ax.set_ylabel(f"{AXES[k]} (rad)")
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=7, ncol=max(1, len(hist)), loc="upper right")
    axs[0].set_title(f"attitude (solid) vs setpoint (dashed) {title}".strip())
    axs[-1].set_xlabel("t (s)")
    return _save(fig, path)


def plot_attitude_error(
    hist: Mapping[str, SimResult], path: Path, events_s: Sequence[float] = (), title: str = ""
) -> Path:
    """wrap(angle - setpoint) per axis and controller."""
    fig, axs = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for name, r in hist.items():
        _, _, err = attitude_errors(r.q_ned_frd, r.q_sp_ned_frd)
        for k, ax in enumerate(axs):
            ax.plot(r.t_s, err[:, k], lw=0.7, label=name)
    for k, ax in enumerate(axs):
        _events(ax, events_s)
        ax.set_ylabel(f"{AXES[k]} error (rad)")
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=8, loc="upper right")
    axs[0].set_title(f"attitude error {title}".strip())
    axs[-1].set_xlabel("t (s)")
    return _save(fig, path)


def plot_running_rmse(
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
    path: Path,
    events_s: Sequence[float] = (),
    paper_final: Mapping[str, float] | None = None,
) -> Path:
    """Running position RMSE per axis: median over seeds (line) and min-max band.

    ``curves[name] = (t_s (M,), rmse (n_seeds, M, 3))``; ``paper_final`` draws the paper's
    final H-MMPC values (keys ``rmse_x``, ``rmse_y``, ``rmse_z``) as dotted lines."""
    fig, axs = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    labels = ("X / north", "Y / east", "Z / down")
    for i, (name, (t, rr)) in enumerate(curves.items()):
        med = np.median(rr, axis=0)
        for k, ax in enumerate(axs):
            ax.plot(t, med[:, k], color=f"C{i}", lw=0.9, label=name)
            if rr.shape[0] > 1:
                ax.fill_between(
                    t, rr[:, :, k].min(0), rr[:, :, k].max(0), color=f"C{i}", alpha=0.2, lw=0
                )
    for k, ax in enumerate(axs):
        if paper_final:
            v = paper_final.get(("rmse_x", "rmse_y", "rmse_z")[k])
            if v is not None:
                ax.axhline(v, color="k", ls=":", lw=0.8, label="paper H-MMPC final")
        _events(ax, events_s)
        ax.set_ylabel(f"RMSE {labels[k]} (m)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    axs[0].legend(fontsize=8, loc="upper right")
    axs[0].set_title("running position RMSE sqrt((1/t) int e^2): median over seeds, min-max band")
    axs[-1].set_xlabel("t (s)")
    return _save(fig, path)


def plot_wind(res: SimResult, path: Path, events_s: Sequence[float] = (), title: str = "") -> Path:
    """Wind components (NED) and speed as the vehicle felt it (the same for every controller
    of a seed)."""
    fig, ax = plt.subplots(1, 1, figsize=(10, 4))
    w = res.wind_ned
    for k, lab in enumerate(("north", "east", "down")):
        ax.plot(res.t_s, w[:, k], lw=0.7, label=lab)
    speed = np.linalg.norm(w, axis=1)
    ax.plot(res.t_s, speed, "k", lw=0.9, label="|w|")
    i = int(np.argmax(speed)) if len(speed) else 0
    if len(speed):
        ax.annotate(
            f"{speed[i]:.3f} m/s at {res.t_s[i]:.1f} s",
            (res.t_s[i], speed[i]),
            fontsize=8,
            xytext=(5, 5),
            textcoords="offset points",
        )
    _events(ax, events_s)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("wind (m/s)")
    ax.set_title(f"wind {title}".strip())
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=4, loc="upper right")
    return _save(fig, path)


def all_plots(
    hist: Mapping[str, SimResult],
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
    out_dir: Path,
    *,
    events_s: Sequence[float] = (),
    paper_rmse: Mapping[str, float] | None = None,
    title: str = "",
) -> list[Path]:
    """Every figure of a comparison into ``out_dir``; returns the written paths."""
    out_dir = Path(out_dir)
    paths = []
    if hist:
        paths.append(plot_tracking_3d(hist, out_dir / "tracking_3d.png", title))
        paths.append(plot_attitude(hist, out_dir / "attitude.png", events_s, title))
        paths.append(plot_attitude_error(hist, out_dir / "attitude_error.png", events_s, title))
        paths.append(plot_wind(next(iter(hist.values())), out_dir / "wind.png", events_s, title))
    if curves:
        paths.append(plot_running_rmse(curves, out_dir / "running_rmse.png", events_s, paper_rmse))
    return paths
