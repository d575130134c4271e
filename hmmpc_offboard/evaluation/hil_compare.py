"""`hmmpc compare --autopilot px4-sitl`: the comparison with real PX4 firmware in the loop.

Owns the mapping from a comparison (scenario, controllers, seeds) to flights of real PX4
SITL on the bridge's physics (`sim-bridge px4-sim`, lockstep; docs/px4-hil.md) and the
report of them in `hmmpc compare`'s files: ``metrics.json`` (the autopilot named in it),
``table.md``, ``tracking_seed<S>.png``. The flights themselves are
`hil_flight.run_hil_flights`' (each flight starts and stops PX4 and the bridge as process
groups of their own, stopped whatever happens); their raw output (every flight's CSV, PX4's
console, the bridge's truth and counters) stays in ``OUT/flights``.

Controllers: ``hmmpc`` (H-MMPC over MAVLink, body-rate setpoints) and ``px4-own`` (PX4's
own position controller fed the same reference as position + velocity + acceleration
setpoints). Same seed -> same turbulence and sensor noise for both (common random numbers
in the bridge). Scenarios: ``paper`` = the paper's helix (`configs/missions/helix_paper.toml`)
and ``hover``, both in the wind file given (default W20 = 15 kt Dryden). The paper
scenario's gusts and torque pulses are not flown: they are timed from the run's start, and
here each controller's mission starts at its own time after PX4's boot.

Metrics per flight: position RMSE against the bridge's truth (and against PX4's estimate),
body-rate RMS, roll / pitch std, max tilt, EKF2's error against truth. Units SI, NED.
"""

from __future__ import annotations

import json
import math
import signal
import statistics
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hmmpc_common import configs
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.evaluation.hil_flight import HilOptions, run_hil_flights
from hmmpc_offboard.evaluation.report import json_safe
from hmmpc_offboard.realsitl.campaign import mission_path
from hmmpc_offboard.realsitl.process import on_sigterm

__all__ = [
    "AUTOPILOTS",
    "HIL_CONTROLLERS",
    "HIL_SCENARIOS",
    "run_hil_comparison",
    "write_hil_report",
]

AUTOPILOTS = ("px4-sitl",)
HIL_CONTROLLERS = ("hmmpc", "px4-own")
HIL_SCENARIOS = {"paper": "helix_paper", "hover": "hover"}
DEFAULT_WIND = configs.packaged("wind", "light_dryden.toml")
DEFAULT_VEHICLE = configs.packaged("vehicles", "x500.toml")

# (metrics.json key, the flight record's section, its key there, table label)
METRICS = (
    ("truth_rmse_m", "truth", "truth_rmse_m", "position RMSE vs truth [m]"),
    ("truth_rmse_n_m", "truth", "truth_rmse_n_m", "  N [m]"),
    ("truth_rmse_e_m", "truth", "truth_rmse_e_m", "  E [m]"),
    ("truth_rmse_d_m", "truth", "truth_rmse_d_m", "  D [m]"),
    ("est_rmse_m", "metrics", "rmse_m", "position RMSE vs PX4's estimate [m]"),
    ("omega_x_rms_rad_s", "metrics", "omega_x_rms_rad_s", "roll rate RMS [rad/s]"),
    ("omega_y_rms_rad_s", "metrics", "omega_y_rms_rad_s", "pitch rate RMS [rad/s]"),
    ("omega_z_rms_rad_s", "metrics", "omega_z_rms_rad_s", "yaw rate RMS [rad/s]"),
    ("truth_roll_max_rad", "truth", "truth_roll_max_rad", "Table 3: max abs roll (truth) [rad]"),
    ("truth_pitch_max_rad", "truth", "truth_pitch_max_rad", "Table 3: max abs pitch (truth) [rad]"),
    ("truth_yaw_err_max_rad", "truth", "truth_yaw_err_max_rad", "Table 3: max abs yaw error [rad]"),
    ("roll_std_rad", "metrics", "roll_std_rad", "roll std [rad]"),
    ("pitch_std_rad", "metrics", "pitch_std_rad", "pitch std [rad]"),
    ("max_tilt_rad", "metrics", "max_tilt_rad", "max tilt [rad]"),
    ("yaw_err_rms_rad", "metrics", "yaw_err_rms_rad", "yaw error RMS [rad]"),
    ("ekf_pos_err_n_std_m", "truth", "ekf_pos_err_n_std_m", "EKF2 N error std [m]"),
    ("ekf_pos_err_d_std_m", "truth", "ekf_pos_err_d_std_m", "EKF2 D error std [m]"),
    ("ekf_yaw_err_rms_rad", "truth", "ekf_yaw_err_rms_rad", "EKF2 yaw error RMS [rad]"),
    ("lockstep_realtime_factor", "", "lockstep_realtime_factor", "sim s per wall s"),
)


def _check(controllers: Sequence[str], seeds: int, px4: str | None, scenario: str) -> Path:
    bad = [c for c in controllers if c not in HIL_CONTROLLERS]
    if bad or not controllers:
        raise ConfigError(
            f"controllers = {','.join(controllers)!r}: with --autopilot px4-sitl allowed "
            f"{', '.join(HIL_CONTROLLERS)}"
        )
    if not (isinstance(seeds, int) and 1 <= seeds <= 100):
        raise ConfigError(f"seeds = {seeds!r}: with --autopilot px4-sitl allowed [1, 100]")
    if scenario not in HIL_SCENARIOS:
        raise ConfigError(
            f"scenario = {scenario!r}: with --autopilot px4-sitl allowed {', '.join(HIL_SCENARIOS)}"
        )
    if not px4:
        raise ConfigError("--autopilot px4-sitl needs --px4 BUILD_DIR (or $HMMPC_PX4_BUILD)")
    build = Path(px4)
    if not (build / "bin" / "px4").is_file():
        raise ConfigError(f"--px4 {px4}: no bin/px4 there (a PX4 SITL build dir, px4_sitl_default)")
    return build


def _value(rec: dict[str, Any], section: str, key: str) -> float:
    src = rec.get(section, {}) if section else rec
    v = src.get(key, math.nan) if isinstance(src, dict) else math.nan
    return float(v) if isinstance(v, int | float) else math.nan


def summarise(records: list[dict[str, Any]], controllers: Sequence[str]) -> dict[str, Any]:
    """Per controller: every flight's metrics by seed, medians over completed flights; the
    paired difference hmmpc - px4-own per seed (same wind and noise)."""
    per: dict[str, Any] = {}
    for c in controllers:
        flights = [r for r in records if r.get("controller") == c]
        ok = [r for r in flights if r.get("outcome") == "completed"]
        by_seed = {
            str(r.get("seed")): {
                "outcome": r.get("outcome"),
                "reason": r.get("reason"),
                **{k: _value(r, s, kk) for k, s, kk, _ in METRICS},
            }
            for r in flights
        }
        med = {}
        for k, s, kk, _ in METRICS:
            vals = [_value(r, s, kk) for r in ok]
            vals = [v for v in vals if math.isfinite(v)]
            med[k] = statistics.median(vals) if vals else math.nan
        per[c] = {"completed": len(ok), "flights": len(flights), "median": med, "seeds": by_seed}
    paired: dict[str, Any] = {}
    if {"hmmpc", "px4-own"} <= set(per):
        a, b = per["hmmpc"]["seeds"], per["px4-own"]["seeds"]
        for k, *_ in METRICS[:15]:
            d = [
                a[s][k] - b[s][k]
                for s in a
                if s in b
                and a[s]["outcome"] == b[s]["outcome"] == "completed"
                and math.isfinite(a[s][k] - b[s][k])
            ]
            if d:
                paired[k] = {
                    "median_diff": statistics.median(d),
                    "hmmpc_wins": sum(x < 0 for x in d),
                    "n": len(d),
                    "per_seed": d,
                }
    return {"controllers": per, "paired_hmmpc_minus_px4_own": paired}


def _fmt(x: float) -> str:
    return "-" if not math.isfinite(x) else (f"{x:.0f}" if abs(x) >= 100 else f"{x:.3g}")


def table_markdown(summary: dict[str, Any]) -> str:
    ctrls = list(summary["controllers"])
    lines = [
        f"# {summary['scenario']} on {summary['autopilot']}",
        "",
        summary["setup"],
        "",
        "Medians over completed flights ("
        + ", ".join(
            f"{c} {v['completed']}/{v['flights']}" for c, v in summary["controllers"].items()
        )
        + ").",
        "",
        "| metric | " + " | ".join(ctrls) + " | hmmpc - px4-own (median, hmmpc wins) |",
        "|---|" + "---|" * (len(ctrls) + 1),
    ]
    pair = summary["paired_hmmpc_minus_px4_own"]
    for k, _s, _kk, label in METRICS:
        cells = [_fmt(summary["controllers"][c]["median"][k]) for c in ctrls]
        p = pair.get(k)
        ptxt = f"{p['median_diff']:+.3g} ({p['hmmpc_wins']}/{p['n']})" if p else "-"
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {ptxt} |")
    return "\n".join(lines) + "\n"


def plot_tracking(records: list[dict[str, Any]], seed: int, path: Path) -> Path | None:
    """Truth top view and altitude of each controller's flight on one seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    flights = []
    for r in records:
        aligned = Path(str(r.get("csv", ""))).with_suffix(".truth_local.csv")
        if r.get("seed") == seed and aligned.is_file():
            flights.append((r["controller"], np.genfromtxt(aligned, delimiter=",", names=True)))
    if not flights:
        return None
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.5))
    d = flights[0][1]
    t0 = d["t_s"][0]
    ax1.plot(d["ref_e_m"], d["ref_n_m"], "k--", lw=1, label="reference")
    ax2.plot(d["t_s"] - t0, -d["ref_d_m"], "k--", lw=1, label="reference")
    for ctrl, d in flights:
        ax1.plot(d["truth_pos_e_m"], d["truth_pos_n_m"], lw=1, label=ctrl)
        ax2.plot(d["t_s"] - d["t_s"][0], -d["truth_pos_d_m"], lw=1, label=ctrl)
    ax1.set(xlabel="E [m]", ylabel="N [m]", title=f"truth, seed {seed} (top view)")
    ax1.set_aspect("equal", adjustable="datalim")
    ax2.set(xlabel="mission time [s]", ylabel="altitude [m]", title="truth altitude")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run_hil_comparison(
    scenario: str,
    *,
    controllers: Sequence[str],
    seeds: int,
    out_dir: Path,
    px4: str | None,
    wind: str | None = None,
    vehicle: str | None = None,
) -> dict[str, Any]:
    """Fly every controller on seeds 1..N with PX4 in the loop; write and return the summary."""
    build = _check(controllers, seeds, px4, scenario)
    out_dir.mkdir(parents=True, exist_ok=True)
    flights = out_dir / "flights"
    # Absolute: the bridge and hmmpc run as subprocesses in another working directory.
    wind_path = str(configs.resolve(wind, "wind").absolute() if wind else DEFAULT_WIND)
    vehicle_path = str(
        configs.resolve(vehicle, "vehicles").absolute() if vehicle else DEFAULT_VEHICLE
    )
    opts = HilOptions(px4=str(build), vehicle=vehicle_path, wind=wind_path)
    missions = [mission_path(HIL_SCENARIOS[scenario])]
    # A SIGTERM exits through the flights' finally blocks (PX4 and the bridge stopped).
    main = threading.current_thread() is threading.main_thread()
    before = signal.signal(signal.SIGTERM, on_sigterm) if main else None
    try:
        rc = run_hil_flights(opts, missions, list(controllers), list(range(1, seeds + 1)), flights)
    finally:
        if main:
            signal.signal(signal.SIGTERM, before)
    results = flights / "results.json"
    if not results.is_file():
        raise RuntimeError(f"the HIL flights wrote no results (exit code {rc})")
    records = json.loads(results.read_text())
    return write_hil_report(
        out_dir, records, scenario, controllers, seeds, wind_path, vehicle_path, str(build)
    )


def write_hil_report(
    out_dir: Path,
    records: list[dict[str, Any]],
    scenario: str,
    controllers: Sequence[str],
    seeds: int,
    wind_path: str,
    vehicle_path: str,
    build: str,
) -> dict[str, Any]:
    """``metrics.json``, ``table.md`` and the seed-1 tracking plot from the HIL flights'
    records (also to re-report a finished run)."""
    summary: dict[str, Any] = {
        "autopilot": "px4-sitl",
        "autopilot_detail": f"real PX4 SITL ({build}), airframe 10016, simulator_mavlink in "
        "lockstep with sim-bridge px4-sim (the bridge's plant, wind and sensors; PX4's EKF2 "
        "and controllers)",
        "scenario": scenario,
        "mission": HIL_SCENARIOS[scenario],
        "wind": wind_path,
        "vehicle": vehicle_path,
        "seeds": list(range(1, seeds + 1)),
        "setup": f"Mission `{HIL_SCENARIOS[scenario]}`, wind `{Path(wind_path).name}`, vehicle "
        f"`{Path(vehicle_path).name}`, seeds 1..{seeds}; truth from the bridge's plant. "
        "Table 3's settling times need the paper's torque pulses, which are not flown here.",
        **summarise(records, controllers),
        "files": ["metrics.json", "table.md", "flights/"],
    }
    p = plot_tracking(records, 1, out_dir / "tracking_seed1.png")
    if p is not None:
        summary["files"].append(p.name)
    (out_dir / "metrics.json").write_text(
        json.dumps(json_safe(summary), indent=1, allow_nan=False) + "\n"
    )
    (out_dir / "table.md").write_text(table_markdown(summary))
    return summary
