"""`hmmpc tune`'s pure steps: the fit's verdict, the tuned files, the before / after table.

Owns what `runtime.tune` decides between its flights, with no I/O: whether a fit
(`identify.Identification`) is good enough to tune from (`refusal`: every reason it is not,
each naming the axis and its number against the threshold), the vehicle and controller
files built from it (`tuned_files`, through `identify`'s writers, so `hmmpc tune` and
`hmmpc identify` write the same files from the same log), and the before / after
comparison of the untuned and the tuned hover (`before_after`, `table_lines`, and `worse`:
where the tuned hover is worse by more than `WORSE_BY`) from each flight's metrics
(`realsitl.metrics.flight_metrics`: MISSION rows, SI units, body rates FRD in rad/s,
angles in rad).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from hmmpc_common.vehicle import VehicleParams
from hmmpc_offboard.identify import (
    TRUSTED_R2,
    Identification,
    identified_controller_toml,
    identified_vehicle_toml,
    untrusted_axes,
)
from hmmpc_offboard.runtime.config import RunnerConfig

__all__ = [
    "METRICS",
    "TunedFiles",
    "before_after",
    "refusal",
    "table_lines",
    "tuned_files",
    "worse",
]

# A tuned value this much above the untuned one counts as worse (`worse`): two hovers of
# the same files differ by a few percent in a quiet SITL.
WORSE_BY = 0.10

# The before / after rows: (label, `flight_metrics` key, unit). Body rates are RMS about
# the mean, attitudes the standard deviation (a hover holds both near zero).
METRICS = (
    ("position RMSE", "rmse_m", "m"),
    ("roll rate RMS", "omega_x_rms_rad_s", "rad/s"),
    ("pitch rate RMS", "omega_y_rms_rad_s", "rad/s"),
    ("yaw rate RMS", "omega_z_rms_rad_s", "rad/s"),
    ("roll std", "roll_std_rad", "rad"),
    ("pitch std", "pitch_std_rad", "rad"),
)


def refusal(ident: Identification, *, min_r2: float = TRUSTED_R2) -> list[str]:
    """Why the fit is not good enough to tune from (empty: it is). Each reason names the
    axis and its number against the threshold: R^2 below ``min_r2`` (never below
    `identify.TRUSTED_R2`), a lag outside what the angle loop accepts, no steady hover to
    take the hover thrust from."""
    out = untrusted_axes(ident, min_r2=min_r2)
    if ident.hover_thrust is None:
        out.append(
            f"hover thrust: {ident.hover_rows} steady hover rows (MISSION, slower than "
            "0.3 m/s, within 0.1 rad of level); at least 50 are needed"
        )
    return out


@dataclass(frozen=True)
class TunedFiles:
    """The two files' text and what each loads as."""

    vehicle_toml: str
    controller_toml: str
    vehicle: VehicleParams
    controller: RunnerConfig


def tuned_files(
    ident: Identification,
    base_vehicle: VehicleParams,
    base_controller: RunnerConfig,
    *,
    vehicle_name: str,
    controller_name: str,
    log_name: str,
    sha256: str,
) -> TunedFiles:
    """The base vehicle with the identified hover thrust and the base controller with the
    identified rate loop (`identify.identified_vehicle_toml`, `identified_controller_toml`;
    they raise ValueError on a fit they do not trust)."""
    v_text, vehicle = identified_vehicle_toml(
        base_vehicle, ident, base_name=vehicle_name, log_name=log_name, sha256=sha256
    )
    c_text, controller = identified_controller_toml(
        base_controller, ident, base_name=controller_name, log_name=log_name, sha256=sha256
    )
    return TunedFiles(v_text, c_text, vehicle, controller)


def before_after(untuned: dict[str, Any], tuned: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per `METRICS` entry: label, key, unit, the untuned and tuned values and the
    change in percent of the untuned (NaN where either is missing or the untuned is 0)."""
    rows = []
    for label, key, unit in METRICS:
        a, b = float(untuned.get(key, math.nan)), float(tuned.get(key, math.nan))
        change = 100.0 * (b - a) / a if math.isfinite(a) and math.isfinite(b) and a else math.nan
        row = {"metric": label, "key": key, "unit": unit, "untuned": a, "tuned": b}
        rows.append(row | {"change_pct": change})
    return rows


def table_lines(rows: list[dict[str, Any]]) -> list[str]:
    """The before / after table as text (negative change: the tuned hover is lower)."""
    out = [f"  {'':22} {'untuned':>9} {'tuned':>9} {'change':>8}"]
    for r in rows:
        name = f"{r['metric']} [{r['unit']}]"
        change = f"{r['change_pct']:+7.1f}%" if math.isfinite(r["change_pct"]) else "      -"
        out.append(f"  {name:22} {r['untuned']:9.4f} {r['tuned']:9.4f} {change:>8}")
    return out


def worse(rows: list[dict[str, Any]], *, by: float = WORSE_BY) -> list[str]:
    """The position and body-rate rows where the tuned hover is worse than the untuned one
    by more than ``by`` (a fraction), as "label +N %" (empty: no worse)."""
    keys = {"rmse_m", "omega_x_rms_rad_s", "omega_y_rms_rad_s", "omega_z_rms_rad_s"}
    return [
        f"{r['metric']} {r['change_pct']:+.0f} %"
        for r in rows
        if r["key"] in keys and math.isfinite(r["change_pct"]) and r["change_pct"] > 100.0 * by
    ]
