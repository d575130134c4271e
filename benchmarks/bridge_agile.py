"""An agile mission over MAVLink against the bundled SITL, beside the same mission in-process.

    python benchmarks/bridge_agile.py                       # x500, 4 m/s figure-8, seed 1
    python benchmarks/bridge_agile.py --mission figure8_10x5_5ms --vehicle px4_sih_quadx
    python benchmarks/bridge_agile.py --ideal-sensors       # the estimate is the truth

For each personality of the bundled SITL (PX4 SIH, ArduCopter SITL: `configs/bridge/`), the
mission flown by `hmmpc fly`'s runner in lockstep on the in-memory link
(`evaluation.bridge_vs_real.fly_bridge`), with the design `hmmpc fly` picks for that autopilot
(`runtime.designs.AUTOPILOT_DESIGNS`); and the same mission flown in-process
(`hmmpc simulate --mission`, the simulator's own cascade). Prints the MISSION-phase RMSE
against the autopilot's estimate (the log's position, `realsitl.metrics.flight_metrics`),
the in-process RMSE against the reference, their ratio, body-rate RMS and the max tilt
(issue 22: the bridge within 1.5x the in-process RMSE). NED, SI units.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
from pathlib import Path

from hmmpc_common import configs
from hmmpc_offboard.evaluation.bridge_vs_real import fly_bridge
from hmmpc_offboard.evaluation.mission_run import mission_run
from hmmpc_offboard.realsitl.metrics import flight_metrics
from hmmpc_offboard.runtime.designs import AUTOPILOT_DESIGNS

PERSONALITIES = {"px4": "px4_sih.toml", "ardupilot": "ardupilot_sitl.toml"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", default="figure8_4ms.toml")
    ap.add_argument("--vehicle", default="x500.toml")
    ap.add_argument("--seeds", default="1", help="comma list (the bridge's sensor noise)")
    ap.add_argument("--autopilots", default="px4,ardupilot")
    ap.add_argument("--controller", default=None, help="a controller file for every autopilot")
    ap.add_argument("--out", default=None, help="keep the flight logs and results.json here")
    ap.add_argument(
        "--ideal-sensors",
        action="store_true",
        help="the bridge's sensor and estimator errors off: what the MAVLink path and the "
        "emulated autopilot cost on their own",
    )
    args = ap.parse_args(argv)
    mission = configs.resolve(args.mission, "missions")
    vehicle = configs.resolve(args.vehicle, "vehicles")
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bridge_agile_"))
    out.mkdir(parents=True, exist_ok=True)
    _, sim = mission_run(mission, vehicle_path=vehicle, controller="hmmpc")
    in_process = sim["position_rmse_3d_m"]
    rows = []
    print(f"{mission.name} on {vehicle.stem}: in-process hmmpc RMSE {in_process:.4f} m")
    print(
        "| autopilot | design | seed | outcome | RMSE m | ratio | omega x/y RMS rad/s | tilt deg |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for autopilot in args.autopilots.split(","):
        design = configs.resolve(args.controller or AUTOPILOT_DESIGNS[autopilot], "controllers")
        profile = configs.resolve(PERSONALITIES[autopilot], "bridge")
        for seed in (int(s) for s in args.seeds.split(",")):
            csv = out / f"{autopilot}-seed{seed}.csv"
            res = fly_bridge(
                vehicle, mission, design, profile, seed, csv, ideal_sensors=args.ideal_sensors
            )
            m = flight_metrics(csv)
            # A hover in-process without wind is exact: no ratio to speak of.
            ratio = m["rmse_m"] / in_process if in_process > 1e-4 else math.nan
            row = {"autopilot": autopilot, "design": design.stem, "seed": seed, **res, **m,
                   "in_process_rmse_m": in_process, "ratio": ratio}  # fmt: skip
            rows.append(row)
            tilt = math.degrees(m["max_tilt_rad"])
            print(f"| {autopilot} | {design.stem} | {seed} | {res['outcome']} | "
                  f"{m['rmse_m']:.4f} | {ratio:.2f} | {m['omega_x_rms_rad_s']:.3f}/"
                  f"{m['omega_y_rms_rad_s']:.3f} | {tilt:.1f} |")  # fmt: skip
    for autopilot in args.autopilots.split(","):
        r = [x["ratio"] for x in rows if x["autopilot"] == autopilot]
        print(f"{autopilot}: median ratio {statistics.median(r):.2f} over {len(r)} seed(s)")
    (out / "results.json").write_text(json.dumps(rows, indent=1, default=str))
    print(f"logs and results.json in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
