"""hmmpc against PX4's own position controller on real PX4 firmware flying the bridge's physics.

The bundled bridge is PX4 SITL's simulator here (`sim-bridge px4-sim`, lockstep over TCP
4560; docs/px4-hil.md): our plant, rotors, Dryden turbulence and raw sensors; PX4's own
EKF2, commander and controllers. For each mission x seed x controller, a clean start:

1. ``sim-bridge px4-sim --vehicle V --wind W --seed S --speed N --truth-log ...``
   (waits for PX4 on 127.0.0.1:4560);
2. PX4 (``PX4_SYS_AUTOSTART=10016``, ``PX4_SIM_MODEL=none_iris``: no SIH, no Gazebo), its
   parameters removed first, the vehicle's allocation geometry passed as ``PX4_PARAM_*``
   (`sim_bridge.hil.px4_airframe_params`), ``PX4_SIM_SPEED_FACTOR = N``; wait for "Ready for
   takeoff" and ``--settle-s``;
3. fly: ``hmmpc`` (`realsitl.flights.run_hmmpc`, ``hmmpc fly --time-scale N``) or ``px4-own``
   (`realsitl.own_flight.fly_px4_own`: position + velocity + acceleration setpoints, PX4's
   mc_pos_control closing the loops; wall-clock paced, so N = 1 for it);
4. stop PX4, then the bridge (it prints its lockstep statistics).

Same seed -> same wind realisation and sensor noise for both controllers (common random
numbers). Metrics: `realsitl.metrics.flight_metrics` (estimate-based, MISSION rows), plus
truth-based RMSE and EKF2's error against the bridge's truth (which PX4 forwards as
HIL_STATE_QUATERNION, logged by both clients as ``truth_*``), the lockstep speed (simulated
s per wall s over the whole flight) and the bridge's counters.

    python benchmarks/px4_hil.py --px4 /path/to/PX4-Autopilot/build/px4_sitl_default \\
        [--missions hover,helix_paper] [--controllers hmmpc,px4-own] [--seeds 1,2,3] \\
        [--wind configs/wind/light_dryden.toml] [--speed 1] --out DIR

``--px4`` defaults to ``$HMMPC_PX4_BUILD``. Units SI; NED; times s. The flights are
`hmmpc_offboard.evaluation.hil_flight` (also what ``hmmpc compare --autopilot px4-sitl``
flies); this is their CLI.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from dataclasses import fields
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run as a script: the repo

from hmmpc_offboard.evaluation.hil_flight import HilOptions, run_hil_flights  # noqa: E402
from hmmpc_offboard.realsitl.campaign import mission_path  # noqa: E402
from hmmpc_offboard.realsitl.process import on_sigterm  # noqa: E402


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--px4", default=os.environ.get("HMMPC_PX4_BUILD"))
    ap.add_argument("--missions", default="hover,helix_paper")
    ap.add_argument("--controllers", default="hmmpc,px4-own")
    ap.add_argument("--seeds", default="1")
    ap.add_argument("--vehicle", default=str(ROOT / "configs/vehicles/x500.toml"))
    ap.add_argument(
        "--wind",
        default=str(ROOT / "configs/wind/light_dryden.toml"),
        help="wind TOML ('' for calm)",
    )
    ap.add_argument("--config", default=None, help="px4-sim [sensors] / [faults] TOML")
    ap.add_argument("--hmmpc-controller", default=None)
    ap.add_argument("--speed", type=float, default=1.0, help="lockstep pace for hmmpc flights")
    ap.add_argument("--settle-s", type=float, default=5.0)
    ap.add_argument(
        "--start-at-s",
        type=float,
        default=25.0,
        help="both controllers start the flight at this simulated time (0: when ready)",
    )
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    if not a.px4:
        ap.error("--px4 or $HMMPC_PX4_BUILD is required")
    return a


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    signal.signal(signal.SIGTERM, on_sigterm)
    opts = HilOptions(**{f.name: getattr(a, f.name) for f in fields(HilOptions)})
    seeds = [int(s) for s in a.seeds.split(",")]
    missions = [mission_path(m) for m in a.missions.split(",")]
    return run_hil_flights(opts, missions, a.controllers.split(","), seeds, Path(a.out))


if __name__ == "__main__":
    raise SystemExit(main())
