"""The bundled SITL against a real autopilot SITL: same vehicle file, controller and missions.

Flies the bridge in-process (`hmmpc_offboard.evaluation.bridge_vs_real.fly_bridge`,
`runtime.simlink.InProcessSitl`: lockstep, as fast as the CPU allows, real MAVLink frames)
with the given bridge profile, once per seed per mission, and compares each mission's
medians with the real flights in ``--real`` (a ``real_sitl.py`` / ``real_ardupilot.py``
output directory: ``<mission>-hmmpc-<run>.csv``):

- position RMSE (estimate vs reference, the MISSION phase), body-rate RMS per axis and
  roll / pitch std (`hmmpc_offboard.realsitl.metrics.flight_metrics`), bridge / real ratios
  and whether each sits within ``--tolerance`` (0.35: +-35 %);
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hmmpc_offboard.evaluation.bridge_vs_real import fly_bridge  # noqa: E402
from hmmpc_offboard.realsitl.doublets import (  # noqa: E402
    AXIS_NAMES,
    doublet_responses,
    overlay_plot,
    step_features,
)
from hmmpc_offboard.realsitl.metrics import flight_metrics  # noqa: E402
from hmmpc_offboard.runtime.flightlog import read_log  # noqa: E402

COMPARED = (
    "rmse_m", "omega_x_rms_rad_s", "omega_y_rms_rad_s", "omega_z_rms_rad_s",
    "roll_std_rad", "pitch_std_rad",
)  # fmt: skip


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
