"""The bundled SITL against a real autopilot SITL: same vehicle file, controller and missions.

Flies the bridge in-process (`runtime.simlink.InProcessSitl`: lockstep, as fast as the CPU
allows, real MAVLink frames) with the given bridge profile, once per seed per mission, and
compares each mission's medians with the real flights in ``--real`` (a ``real_sitl.py`` /
``real_ardupilot.py`` output directory: ``<mission>-hmmpc-<run>.csv``):

- position RMSE (estimate vs reference, the MISSION phase), body-rate RMS per axis and
  roll / pitch std (`real_sitl_metrics.flight_metrics`), bridge / real ratios and whether
  each sits within ``--tolerance`` (0.35: +-35 %);
- for missions with rate doublets (``configs/missions/rate_steps.toml``): the mean doublet
  response per axis, bridge vs real, as ``rate_step_overlay.png`` and a table of its
  features (delay to 50 % of the step, rise 10-90 %, peak).

Usage::

    python benchmarks/bridge_vs_real.py --real DIR --profile configs/bridge/px4_sih.toml \\
        [--missions hover,helix_paper,rate_steps] [--seeds 5] --out DIR

Writes ``DIR/bridge_vs_real.md`` (+ ``.json``), the overlay PNG and one CSV log per bridge
flight. Units SI; FRD body axes; times s.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from real_sitl_metrics import flight_metrics  # noqa: E402

from hmmpc_common.vehicle import load_vehicle  # noqa: E402
from hmmpc_offboard.model import NominalModel  # noqa: E402
from hmmpc_offboard.runtime.config import RunnerConfig, load_runner_config  # noqa: E402
from hmmpc_offboard.runtime.flightlog import FlightLog, read_log  # noqa: E402
from hmmpc_offboard.runtime.missions import load_mission  # noqa: E402
from hmmpc_offboard.runtime.runner import LOG_COLUMNS, Runner  # noqa: E402
from hmmpc_offboard.runtime.simlink import InProcessSitl  # noqa: E402
from sim_bridge.profile import load_bridge_profile  # noqa: E402

AXES = ("x", "y", "z")
AXIS_NAMES = ("roll", "pitch", "yaw")
COMPARED = (
    "rmse_m", "omega_x_rms_rad_s", "omega_y_rms_rad_s", "omega_z_rms_rad_s",
    "roll_std_rad", "pitch_std_rad",
)  # fmt: skip
WINDOW_S = (-0.1, 1.0)  # around a doublet's start
MISSION_PHASE = 6  # `runtime.phases.Phase.MISSION`


# -- doublet responses ------------------------------------------------------------------------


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


# -- flights ----------------------------------------------------------------------------------


def fly_bridge(
    vehicle: Path,
    mission: Path,
    controller: Path | None,
    profile: Path | None,
    seed: int,
    csv: Path,
) -> dict[str, Any]:
    veh = load_vehicle(vehicle)
    cfg = load_runner_config(controller) if controller is not None else RunnerConfig()
    bcfg = load_bridge_profile(profile, seed=seed)
    sitl = InProcessSitl(veh, config=bcfg)
    log = FlightLog(csv, LOG_COLUMNS, wall=sitl.wall)
    r = Runner(sitl.make_link(), NominalModel.from_params(veh), load_mission(mission), cfg,
               log=log, wall=sitl.wall)  # fmt: skip
    res = r.run()
    return {"outcome": res.outcome, "reason": res.reason, "csv": str(csv)}


def _metrics(csv: Path) -> dict[str, float]:
    return flight_metrics(csv)


def _median(rows: list[dict[str, float]], key: str) -> float:
    vals = [r[key] for r in rows if math.isfinite(r.get(key, math.nan))]
    return statistics.median(vals) if vals else math.nan


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--real", required=True, help="a real_sitl.py output directory")
    ap.add_argument("--profile", default=None, help="bridge profile TOML (default: none)")
    ap.add_argument("--vehicle", default=str(ROOT / "configs/vehicles/px4_sih_quadx.toml"))
    ap.add_argument("--controller", default=None, help="controller TOML (default: built-in)")
    ap.add_argument("--missions", default="hover,helix_paper,rate_steps")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--tolerance", type=float, default=0.35)
    ap.add_argument("--out", required=True)
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    real_dir = Path(a.real)
    report: dict[str, Any] = {"profile": a.profile, "vehicle": a.vehicle, "missions": {}}
    lines = [
        f"# Bridge vs real: profile `{a.profile}`, vehicle `{Path(a.vehicle).name}`",
        "",
        "| mission | metric | real (median, n) | bridge (median, n) | bridge / real | within |",
        "|---|---|---|---|---|---|",
    ]
    for name in a.missions.split(","):
        mission = ROOT / "configs" / "missions" / f"{name}.toml"
        real_csvs = sorted(real_dir.glob(f"{name}-hmmpc-*.csv"))
        real_rows = [_metrics(p) for p in real_csvs]
        bridge_rows, bridge_logs = [], []
        for seed in range(a.seeds):
            csv = out / f"{name}-bridge-{seed}.csv"
            res = fly_bridge(Path(a.vehicle), mission,
                             Path(a.controller) if a.controller else None,
                             Path(a.profile) if a.profile else None, seed, csv)  # fmt: skip
            print(f"  bridge {name} seed {seed}: {res['outcome']}", flush=True)
            if res["outcome"] == "completed":
                bridge_rows.append(_metrics(csv))
                bridge_logs.append(csv)
        entry: dict[str, Any] = {"real_n": len(real_rows), "bridge_n": len(bridge_rows)}
        for key in COMPARED:
            r, b = _median(real_rows, key), _median(bridge_rows, key)
            ratio = b / r if r > 0 else math.nan
            ok = abs(ratio - 1.0) <= a.tolerance
            entry[key] = {"real": r, "bridge": b, "ratio": ratio, "within": ok}
            lines.append(
                f"| {name} | {key} | {r:.4f} ({len(real_rows)}) | {b:.4f} ({len(bridge_rows)}) "
                f"| {ratio:.2f} | {'yes' if ok else 'no'} |"
            )
        if real_csvs and bridge_logs:
            rr = doublet_responses(read_log(real_csvs[0]))
            br = doublet_responses(read_log(bridge_logs[0]))
            if rr and br:
                png = out / "rate_step_overlay.png"
                overlay_plot(rr, br, png, f"{name}: real vs bridge ({Path(a.vehicle).stem})")
                entry["doublets"] = {
                    AXIS_NAMES[k]: {"real": step_features(rr[k]), "bridge": step_features(br[k])}
                    for k in sorted(set(rr) & set(br))
                }
        report["missions"][name] = entry
    for name, entry in report["missions"].items():
        for ax, f in entry.get("doublets", {}).items():
            lines.append(
                f"\n{name} {ax} step: delay50 real {f['real']['delay50_s']:.3f} s / bridge "
                f"{f['bridge']['delay50_s']:.3f} s; rise real {f['real']['rise_s']:.3f} / "
                f"bridge {f['bridge']['rise_s']:.3f} s; peak real {f['real']['peak']:.2f} / "
                f"bridge {f['bridge']['peak']:.2f}; level real {f['real']['level']:.2f} / "
                f"bridge {f['bridge']['level']:.2f}"
            )
    (out / "bridge_vs_real.md").write_text("\n".join(lines) + "\n")
    (out / "bridge_vs_real.json").write_text(json.dumps(report, indent=2, default=float))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
