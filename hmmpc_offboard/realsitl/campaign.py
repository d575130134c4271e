"""A real-SITL benchmark campaign: missions x runs x controllers, one clean SITL start each.

Owns `run_campaign` (every flight in turn, ``results.json`` and ``summary.md`` rewritten
after each, the live SITL stopped at the end whatever happened) and `summary_markdown`
(medians per mission x controller over completed flights with MISSION rows, the ratio
hmmpc / the autopilot's own controller of each metric, then every flight's outcome), and
the small helpers the benchmark scripts share (`mission_path`, `tree_state`).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hmmpc_common import configs
from hmmpc_offboard.realsitl.flights import ROOT

__all__ = [
    "SUMMARY_METRICS",
    "add_flight_arguments",
    "check_flight_arguments",
    "completed_flights",
    "mission_path",
    "run_campaign",
    "summary_markdown",
    "tree_state",
]

SUMMARY_METRICS = (
    ("rmse_m", "position RMSE norm [m]"),
    ("rmse_n_m", "RMSE N [m]"),
    ("rmse_e_m", "RMSE E [m]"),
    ("rmse_d_m", "RMSE D [m]"),
    ("omega_x_rms_rad_s", "omega_x RMS [rad/s]"),
    ("omega_y_rms_rad_s", "omega_y RMS [rad/s]"),
    ("omega_z_rms_rad_s", "omega_z RMS [rad/s]"),
    ("roll_std_rad", "roll std [rad]"),
    ("pitch_std_rad", "pitch std [rad]"),
    ("omega_x_peak_hz", "omega_x peak [Hz]"),
    ("omega_x_frac_above_2hz", "omega_x power > 2 Hz"),
    ("omega_y_peak_hz", "omega_y peak [Hz]"),
    ("omega_y_frac_above_2hz", "omega_y power > 2 Hz"),
    ("max_tilt_rad", "max tilt [rad]"),
    ("yaw_err_rms_rad", "yaw error RMS [rad]"),
    ("yaw_overshoot_rad", "yaw step overshoot [rad]"),
    ("yaw_settle_s", "yaw step within 5 deg after [s]"),
    ("samples", "MISSION samples"),
    ("rate_hz", "log rate [Hz]"),
)


def _median(records: list[dict[str, Any]], key: str) -> float:
    vals = [r["metrics"][key] for r in records if math.isfinite(r["metrics"].get(key, math.nan))]
    return float(statistics.median(vals)) if vals else math.nan


def _fmt(x: float) -> str:
    if not math.isfinite(x):
        return "-"
    return f"{x:.0f}" if abs(x) >= 100 else f"{x:.3g}"


def completed_flights(
    records: list[dict[str, Any]], mission: str, controller: str
) -> list[dict[str, Any]]:
    """The completed flights of ``mission`` by ``controller``, in order."""
    return [
        r
        for r in records
        if r["mission"] == mission
        and r["controller"] == controller
        and r.get("outcome") == "completed"
    ]


def summary_markdown(
    records: list[dict[str, Any]],
    header: str = "",
    *,
    baseline: str = "px4-own",
    title: str = "hmmpc vs PX4's own controller on PX4 SIH",
) -> str:
    """Medians per mission x controller (completed flights with MISSION rows) and the
    ratio hmmpc / ``baseline`` of each metric; then every flight's outcome."""
    lines = [f"# {title}", ""]
    if header:
        lines += [header, ""]
    missions = list(dict.fromkeys(r["mission"] for r in records))
    for mission in missions:
        good = {
            c: [
                r
                for r in completed_flights(records, mission, c)
                if r.get("metrics", {}).get("samples", 0) > 0
            ]
            for c in ("hmmpc", baseline)
        }
        lines += [
            f"## {mission}",
            "",
            f"Medians over completed flights (hmmpc n = {len(good['hmmpc'])}, "
            f"{baseline} n = {len(good[baseline])}); MISSION rows only.",
            "",
            f"| metric | hmmpc | {baseline} | hmmpc / {baseline} |",
            "|---|---|---|---|",
        ]
        for key, label in SUMMARY_METRICS:
            a, b = _median(good["hmmpc"], key), _median(good[baseline], key)
            ratio = a / b if math.isfinite(a) and math.isfinite(b) and b != 0 else math.nan
            lines.append(f"| {label} | {_fmt(a)} | {_fmt(b)} | {_fmt(ratio)} |")
        lines.append("")
    lines += ["## Flights", "", "| flight | outcome | reason | wall s | truth rows |"]
    lines.append("|---|---|---|---|---|")
    for r in records:
        reason = str(r.get("reason", "")).replace("|", "/")[:90]
        lines.append(
            f"| {r['name']} | {r.get('outcome', '?')} | {reason} | {r.get('wall_s', '-')} "
            f"| {r.get('truth_samples', '-')} |"
        )
    return "\n".join(lines) + "\n"


def tree_state() -> str:
    """The checkout hmmpc flies from: commit, and whether tracked files differ from it
    (read-only git; "unknown" without git)."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=ROOT,
            capture_output=True,
            text=True,
        ).stdout.splitlines()
    except OSError:
        return "unknown"
    return f"{head or 'unknown'}" + (f" + {len(dirty)} modified files" if dirty else "")


def mission_path(spec: str) -> Path:
    """A mission file: ``spec`` itself if it exists, else the packaged one it names
    (``hover``, ``configs/missions/hover.toml``: `hmmpc_common.configs.resolve`)."""
    return configs.resolve(spec, "missions")


def add_flight_arguments(
    ap: argparse.ArgumentParser,
    build: tuple[str, str, str],
    controllers: tuple[str, ...],
    vehicle: Path,
) -> None:
    """The options every real-SITL campaign script has: ``--<build>`` (``build``: the
    option's name, the environment variable it defaults to, its help), runs, missions,
    controllers, vehicle and hmmpc's controller file."""
    name, env, text = build
    ap.add_argument(f"--{name}", default=os.environ.get(env), help=text)
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--missions", default="hover,helix_paper",
                    help="names in configs/missions/ or paths to mission files")  # fmt: skip
    ap.add_argument("--controllers", default=",".join(controllers))
    ap.add_argument("--vehicle", default=str(vehicle))
    ap.add_argument("--hmmpc-controller", default=None,
                    help="controller TOML for hmmpc (default: hmmpc fly's own)")  # fmt: skip


def check_flight_arguments(
    ap: argparse.ArgumentParser,
    a: argparse.Namespace,
    build: tuple[str, str, str],
    controllers: tuple[str, ...],
) -> None:
    """`add_flight_arguments`' checks: the build given, the controllers known."""
    name, env, _ = build
    if not getattr(a, name):
        ap.error(f"--{name} or ${env} is required")
    for c in a.controllers.split(","):
        if c not in controllers:
            ap.error(f"--controllers: {c!r}: allowed {', '.join(controllers)}")


def run_campaign(
    out: Path,
    missions: list[Path],
    controllers: list[str],
    runs: int,
    header: str,
    fly: Callable[[Path, str, str], dict[str, Any]],
    stop_live: Callable[[], None],
    *,
    suffix: str = "",
    summary: Callable[[list[dict[str, Any]], str], str] | None = None,
    before_each: Callable[[], None] | None = None,
) -> int:
    """Every mission x run x controller, one clean SITL start each (``fly``); results and
    summary rewritten after each flight. Exit 0 only if every flight completed."""
    records: list[dict[str, Any]] = []
    write = summary or summary_markdown

    def save(head: str) -> None:
        (out / "results.json").write_text(json.dumps(records, indent=2, default=str))
        (out / "summary.md").write_text(write(records, head))

    try:
        for mission in missions:
            for run in range(runs):
                for ctrl in controllers:
                    name = f"{mission.stem}-{ctrl}{suffix}-{run}"
                    print(f"== {name}", flush=True)
                    if before_each is not None:
                        before_each()
                    rec = fly(mission, ctrl, name)
                    records.append(rec)
                    m = rec.get("metrics", {})
                    print(
                        f"   {rec.get('outcome')}: {rec.get('reason')}; RMSE "
                        f"{m.get('rmse_m', math.nan):.3f} m, omega_x RMS "
                        f"{m.get('omega_x_rms_rad_s', math.nan):.3f} rad/s, wall "
                        f"{rec.get('wall_s')} s",
                        flush=True,
                    )
                    save(header)
    finally:
        stop_live()
        header += f" Ended {time.strftime('%H:%M:%S')} on checkout {tree_state()}."
        save(header)
    print((out / "summary.md").read_text())
    return 0 if records and all(r.get("outcome") == "completed" for r in records) else 1
